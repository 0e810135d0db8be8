description: thesis Fig 4.15 — motor 1 switched off while hovering; detection and recovery with the opposite motor reversed
graph: sim_nmpc
params: [missions/hover.yaml]
set: ["sim.fault.motor=1", "sim.fault.at_s=10.0", "sim.fault.efficiency=0.0"]
fault: {motor: 1, at_s: 10.0}
duration_s: 20
evaluate: fault
evaluate_after_s: 6
