format: piezo-model/1
name: identified-mrpi
sample_rate_hz: 5000.0
blocks:
- type: amplifier
  num: [10.0]
  den: [1.0]
  input_limits_v: [0.0, 10.0]
inverse:
  type: mrpi
  b: [-0.003917213556558794, 3210854.557767123]
  q: [-3210846.3731216583, -2.745037033948735, 0.6758205598165508, 0.16687096963442918, 1.2800627945192256, -9.784725516623224,
    10.838774439834825, -2.8899471826807477, 1.717485232798645, -0.33530146232304064]
  alpha: 3.2607220750678144e-06
  beta: 4.330861413591606e-06
  thresholds: [0.0, 1.3111179313699064, 2.622235862739813, 3.9333537941097187, 5.244471725479626, 6.5555896568495315, 7.8667075882194375,
    9.177825519589344, 10.488943450959251, 11.800061382329156]
  sample_rate_hz: 5000.0
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 100.0]
identification:
  structure: mrpi
  fs_hz: 5000.0
  U_recorded: false
  amplifier_gain: 10.0
  amplifier_gain_assumed: true
  fit: {operators: 10, alpha: 3.26072e-06, beta: 4.33086e-06, nfev: 31}
  training: {source: eq10.csv, samples: 20000, rmse_v: 0.0670739, mre: 0.0943098}
  validation:
  - {source: eq11.csv, samples: 20000, rmse_v: 0.0681595, mre: 0.0807351}
  total_s: 4.13582
provenance: 'Identified by piezo-identify --structure mrpi from eq10.csv, eq11.csv (5000 Hz; the first record fitted, the
  others validation). Seed 001''s MRPI (Eqs. 12-14 as read in core/models/rate_dependent.py, least squares) from d to W =
  k1 u with k1 = 10 assumed; the amplifier is the static gain k1. Training RMSE 0.06707 V, M_RE 9.43 %; eq11.csv: RMSE 0.06816
  V, M_RE 8.07 %.'
