description: thesis 3.7.2 — the AABM 10-layer wavy print path at <= 5 cm/s with the linear MPC (attitude + thrust to the emulated PixRacer); per-axis error box plot as Fig 3.20
graph: sim_lmpc
params: [missions/aabm.yaml]
duration_s: 680
end_state: Hold
end_hold_s: 1.0
evaluate: aabm
plots: [axis_box]
# the print window is the last interval in which the reference moves (the path after the transfer
# and the settling hover); thesis: per-axis error <= 1.5 cm, the goal here 0.5 cm
require: {aabm_max_axis_err_m: 0.015}
