# The simulator's PixRacer emulator offers PX4's uXRCE-DDS topics (/fmu/in, /fmu/out) instead of MAVLink
# (safemav.sim.px4_dds; graphs/sim_showcase_dds.yaml). After sim/default.yaml.
sim:
  ros__parameters:
    link: dds
    dds:
      namespace: ""                        # PX4's UXRCE_DDS_NS (px4_dds.namespace must match)
      motor_to_output: [0, 1, 2, 3, 4, 5]  # PX4 motor k+1 = plant motor k+1 (px4_dds.motor_to_output must match)
      ca_r_rev: 63                         # CA_R_REV: all six reversible (propulsion #2, bidirectional ESCs)
