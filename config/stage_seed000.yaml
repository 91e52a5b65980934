format: piezo-model/1
name: seed000-stage
sample_rate_hz: 25000.0
seed: 1
blocks:
- type: amplifier
  num: [201675000000000.0]
  den: [1.0, 128990000.0, 13445000000000.0]
  input_limits_v: [0.0, 10.0]
- type: pea_dynamics
  num: [570420000000000.0]
  den: [1.0, 293450000.0, 580600000000000.0]
- type: mpi
  thresholds: [0.0, 8.0, 16.0, 26.0, 38.0, 52.0, 68.0, 86.0, 106.0, 128.0]
  weights: [0.500025, 0.20314, 0.133084, 0.078708, 0.043976, 0.021361, 0.010018, 0.004281, 0.001466, 0.000486]
  poly: {1: 0.137436034, 3: -4.283609e-07}
  temperature_c: 25.0
  reference_temperature_c: 25.0
  gain_tc_per_k: 0.002
  width_tc_per_k: 0.01
- type: creep
  gains: [0.006, 0.006, 0.01]
  time_constants_s: [0.02, 0.5, 10.0]
- {type: sensor, lowpass_hz: 5000.0, order: 1, noise_std_um: 0.004}
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 150.0]
provenance: 'Simulated seed-000 rig (PZS001 stack, BPA100 amplifier, strain-gauge sensor on a 25 kHz DAQ), derived by piezo_control/tools/presets.py.
  Differs from the nominal model as a real stage does: amplifier gain 15.0 V/V (nominal Eq. 8: 14.93) with Eq. 8''s poles;
  hysteresis weights perturbed 4 % rms (seed 7) and c1 +2 %; creep 0.6 %/0.6 %/1.0 % at 20 ms/0.5 s/10 s (about 2.2 % of a
  step in 10 s); temperature dependence +0.2 %/K gain and +1 %/K hysteretic weight (assumed; seed 000 Table 5 only reports
  that RMSE grows with temperature), reference 25 C; a 5 kHz first-order strain-gauge conditioner (its bandwidth also keeps
  the paper gains Kp 0.8, Ki 500 clear of a limit cycle) and 4 nm rms noise on the sensor (assumed; the paper gives neither).'
