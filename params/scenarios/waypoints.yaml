description: the 2 m square at 2 m height (thesis Fig 4.18) with the NMPC + allocation through the MAVLink node and the emulator
graph: sim_nmpc
params: [missions/square.yaml]
duration_s: 30
evaluate: mission
evaluate_after_s: 6
require: {position_rmse_m: 0.05}   # issue 19: square RMSE <= 5 cm against the mismatched plant (measured 0.020 m)
