format: piezo-model/1
name: seed003-stage
sample_rate_hz: 10000.0
seed: 31
blocks:
- {type: linear, name: input_scaling, num: [0.3], den: [1.0]}
- {type: bouc_wen, d: 1.099, a: -0.5257, b: 1.019, c: -0.208}
- {type: electrostriction, coeff_per_um: 0.0002}
- type: linear
  name: g_m
  num: [15800.0, 10.0]
  den: [0.001, 3.2, 15800.0, 10.0]
- type: creep
  gains: [0.003]
  time_constants_s: [1.0]
- {type: sensor, noise_std_um: 0.005}
limits:
  input_v: [0.0, 150.0]
provenance: 'Simulated seed-003 piezoelectric actuation system (P-AS: 0-150 V, about 50 um), written for issue 14 from the
  paper''s own identified Hammerstein model: Bouc-Wen (Eq. 1, d = 1.099, a = -0.5257, b = 1.019, c = -0.208, as printed)
  then G_m(s) of Eq. 3 as printed (its pole at -6.329e-4 rad/s cancels its zero at -10/1.58e4: a unit-DC second order at
  632.6 Hz, damping 0.4025, checked in test_seed003_models). Scaling: d = 1.1 cannot be um/V on a 150 V, 50 um stage (it
  would give 165 um), and the paper identifies on an input 18 sin(2 pi t - pi/2) + 18, i.e. 0-36 in the model''s input
  unit; so the Bouc-Wen input is in um-equivalent, 0.3 um per volt (input_scaling): 150 V -> 45 -> 1.099 x 45 + 0.43 =
  49.9 um. With the printed signs the loop''s rising branch lies above its falling one, 0.86 um apart (H between
  -0.428 and +0.428): 2.4 % of a 36 um stroke, the size of Table 1''s errors. What the paper''s model does not have, the
  nominal/true mismatch: an electrostrictive (quadratic) part after the hysteresis, 2e-4 /um (0.4 % of the displacement at
  18 um: even in the field, which no Bouc-Wen loop has; the compensator leaves it, ~0.1 um on Table 2''s 1 Hz sine), 0.3 %
  creep at 1 s and 5 nm rms sensor noise.'
