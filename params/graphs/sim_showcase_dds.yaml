description: the whole onboard graph (estimation, mission, NMPC, allocation, fault identification, px4_dds, recorder, Zenoh bridge) against the simulator over PX4's uXRCE-DDS topics — sim_showcase with the px4_dds link instead of mavlink, the emulator's DDS face (sim.link dds) instead of its MAVLink one
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/nmpc.yaml, controllers/allocation.yaml,
         controllers/fault.yaml]
# The layout of sim_showcase.yaml (issue 18): px4_dds gives the graph the MAVLink node's topics (/imu,
# /fcu/attitude, /battery, /fcu/state) and takes the same ones (/motor_commands), so the 400 Hz chain
# IMU -> estimation -> controller -> allocation -> link is handed over in-process exactly as there.
# The link's PX4 side (/fmu/out/*, /fmu/in/*) is DDS between the sim process and the onboard one, as it
# is between the Micro XRCE-DDS Agent and the NUC's graph on the vehicle. sensor_combined comes at the
# emulator's IMU rate (400 Hz, as HIGHRES_IMU over MAVLink); a real PX4 needs IMU_INTEG_RATE = 400 and
# rate_limit: 400. on sensor_combined in the client's dds_topics.yaml for the same (see sim/README.md).
compose:
  onboard: [link, estimation, control, ground, record]
local_topics: [/imu, /odometry, /motor_health, /control/wrench, /motor_commands, /reference, /nmpc/stats, /allocation/stats, /fcu/attitude]
processes:
  - name: sim
    nice_offset: 10        # below the flight graph: on the vehicle the plant and PX4 take no onboard CPU (issue 18)
    nodes:
      - {name: sim, class: "safemav.sim.node:SimNode", params: [sim/default.yaml, sim/dds.yaml]}
  - name: link
    nodes:
      - {name: px4_dds, class: "safemav.px4_dds.node:Px4DdsNode", params: [link/sim_dds.yaml]}
  - name: estimation
    nodes:
      - {name: estimation, class: "safemav.estimation.node:EstimationNode"}
      - {name: fault, class: "safemav.fault.node:FaultNode"}
  - name: control
    nodes:
      - {name: nmpc, class: "safemav.nmpc.node:NmpcNode"}
      - {name: allocation, class: "safemav.allocation.node:AllocationNode"}
      - {name: mission, class: "safemav.mission.node:MissionNode"}
  - name: ground
    nodes:
      - {name: bridge, class: "safemav_bridge.node:BridgeNode", params: [bridge.yaml]}
  - name: record
    nodes:
      - {name: recorder, class: "safemav.record.node:RecorderNode"}
