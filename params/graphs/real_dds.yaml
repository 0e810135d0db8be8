description: the onboard graph on the NUC against the real PixRacer over uXRCE-DDS (PX4 >= 1.15 with the Micro XRCE-DDS Agent on the NUC) — as real.yaml with the px4_dds link instead of mavlink; mocap poses arrive on /mocap/pose from the lab's motion-capture bridge
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/nmpc.yaml, controllers/allocation.yaml,
         controllers/fault.yaml]
# Same layout as real.yaml (issue 18). The link's PX4 side (/fmu/in/*, /fmu/out/*) is DDS by nature:
# the agent is another process. px4_dds defaults: output_mode motors (direct_actuator + ActuatorMotors),
# CA_R_REV = 63 (all six reversible), motors in safemav order on PX4 motors 1..6 (a Hexa-X wiring:
# --set px4_dds.motor_to_output=[2,1,5,3,0,4]); see nodes/safemav/px4_dds/README.md.
compose:
  onboard: [link, estimation, control, ground, record]
local_topics: [/imu, /odometry, /motor_health, /control/wrench, /motor_commands, /reference, /nmpc/stats, /allocation/stats, /fcu/attitude]
processes:
  - name: link
    nodes:
      - {name: px4_dds, class: "safemav.px4_dds.node:Px4DdsNode"}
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
