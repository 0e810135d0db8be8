description: hover, then the motion-capture stream drops out for 0.5 s at t = 10 s (issue 5) — the estimator keeps propagating on the IMU, reports degraded, and the vehicle keeps flying
graph: sim_nmpc
params: [missions/hover.yaml]
set: ["sim.mocap_dropout.at_s=10.0", "sim.mocap_dropout.duration_s=0.5"]
duration_s: 16
evaluate: hover
evaluate_after_s: 8
require: {hover_rmse_m: 0.10, position_max_err_m: 0.3}   # 0.5 s on the IMU alone: drift, no divergence
