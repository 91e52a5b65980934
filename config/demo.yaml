# `make demo`: 100 Hz sine, each controller mode in turn, switched at run time (0.2 s each).
feedback:
  ros__parameters:
    mode: FB
piezo_launch:
  ros__parameters:
    duration_s: 0.8
    schedule: ["0.2 feedback.mode:=FF", "0.4 feedback.mode:=FF+PID", "0.6 feedback.mode:=FF+PID+UKF"]
