mission:
  ros__parameters:
    mission: hover
    takeoff_altitude_m: 2.0
