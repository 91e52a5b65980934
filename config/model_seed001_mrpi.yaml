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
  b: [-0.003766853469743355, 361.55313391270283]
  q: [-353.35698995996427, -2.7730208497129856, 0.6693373686156994, 0.13337764909626412, 1.3025397507187169, -9.265066713394777,
    9.921648245468324, -2.3348531247980775, 1.473746414422073, -0.36223452976815645]
  alpha: 0.02885997575082912
  beta: 0.038607541781984576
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
  fit: {operators: 10, alpha: 0.02886, beta: 0.0386075, nfev: 18}
  training: {source: eq10.csv, samples: 20000, rmse_v: 0.0673543, mre: 0.089163}
  validation:
  - {source: eq11.csv, samples: 20000, rmse_v: 0.0690929, mre: 0.0762114}
  total_s: 2.32515
provenance: 'Identified by piezo-identify --structure mrpi from eq10.csv, eq11.csv (5000 Hz; the first record fitted, the
  others validation). Seed 001''s MRPI (Eqs. 12-14 as read in core/models/rate_dependent.py, least squares) from d to W =
  k1 u with k1 = 10 assumed; the amplifier is the static gain k1. Training RMSE 0.06735 V, M_RE 8.92 %; eq11.csv: RMSE 0.06909
  V, M_RE 7.62 %.'
