description: the onboard NMPC graph (estimation, mission, NMPC, allocation, fault identification, MAVLink) against the simulator
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/nmpc.yaml, controllers/allocation.yaml,
         controllers/fault.yaml]
# Real-time layout (issue 18): the 400 Hz chain IMU -> estimation -> controller -> allocation -> MAVLink
# and the recorder and bridge that take its topics run in one process; the local topics are handed
# over in-process (safemav.common.localbus) and go on DDS only when a subscriber elsewhere asks for
# them. `--split` runs the processes below as they are, every topic over DDS (the old layout).
compose:
  onboard: [link, estimation, control, record]
local_topics: [/imu, /odometry, /motor_health, /control/wrench, /motor_commands, /reference, /nmpc/stats, /allocation/stats, /fcu/attitude]
processes:
  - name: sim
    nice_offset: 10        # below the flight graph: on the vehicle the plant and PX4 take no onboard CPU (issue 18)
    nodes:
      - {name: sim, class: "safemav.sim.node:SimNode", params: [sim/default.yaml]}
  - name: link
    nodes:
      - {name: mavlink, class: "safemav.mavlink.node:MavlinkNode", params: [link/sim.yaml]}
  - name: estimation
    nodes:
      - {name: estimation, class: "safemav.estimation.node:EstimationNode"}
      - {name: fault, class: "safemav.fault.node:FaultNode"}
  - name: control
    nodes:
      - {name: nmpc, class: "safemav.nmpc.node:NmpcNode"}
      - {name: allocation, class: "safemav.allocation.node:AllocationNode"}
      - {name: mission, class: "safemav.mission.node:MissionNode"}
  - name: record
    nodes:
      - {name: recorder, class: "safemav.record.node:RecorderNode"}
