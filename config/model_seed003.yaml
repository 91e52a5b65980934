format: piezo-model/1
name: seed003-nominal
sample_rate_hz: 10000.0
output_range: [0.0, 50.28745805122971]
blocks:
- {type: bouc_wen, d: 0.33232257032888113, a: -0.1355850535192895, b: 0.38456938728402096, c: 0.0757706059134471}
- type: linear
  name: g_0
  num: [15849316.525824415]
  den: [1.0, 3229.281839572825, 15849316.525824415]
inverse: {type: bouc_wen, d: 0.33232257032888113, a: -0.1355850535192895, b: 0.38456938728402096, c: 0.0757706059134471}
limits:
  input_v: [0.0, 150.0]
identification:
  structure: bouc-wen+linear
  fs_hz: 10000.0
  stage: stage_seed003.yaml
  bouc_wen:
    rmse_um: 0.037995995237728813
    rows: 4000
    passes: 2
    paper_units: {d: 1.1077419010962706, a: -0.45195017839763174, b: 1.2818979576134033, c: 0.252568686378157}
  linear: {natural_freq_hz: 633.6149284696886, damping: 0.4055745408699687, b1_s: 0.00020374896509329766, accuracy_pct: 99.74910046615283}
  table1:
    bouc_wen:
      1 Hz: [0.08683366477587384, 0.03292492209371077]
      10 Hz: [0.2322726645401687, 0.10239233627213414]
      50 Hz: [0.812482147194185, 0.47948320197808286]
    hammerstein:
      1 Hz: [0.07285151352590091, 0.03060031513245623]
      10 Hz: [0.09312322130419304, 0.04696743721060733]
      50 Hz: [0.10449023839790073, 0.05168143738098085]
provenance: 'Written by piezo-bench seed003 --write-model (piezo_control/tools/seed003_model.py): seed 003''s Hammerstein
  model identified from the simulated stage stage_seed003.yaml as piezo-identify --structure bouc-wen+linear does (bouc_wen_fit.fit_hammerstein):
  Bouc-Wen (Eq. 1) by differential evolution from a 1 Hz record with a decaying 3 Hz term (0-120 V), the second order (unit
  DC, Eq. 3''s form) by least squares from a 1-100 Hz sweep, then the Bouc-Wen again through the identified dynamics. The
  compensator (Eq. 5) is the exact inverse of this Bouc-Wen (core/models/bouc_wen.py InverseBoucWen), not Eq. 4''s printed
  parameters. Bouc-Wen rmse 0.038 um; dynamics 633.6 Hz, damping 0.4056 (the stage: 632.6 Hz, 0.4025).'
