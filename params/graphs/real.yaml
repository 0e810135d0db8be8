description: the onboard graph on the NUC against the real PixRacer (serial) — mocap poses arrive on /mocap/pose from the lab's motion-capture bridge
params: [vehicles/hex_bidir.yaml, controllers/estimation.yaml, controllers/nmpc.yaml, controllers/allocation.yaml,
         controllers/fault.yaml]
processes:
  - name: link
    nodes:
      - {name: mavlink, class: "safemav.mavlink.node:MavlinkNode", params: [link/pixracer.yaml]}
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
