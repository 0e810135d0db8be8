description: a short print path with the linear MPC (one 0.15 m wavy layer at <= 10 cm/s after take-off to 1 m) — the linear-MPC graph's scenario test
graph: sim_lmpc
params: [missions/aabm.yaml]
set: ["mission.path_center=[-0.15,0.0,1.0]", "mission.path_radius_m=0.15", "mission.path_wave_m=0.015", "mission.path_lobes=4", "mission.path_layers=1",
      "mission.path_speed_mps=0.1", "mission.path_ramp_s=2.0", "mission.path_settle_s=3.0"]
duration_s: 30
end_state: Hold
end_hold_s: 0.5
evaluate: aabm
plots: [axis_box]
require: {aabm_max_axis_err_m: 0.015}
