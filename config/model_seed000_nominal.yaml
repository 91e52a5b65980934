format: piezo-model/1
name: seed000-nominal
sample_rate_hz: 25000.0
blocks:
- type: amplifier
  num: [200780000000000.0]
  den: [1.0, 128990000.0, 13445000000000.0]
  input_limits_v: [0.0, 10.0]
- type: pea_dynamics
  num: [570420000000000.0]
  den: [1.0, 293450000.0, 580600000000000.0]
- type: mpi
  thresholds: [0.0, 8.0, 16.0, 26.0, 38.0, 52.0, 68.0, 86.0, 106.0, 128.0]
  weights: [0.5, 0.200741, 0.13456, 0.081615, 0.044791, 0.022243, 0.009994, 0.004063, 0.001495, 0.000498]
  poly: {1: 0.13474121, 3: -4.283609e-07}
inverse:
  thresholds: [0.0, 0.538965, 1.294314, 2.419809, 3.902365, 5.716507, 7.837765, 10.248419, 12.937873, 15.900703]
  weights: [14.82486899, -4.37298692, -1.5243047, -0.78370337, -0.39248979, -0.17115459, -0.22929789, 0.11663007, 0.02050423,
    -0.00375689]
  poly: {1: 1.0, 3: 2.23080525e-06, 5: 3.61585542e-11}
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 150.0]
provenance: 'Controller''s nominal model, derived by piezo_control/tools/presets.py (python -m piezo_control.tools.presets). amplifier: seed 000
  Eq. 8 as printed; pea_dynamics: Eq. 9 as printed; mpi: Eqs. 3-6 with parameters chosen for 17.4 um at 150 V (PZS001) and
  a 12.8 % wide major loop, because Table 1''s printed weights diverge above ~90 V; inverse: direct inverse (d -> W, Table
  2 form) identified by least squares (thresholds at the images of the forward thresholds) from a simulated 1 Hz 0-150 V sine
  of this mpi (fit RMSE 0.1113 V).'
