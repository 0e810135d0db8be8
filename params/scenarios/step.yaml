description: thesis 4.8.1 — hover at (1, 0, 3) yaw 0, then the reference jumps to (-1, 0, 1) yaw 180 deg
graph: sim_nmpc
params: [missions/step.yaml]
duration_s: 22
evaluate: step
# the mission takes off to step_start; the jump happens step_hold_s after take-off completes. The
# evaluation finds the jump in the reference itself (first change of the goal).
step: {goal: [-1.0, 0.0, 1.0, 3.14159265]}
# position and yaw with the NMPC's predicted trajectories around the jump (Fig 4.12-4.13)
plots: [predictions]
require: {settle_time_s: 2.5}      # thesis 4.8.1: settles (10 cm, 10 deg) in < 2.5 s
