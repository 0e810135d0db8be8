# px4_dds node against the PixRacer emulator's uXRCE-DDS face (simulation, sim.link: dds).
px4_dds:
  ros__parameters:
    output_mode: motors                    # NMPC + allocation → OffboardControlMode.direct_actuator + ActuatorMotors
    motor_to_output: [0, 1, 2, 3, 4, 5]    # the emulator's PX4 motors are wired in safemav numbering (sim.dds.motor_to_output)
    ca_r_rev: 63                           # all six reversible, as the emulated PX4's CA_R_REV (sim.dds.ca_r_rev)
    imu_stamp: fcu                         # the emulator's PX4 time is the sim clock (SITL in lockstep)
    px4_timestamps: synced                 # /fmu/in timestamps on the graph clock (= the emulator's PX4 time)
