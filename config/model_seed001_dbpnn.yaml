format: piezo-model/1
name: identified-raio+dbpnn
sample_rate_hz: 5000.0
blocks:
- type: amplifier
  num: [10.0]
  den: [1.0]
  input_limits_v: [0.0, 10.0]
inverse:
  type: dbpnn
  hidden: 10
  weights: [1.153752855535014, -4.036625659822138, 2.294810919783387, 0.800625024594208, 6.723611862419598, 2.8959898503849995,
    1.9362250223171176, 1.8620041081587966, 10.31615351819137, -3.5954378491314842, -1.7110372337646693, -4.319252278443855,
    2.789739431647137, 2.5911914969037504, 9.292455796720082, -2.467304378741605, -3.0136219335194343, -3.214348138192256,
    3.9389691542735186, -4.082286215873466, 1.4796508331852114, 4.089681248946403, -2.0507016932478095, 0.31204958595067633,
    -5.525135963248124, -3.929239874788573, -3.1944166294577916, -2.9514910671517933, 7.065088138145735, -2.6226926443278313,
    -2.2614178027694125, 2.621977564233712, -1.8457961073224198, -0.23610215823943215, -1.856904309729146, 3.5098148114898975,
    3.2998228281729505, 3.4355656452048726, 4.0046025900527935, 0.4770345994496008, 1.3651325070638904]
  d1: 0.12
  d2: 0.18
  x_offset: [6.553617716876667, -5.092975929047836]
  x_scale: [0.15249570823468453, 0.19621630803125878]
  v_offset: 36.481187954583895
  v_scale: 36.481187954583895
  sample_rate_hz: 5000.0
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 100.0]
identification:
  structure: raio+dbpnn
  fs_hz: 5000.0
  U_recorded: false
  amplifier_gain: 10.0
  amplifier_gain_assumed: true
  fit: {hidden: 10, d1: 0.12, d2: 0.18, seed: 0, lm_iterations: 150, lm_stop: max_iter, lm_mse_scaled: 0.00361179}
  training: {source: eq10.csv, samples: 20000, rmse_v: 0.219245, mre: 0.515233}
  validation:
  - {source: eq11.csv, samples: 20000, rmse_v: 0.200383, mre: 0.432616}
  total_s: 1.50434
provenance: 'Identified by piezo-identify --structure raio+dbpnn from eq10.csv, eq11.csv (5000 Hz; the first record fitted,
  the others validation). Seed 001''s DBPNN (Eq. 5 on the RAIO of Eq. 3, trained by the papers LM, Eqs. 6-8) from d to W =
  k1 u with k1 = 10 assumed; the amplifier is the static gain k1. Training RMSE 0.2192 V, M_RE 51.5 %; eq11.csv: RMSE 0.2004
  V, M_RE 43.3 %.'
