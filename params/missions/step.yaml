# Thesis 4.8.1: hover at (1, 0, 3) yaw 0, then the reference jumps to (-1, 0, 1) yaw 180 deg.
mission:
  ros__parameters:
    mission: step
    step_start: [1.0, 0.0, 3.0, 0.0]
    step_goal: [-1.0, 0.0, 1.0, 180.0]
    step_hold_s: 6.0
