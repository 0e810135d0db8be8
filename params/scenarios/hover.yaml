description: take off to 2 m and hover (NMPC + allocation through the MAVLink node and the emulator)
graph: sim_nmpc
params: [missions/hover.yaml]
duration_s: 20
evaluate: hover
evaluate_after_s: 10
