# Seed 001, PID control (issue 12): `piezo-launch config/seed001_pid.yaml` (or ros2 run ... --params-file).
# The stage config/stage_seed001.yaml at 2 kHz; the dynamic sinusoid of §3.2; Table 2's gains converted from per
# sample (Kp 0.278, Ki 0.197 x 2000, Kd 0.0025 / 2000); Eq. 2's filter alpha 0.9.
# PID alone: the model file gives the voltage limits only.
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
    model: model_seed001_mrpi.yaml
    prefilter: none
    inverse: none
    trajectory_shape: exp_chirp
    trajectory_frequency: 96.6
feedback:
  ros__parameters:
    model: model_seed001_mrpi.yaml
    pea_voltage_limits_v: [0.0, 100.0]
    controller: pid
    combine: feedback_only
    kp: 0.278
    ki: 394.0
    kd: 1.25e-06
    measurement_filter_alpha: 0.9
plant:
  ros__parameters:
    model: stage_seed001.yaml
piezo_launch:
  ros__parameters:
    duration_s: 4.0
