# Seed 001, Proposed hybrid control (issue 12): `piezo-launch config/seed001_dbpnn.yaml` (or ros2 run ... --params-file).
# The stage config/stage_seed001.yaml at 2 kHz; the dynamic sinusoid of §3.2; Table 2's gains converted from per
# sample (Kp 0.318, Ki 0.323 x 2000, Kd 0.002 / 2000); Eq. 2's filter alpha 0.9.
# u = inverse(y_d) + PID, the inverse identified by piezo-bench seed001 (seed 0).
# Written from piezo_control.tools.seed001.scheme_overrides; test/test_seed001_bench.py checks they agree.
/**:
  ros__parameters:
    sample_rate_hz: 2000.0
trajectory:
  ros__parameters:
    shape: exp_chirp
    amplitude: 5.9
    offset: 1.8
    chirp_start_hz: 0.2
    frequency: 96.6
    chirp_duration_s: 4.0
    envelope_rate_per_s: -0.32
    offset_rate_per_s: 0.04
feedforward:
  ros__parameters:
    model: model_seed001_dbpnn.yaml
    prefilter: none
    inverse: dbpnn
    trajectory_shape: exp_chirp
    trajectory_frequency: 96.6
feedback:
  ros__parameters:
    model: model_seed001_dbpnn.yaml
    pea_voltage_limits_v: [0.0, 100.0]
    controller: pid
    combine: sum
    kp: 0.318
    ki: 646.0
    kd: 1e-06
    measurement_filter_alpha: 0.9
plant:
  ros__parameters:
    model: stage_seed001.yaml
piezo_launch:
  ros__parameters:
    duration_s: 4.0
