description: the onboard NMPC graph (estimation, mission, NMPC, allocation, fault identification, MAVLink) against the simulator
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/nmpc.yaml, controllers/allocation.yaml,
         controllers/fault.yaml]
processes:
  - name: sim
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
