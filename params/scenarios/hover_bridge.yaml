description: take off to 2 m and hover with the Zenoh bridge up (the sim_showcase graph; the recorder is optional) — for a ground station to watch, command, or be killed mid-flight (issue 11)
graph: sim_showcase
params: [missions/hover.yaml]
duration_s: 16
evaluate: hover
evaluate_after_s: 6
require: {hover_rmse_m: 0.05}      # as hover, with the bridge and a ground station's link-loss test
