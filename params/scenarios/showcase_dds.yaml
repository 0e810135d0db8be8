description: "the showcase over PX4's uXRCE-DDS topics (graph sim_showcase_dds, the px4_dds link and the emulator's DDS face) — take-off, the 2 m square twice with the NMPC, motor 1 fails in flight, detection and recovery on five motors, the pattern continues, landing; every node running, the Zenoh bridge up, the recorder on"
graph: sim_showcase_dds
params: [missions/showcase.yaml]
set: ["sim.fault.motor=1", "sim.fault.at_s=16.0", "sim.fault.efficiency=0.0"]
fault: {motor: 1, at_s: 16.0}
duration_s: 60
end_state: Landed
end_hold_s: 1.0
evaluate: showcase
evaluate_after_s: 6
require: {recovered: true, landed: true, false_positives: 0, detection_delay_s: 0.17, altitude_loss_m: 0.3, position_rmse_m: 0.1}   # as showcase.yaml (thesis Fig 4.15-4.18 figures to beat)
