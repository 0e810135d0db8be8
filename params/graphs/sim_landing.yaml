description: landing on a moving ground vehicle (thesis 3.6, MBZIRC 2017) — the linear-MPC graph plus the camera simulation (ground vehicle on a figure-eight + downward fisheye at 20 Hz) and the tracker; the mission runs the Fig 3.10 state machine on /target
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/mpc.yaml, sim/landing.yaml]
# one ground vehicle: the camera simulation renders it, the simulator's platform contact lands on it;
# a --set of the left key sets the right ones too
links:
  target.speed: [sim.platform.speed]
  target.arrive_s: [sim.platform.arrive_s]
  target.vehicle.lobe_m: [sim.platform.vehicle.lobe_m]
  target.vehicle.speed_var_mps: [sim.platform.vehicle.speed_var_mps]
  target.vehicle.weave_m: [sim.platform.vehicle.weave_m]
  target.vehicle.height_m: [sim.platform.vehicle.height_m]
  target.pattern.size_m: [sim.platform.size_m]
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
      - {name: sim, class: "safemav.sim.node:SimNode", params: [sim/default.yaml, sim/landing.yaml]}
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
  - name: camera
    nodes:
      - {name: target, class: "safemav.tracking.camsim:CameraSimNode"}
  - name: tracker
    nodes:
      - {name: tracker, class: "safemav.tracking.node:TrackerNode"}
  - name: record
    nodes:
      - {name: recorder, class: "safemav.record.node:RecorderNode"}
