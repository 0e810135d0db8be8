# A short square (1 m sides at 1.5 m), held 1 s at each corner, then landing: the real-time scenario
# (safemav sim realtime_square --realtime) flies it with the whole onboard graph.
mission:
  ros__parameters:
    mission: waypoints
    takeoff_altitude_m: 1.5
    waypoints: [1.0, 0.0, 1.5, 0.0,  1.0, 1.0, 1.5, 0.0,  0.0, 1.0, 1.5, 0.0,  0.0, 0.0, 1.5, 0.0]
    loops: 1
    land_at_end: true
    hold_s: 1.0
