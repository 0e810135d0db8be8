# Thesis Fig 4.18: the 2 m square at 2 m height, setpoints flown with the NMPC + allocation.
mission:
  ros__parameters:
    mission: waypoints
    takeoff_altitude_m: 2.0
    waypoints: [2.0, 0.0, 2.0, 0.0,  2.0, 2.0, 2.0, 0.0,  0.0, 2.0, 2.0, 0.0,  0.0, 0.0, 2.0, 0.0]
    loops: 1
    land_at_end: false
