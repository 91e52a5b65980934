# Seed 003, the inverse Bouc-Wen alone (seed 003's "compensator": the feed-forward, no feedback) (issue 14):
# `piezo-launch config/seed003_compensator.yaml` (or ros2 run ... --params-file).  The stage config/stage_seed003.yaml at 10 kHz;
# Table 2's 10 Hz sine, 0-36 um (amplitude 18); the nominal model config/model_seed003.yaml (piezo-bench seed003 --write-model).
/**:
  ros__parameters:
    sample_rate_hz: 10000.0
trajectory:
  ros__parameters:
    shape: sine
    amplitude: 18.0
    offset: 0.0
    frequency: 10.0
    model: model_seed003.yaml         # its output_range bounds the trajectory (piezo-launch would default it; ros2 launch does not)
feedforward:
  ros__parameters:
    model: model_seed003.yaml
    inverse: bouc_wen
    prefilter: none
    trajectory_shape: sine
    trajectory_frequency: 10.0
feedback:
  ros__parameters:
    model: model_seed003.yaml
    controller: none
    combine: sum
plant:
  ros__parameters:
    model: stage_seed003.yaml
recorder:
  ros__parameters:
    model: model_seed003.yaml
piezo_launch:
  ros__parameters:
    duration_s: 2.0
