# clock: wall — every node on a 1 kHz wall timer with latest-value semantics, as a hardware driver runs.
#   piezo-launch config/wall.yaml --out runs/wall            (composed; add --processes for one per node)
# duration_s is wall time here.  The simulated stage runs at sample_rate_hz inside the plant node and is
# advanced by the wall time elapsed between two timer ticks.
#
# Gains: the paper's Kp 0.8 V/µm is for its 25 kHz loop.  At 1 kHz the stage (1.74 µm/V static gain,
# dynamics far faster than 1 ms) is a gain behind one sample of delay, so the proportional loop has a
# pole at z = -Kp G: Kp must stay below 1 / 1.74 = 0.57 V/µm.  Kp 0.3, Ki 300 (UKF-tuned Ki kept within
# 100..400) keep it well damped; measured with the cores at 1 kHz on a 10 Hz sine: FB 0.23 µm RMSE,
# FF+PID 0.21 µm (the paper gains give 9.4 µm: unstable).
/**:
  ros__parameters:
    clock: wall
    wall_rate_hz: 1000.0
    sample_rate_hz: 12500.0
trajectory:
  ros__parameters:
    shape: sine
    frequency: 10.0
feedback:
  ros__parameters:
    mode: FF+PID
    kp: 0.3
    ki: 300.0
    ki_min: 100.0
    ki_max: 400.0
piezo_launch:
  ros__parameters:
    duration_s: 3.0
