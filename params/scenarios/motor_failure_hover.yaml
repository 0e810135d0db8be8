description: thesis Fig 4.15 — motor 1 switched off while hovering; detection and recovery with the opposite motor reversed
graph: sim_nmpc
params: [missions/hover.yaml]
set: ["sim.fault.motor=1", "sim.fault.at_s=10.0", "sim.fault.efficiency=0.0"]
fault: {motor: 1, at_s: 10.0}
duration_s: 20
evaluate: fault
evaluate_after_s: 6
require: {recovered: true, false_positives: 0, detection_delay_s: 0.17, altitude_loss_m: 0.3}   # thesis Fig 4.15: 0.16-0.18 s, 0.3-0.52 m (numbers to beat)
