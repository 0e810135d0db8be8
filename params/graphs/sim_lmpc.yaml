description: the onboard linear-MPC graph (estimation, mission, linear MPC, MAVLink in attitude mode) against the simulator; the emulated PixRacer closes the attitude loop (thesis 3.4, Fig 3.1)
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/mpc.yaml]
# Real-time layout (issue 18): the 400 Hz chain IMU -> estimation -> controller -> allocation -> MAVLink
# and the recorder and bridge that take its topics run in one process; the local topics are handed
# over in-process (safemav.common.localbus) and go on DDS only when a subscriber elsewhere asks for
# them. `--split` runs the processes below as they are, every topic over DDS (the old layout).
compose:
  onboard: [link, estimation, control, record]
local_topics: [/imu, /odometry, /attitude_setpoint, /reference, /mpc/stats, /fcu/attitude]
processes:
  - name: sim
    nice_offset: 10        # below the flight graph: on the vehicle the plant and PX4 take no onboard CPU (issue 18)
    nodes:
      - {name: sim, class: "safemav.sim.node:SimNode", params: [sim/default.yaml]}
  - name: link
    nodes:
      - {name: mavlink, class: "safemav.mavlink.node:MavlinkNode", params: [link/sim.yaml, controllers/mpc.yaml]}   # mpc.yaml after sim.yaml: output_mode attitude
  - name: estimation
    nodes:
      - {name: estimation, class: "safemav.estimation.node:EstimationNode"}
  - name: control
    nodes:
      - {name: mpc, class: "safemav.mpc.node:MpcNode"}
      - {name: mission, class: "safemav.mission.node:MissionNode"}
  - name: record
    nodes:
      - {name: recorder, class: "safemav.record.node:RecorderNode"}
