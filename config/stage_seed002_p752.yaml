format: piezo-model/1
name: seed002-p752-stage
sample_rate_hz: 20000.0
seed: 23
blocks:
- {type: bouc_wen, d: 0.9, a: -0.5, b: 1.5, c: -0.4}
- type: linear
  name: g_eq1
  num: [5095.0, 1.2e+8, 7.0e+11, 4.65e+15]
  den: [1.0, 9501.0, 2.44e+8, 1.3e+12, 5.2e+15]
- type: creep
  gains: [0.01]
  time_constants_s: [2.0]
- {type: sensor, noise_std_um: 0.002}
limits:
  input_v: [-2.0, 12.0]
provenance: 'Simulated seed-002 P-752 stage (issue 15). The command is the amplifier''s input (-2...12 V, x10 to the PEA).
  Hysteresis first, then the dynamics (a Hammerstein order, as seeds 000 and 003: the paper identifies G with a 1 V chirp
  "to avoid the appearance of hysteresis", so G is the small-signal path and the loops come before it): a Bouc-Wen loop
  (core/models/bouc_wen.py; d = 0.9, a = -0.5, b = 1.5, c = -0.4 in V), of another family than the stop-operator Preisach
  fitted to it, 8.8 % of the stroke wide on a 0-6 V sine; then G(s) of Eq. 1 as printed (checked in test_seed002_models:
  poles 817.7 Hz, damping 0.599 and 2233.8 Hz, damping 0.119; DC gain 0.894 um/V; +6.7 dB at 2.2 kHz); 1 % creep at
  2 s; 2 nm rms sensor noise. 20 kHz: the 2.2 kHz mode sits at fs/9 (a ZOH at 20 kHz lags 20 degrees there; at 10 kHz,
  40 degrees, a large part of the H-infinity loop''s phase margin).'
