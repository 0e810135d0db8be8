description: thesis Fig 4.18 — motor 3 switched off while flying the 2 m square
graph: sim_nmpc
params: [missions/square.yaml]
set: ["sim.fault.motor=3", "sim.fault.at_s=12.0", "sim.fault.efficiency=0.0"]
fault: {motor: 3, at_s: 12.0}
duration_s: 34
evaluate: fault
evaluate_after_s: 6
require: {recovered: true, false_positives: 0, detection_delay_s: 0.17, altitude_loss_m: 0.3}   # thesis Fig 4.18, as motor_failure_hover
