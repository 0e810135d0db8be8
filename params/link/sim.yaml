# MAVLink node against the PixRacer emulator (simulation).
mavlink:
  ros__parameters:
    url: udpin:127.0.0.1:14540
    output_mode: motors                    # NMPC + allocation → SET_ACTUATOR_CONTROL_TARGET
    motor_to_output: [0, 1, 2, 3, 4, 5]    # the emulator's pass-through mixer uses safemav numbering (Fig 4.3)
    imu_stamp: fcu                         # the emulator's time_usec is the sim clock
