format: piezo-model/1
name: seed001-stage
sample_rate_hz: 2000.0
seed: 11
blocks:
- type: amplifier
  num: [3553057584.0]
  den: [1.0, 30159.289, 355305758.4]
  input_limits_v: [0.0, 10.0]
- type: pea_dynamics
  num: [246740110.0]
  den: [1.0, 9424.778, 246740110.0]
- type: mpi
  thresholds: [0.0, 5.333333, 10.666667, 17.333333, 25.333333, 34.666667, 45.333333, 57.333333, 70.666667, 85.333333]
  weights: [0.500025, 0.20314, 0.133084, 0.078708, 0.043976, 0.021361, 0.010018, 0.004281, 0.001466, 0.000486]
  poly: {1: 0.206154051, 3: -1.44571804e-06}
- type: rate_dependent_hysteresis
  weight: 0.5
  threshold_um: 0.0
  rate_coeff_s: 0.0002
  rate_filter_s: 0.0002
- type: creep
  gains: [0.004, 0.006]
  time_constants_s: [0.1, 2.0]
- {type: sensor, lowpass_hz: 800.0, order: 1, noise_std_um: 0.005}
limits:
  amplifier_input_v: [0.0, 10.0]
  pea_v: [0.0, 100.0]
provenance: 'Simulated seed-001 rig (a PZTS001-like stack of 17.4 um at 100 V, a voltage amplifier of gain 10, a piezoresistive
  sensor read at 2 kHz for control and 5 kHz for identification, seed 001 section 3), written for issue 12 (no printed
  parameters exist: the paper gives only the stroke, the rates and the excitations). amplifier: gain 10, 3 kHz, damping 0.8;
  pea_dynamics: 2.5 kHz, damping 0.3; mpi: seed 000''s stage hysteresis rescaled from 0-150 V to 0-100 V (thresholds x 2/3,
  c1 x 1.5, c3 x 3.375), 17.4 um at 100 V; rate_dependent_hysteresis: one play operator of weight 0.5 on the displacement
  whose threshold grows with the rate (0.2 ms x |dx/dt|, i.e. 0.5 um at 2500 um/s: the loop widens with frequency as seed
  001 Fig. 1 shows, so a rate-independent inverse fails at speed); creep 0.4 % at 0.1 s and 0.6 % at 2 s; an 800 Hz
  first-order sensor (below the 1 kHz Nyquist frequency of the 2 kHz loop) with 5 nm rms noise.'
