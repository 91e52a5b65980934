format: piezo-model/1
name: identified-mrpi
sample_rate_hz: 2000.0
blocks:
- type: amplifier
  num: [10.0]
  den: [1.0]
  input_limits_v: [0.0, 10.0]
inverse:
  type: mrpi
  b: [-0.0019477715601550162, 313.7054472995707]
  q: [-305.5105305107934, -2.923600977948783, 0.47716322498078767, -0.1261070923369738, 1.28232280457204, -9.98839713037988,
    11.854422185391075, -0.03131984016742419, -4.727162723916842, 2.963111330758464]
  alpha: 0.010997090174994362
  beta: 0.012700390555785422
  thresholds: [0.0, 1.3065536153015989, 2.6131072306031977, 3.919660845904796, 5.226214461206395, 6.532768076507994, 7.839321691809592,
    9.14587530711119, 10.45242892241279, 11.758982537714388]
  sample_rate_hz: 2000.0
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 100.0]
identification:
  structure: mrpi
  fs_hz: 2000.0
  U_recorded: false
  amplifier_gain: 10.0
  amplifier_gain_assumed: true
  fit: {operators: 10, alpha: 0.0109971, beta: 0.0127004, nfev: 30}
  training: {source: eq10_2khz.csv, samples: 8000, rmse_v: 0.0641625, mre: 0.0333069}
  validation:
  - {source: eq11_2khz.csv, samples: 8000, rmse_v: 0.0654146, mre: 0.0329762}
  total_s: 1.17448
provenance: 'Identified by piezo-identify --structure mrpi from eq10_2khz.csv, eq11_2khz.csv (2000 Hz; the first record fitted,
  the others validation). Seed 001''s MRPI (Eqs. 12-14 as read in core/models/rate_dependent.py, least squares) from d to
  W = k1 u with k1 = 10 assumed; the amplifier is the static gain k1. Training RMSE 0.06416 V, M_RE 3.33 %; eq11_2khz.csv:
  RMSE 0.06541 V, M_RE 3.3 %.'
