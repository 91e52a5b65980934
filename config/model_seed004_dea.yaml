format: piezo-model/1
name: seed004-dea-nominal
sample_rate_hz: 1000.0
units: {input: kV, output: mm}
output_range: [0.0, 1.7974366921891447]
blocks:
- type: linear
  name: dea_dynamics
  num: [2915679.9789273394]
  den: [1.0, 74.37846271079978, 4723.168859626621, 143327.2017338564, 2915679.9789273394]
inverse:
  type: mpi_one_sided
  weights: [0.0, -1.5597293706945483, 0.35225075616266793, -0.2127374764769487, 0.08870796823974522, -0.20515880686515015,
    0.3927631599383206, -0.3047748468943084, -0.30392047291897206, 0.13497018098476002]
  beta: [12.254786619261717, -32.643741456788106, 32.357325565145864, -14.993695486563825, 5.336200505666655, 0.03364404114133464]
  thresholds: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  y_scale: 1.7974366921891447
  v_scale: 4.962529915108842
limits:
  input_v: [0.0, 5.0]
identification:
  structure: mpi-one-sided-inverse
  one_sided: true
  fs_hz: 1000.0
  units: {input: kV, output: mm}
  operators: 10
  rank: 15
  width: 15
  linear_sum: 5.3362
  training: {source: stage_seed004_dea.yaml 0.1 Hz fitted record, samples: 120000, rmse: 0.146721, max_error: 0.621527}
  validation:
  - {source: stage_seed004_dea.yaml 0.1 Hz validation record, samples: 60000, rmse: 0.170432, max_error: 0.616453}
  total_s: 0.631079
provenance: 'Written by piezo-bench seed004 --write-model (piezo_control/tools/seed004_model.py): the one-sided MPI inverse
  identified from the simulated stage stage_seed004_dea.yaml (0.1 Hz records of from-0 and biased loops, 1 kHz) as piezo-identify
  --structure mpi-one-sided-inverse --model-units kV mm does: fitted RMSE 0.1467 kV, validation 0.1704 kV. seed 004''s one-sided
  MPI (Eqs. 1-4) as the direct inverse mm -> kV, K = 10, by linear least squares (Eq. 5); w_H1 folded into beta_5 (r_1 = 0,
  core/models/one_sided_pi.py). Fitted RMSE 0.1467 kV; stage_seed004_dea.yaml 0.1 Hz validation record: RMSE 0.1704 kV. The
  dynamics are the stage''s two modes with a 5 % error in both natural frequencies and damping 0.25 for 0.225 (the nominal/true
  mismatch a sweep identification of seed 004 Fig. 7 would leave): the fxnlms prefilter starts its path estimate from it.'
