# Default parameters of the piezo control graph (ROS 2 params file: node: ros__parameters:).
# Used by `piezo-launch`, `piezo-sim run`, launch/piezo.launch.py and `ros2 run ... --params-file`.
/**:
  ros__parameters:
    clock: sim                 # sim: lock-step by sample number; wall: fixed-rate wall timers
    sample_rate_hz: 25000.0    # seed 000's dSPACE rig
    wall_rate_hz: 1000.0
trajectory:
  ros__parameters:
    shape: sine                # seed 000 Eq. 12: starts at the minimum
    amplitude: 4.5             # µm, half the stroke
    offset: 1.5                # µm, the minimum (the stage keeps ~1.3 µm at 0 V once cycled)
    frequency: 100.0           # Hz
feedforward:
  ros__parameters:
    model: model_seed000_nominal.yaml
    lead: true
feedback:
  ros__parameters:
    model: model_seed000_nominal.yaml
    controller: pid_ukf        # none | pid | pid_ukf | a registered law (or mode: FF, FB, FF+PID, FF+PID+UKF)
    combine: sum               # u = u_ff + u_fb (feedback_only, series)
    kp: 0.8                    # V/µm, seed 000 §4
    ki: 500.0                  # V/(µm s), seed 000 §4
    kd: 0.0
plant:
  ros__parameters:
    model: stage_seed000.yaml
    temperature_c: 25.0
recorder:
  ros__parameters:
    bag_dir: runs/bag
