format: piezo-model/1
name: seed002-p752-nominal
sample_rate_hz: 20000.0
blocks:
- {type: preisach_lssvm, name: preisach, sidecar: model_seed002.forward.npz, sha256: ba21549653d46fa9cf632232b0c511228dfbcd63653017e9e4b3670f86c01352}
- type: linear
  name: g_eq1
  num: [5095.0, 120000000.0, 700000000000.0, 4650000000000000.0]
  den: [1.0, 9501.0, 244000000.0, 1300000000000.0, 5200000000000000.0]
inverse: {type: preisach_lssvm, sidecar: model_seed002.inverse.npz, sha256: 592ed037a89893437f0a493b0bdf51ab4ff2931b873863ef4e8672e683c2cc97}
limits:
  input_v: [-2.0, 12.0]
output_range: [0.0, 5.812]
identification:
  structure: preisach-lssvm
  daq_rate_hz: 50.0
  operators: 55
  pso: {n_particles: 30, iterations: 100, seed: 0}
  fit_s: 273.2
  forward:
    C: 1071690.0
    sigma2: 10000.0
    n_support: 1500
    folds: 3
    nfev: 3030
    bias_um: -1.382
    cv_rmse_um: 0.0184069
    held_out_rmse_um: {A: 0.026724, B: 0.0140486}
  inverse:
    C: 10000000.0
    sigma2: 6987.88
    n_support: 1500
    folds: 3
    nfev: 3030
    bias_v: 23.7563
    cv_rmse_v: 0.0225192
    held_out_rmse_v: {A: 0.0253801, B: 0.0259679}
provenance: 'Written by piezo-bench seed002 --write-model (piezo_control/tools/seed002_model.py): seed 002''s modified Preisach
  model (55 stop operators and an LS-SVM, C and sigma^2 by Table 1''s particle swarm on a 3-fold cross-validation) identified
  from the simulated P-752 stage (config/stage_seed002_p752.yaml) read at 50 Hz; the forward block in Eq. 1''s DC-gain units
  (um / 0.894), then Eq. 1 as printed; the inverse (um -> V) trained with input and output swapped. Held-out records: the
  surrogate test signals A and B.'
