format: piezo-model/1
name: seed004-dea-nominal
sample_rate_hz: 1000.0
units: {input: kV, output: mm}
output_range: [0.0, 1.5734]
blocks:
- type: linear
  name: dea_dynamics
  num: [2910183.0]
  den: [1.0, 74.348492, 4718.3848, 143109.36, 2910183.0]
inverse:
  type: mpi_one_sided
  weights: [0.0, -1.7749958352562032, 0.5155859803405148, -0.1264225562699857, -0.3625665962188817, 0.6941802700670507, -1.314176453993885,
    1.3896699735656042, -0.712043125546335, -1.028120019331976]
  beta: [-20.52766189363181, 54.23065016649912, -50.50900526431453, 18.61094941763841, 0.6020141793844491, 0.0697067982223937]
  thresholds: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  y_scale: 1.5733538286872157
  v_scale: 4.6896091710383745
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
  linear_sum: 0.602014
  training: {source: /tmp/dea_qs.csv, samples: 40000, rmse: 0.227958, max_error: 0.761698}
  validation:
  - {source: /tmp/dea_qs2.csv, samples: 30000, rmse: 0.583566, max_error: 0.9992}
  total_s: 0.430829
provenance: 'Identified by piezo-identify --structure mpi-one-sided-inverse from dea_qs.csv, dea_qs2.csv (1000 Hz; the first
  record fitted, the others validation): seed 004''s one-sided MPI (Eqs. 1-4) as the direct inverse mm -> kV, K = 10, by linear
  least squares (Eq. 5); w_H1 folded into beta_5 (r_1 = 0, core/models/one_sided_pi.py). Fitted RMSE 0.228 kV; dea_qs2.csv:
  RMSE 0.5836 kV. The dynamics block is the stage''s with a 5 % error in both natural frequencies and damping 0.25 for 0.225
  (the nominal/true mismatch; a sweep identification of seed 004 Fig. 7 would give such a model): the fxnlms prefilter starts
  its path estimate from it. Data: config/stage_seed004_dea.yaml driven by a 0.1 Hz sine 0-5 kV of amplitude falling 1.0 ->
  0.5 over 40 s (fitted) and 0.9 -> 0.6 over 30 s (validation), 1 kHz; output_range 0 .. the fitted record''s maximum.'
