# Seed 002, the inverse Preisach LS-SVM feed-forward alone (Fig. 18): u = Gamma^-1(y_d), no feedback (issue 15).
# `piezo-launch config/seed002_inverse.yaml` (or ros2 run ... --params-file).  The stage config/stage_seed002_p752.yaml at 20 kHz;
# the surrogate test signal A (two sines, 1 and 3 Hz, 0.3-4.7 um: tools/seed002_model.py; B is trajectory.shape multisine,
# frequency 0.5, harmonics 8, amplitude 2.2, offset 0.3); the nominal model config/model_seed002.yaml (piezo-bench seed002 --write-model).
/**:
  ros__parameters:
    sample_rate_hz: 20000.0
trajectory:
  ros__parameters:
    shape: two_sine
    frequency: 1.0
    second_harmonic: 3
    amplitude: 1.4666666666666666
    second_amplitude: 0.7333333333333333
    offset: 0.3
    model: model_seed002.yaml         # its output_range bounds the trajectory (piezo-launch would default it; ros2 launch does not)
feedforward:
  ros__parameters:
    model: model_seed002.yaml
    inverse: preisach_lssvm
    prefilter: none
feedback:
  ros__parameters:
    model: model_seed002.yaml
    controller: none
    combine: sum
plant:
  ros__parameters:
    model: stage_seed002_p752.yaml
recorder:
  ros__parameters:
    model: model_seed002.yaml
piezo_launch:
  ros__parameters:
    duration_s: 10.0
