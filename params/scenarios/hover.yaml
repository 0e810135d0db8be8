description: take off to 2 m and hover (NMPC + allocation through the MAVLink node and the emulator)
graph: sim_nmpc
params: [missions/hover.yaml]
duration_s: 20
evaluate: hover
evaluate_after_s: 10
require: {hover_rmse_m: 0.02}      # issue 19: hover RMSE <= 2 cm against the mismatched plant (measured 0.003 m)
