# Seed 004, adaptive hybrid control: the FIR controller C(z) by filtered-x NLMS (Eqs. 6-10) before the one-sided MPI inverse (issue 13):
# `piezo-launch config/seed004_adaptive.yaml` (or ros2 run ... --params-file).  The stage config/stage_seed004_dea.yaml
# (kV -> mm) at 1 kHz; Fig. 8's 5 Hz sine, 0.6 mm amplitude, 0.8 mm bias; no feedback controller (u = u_ff).
# The inverse: config/model_seed004_dea.yaml (piezo-identify --structure mpi-one-sided-inverse, 0.1 Hz record).
/**:
  ros__parameters:
    sample_rate_hz: 1000.0
trajectory:
  ros__parameters:
    shape: sine
    amplitude: 0.6
    offset: 0.2
    frequency: 5.0
    model: model_seed004_dea.yaml     # its output_range bounds the trajectory (piezo-launch would default it; ros2 launch does not)
feedforward:
  ros__parameters:
    model: model_seed004_dea.yaml
    prefilter: fxnlms
    trajectory_shape: sine
    trajectory_frequency: 5.0
    adaptive_taps: 512            # C(z): 0.512 s, 2 Hz resolution (Fig. 11's DC, 1 Hz and 3 Hz need it; 256 taps: 17.6 % RE)
    adaptive_path_taps: 256
    adaptive_mu_c: 0.004
    adaptive_mu_m: 0.004
    adaptive_divergence_rms: 0.0
feedback:
  ros__parameters:
    model: model_seed004_dea.yaml
    controller: none
    combine: sum
plant:
  ros__parameters:
    model: stage_seed004_dea.yaml
recorder:
  ros__parameters:
    model: model_seed004_dea.yaml     # the bag names kV and mm (custom_data piezo.units)
piezo_launch:
  ros__parameters:
    duration_s: 30.0
