# MAVLink node against the real PixRacer over its USB serial port.
mavlink:
  ros__parameters:
    url: serial:/dev/ttyACM0:921600
    output_mode: motors                    # needs PX4 <= 1.13 + pass-through mixer (see nodes/safemav/mavlink/README.md)
