# The showcase mission: take-off to 2 m, the 2 m square of thesis Fig 4.18 (twice), landing.
# A motor failure is injected by the scenario (params/scenarios/showcase.yaml).
mission:
  ros__parameters:
    mission: waypoints
    takeoff_altitude_m: 2.0
    # x, y, z [m], yaw [deg] per waypoint
    waypoints: [2.0, 0.0, 2.0, 0.0,
                2.0, 2.0, 2.0, 0.0,
                0.0, 2.0, 2.0, 0.0,
                0.0, 0.0, 2.0, 0.0]
    loops: 2
    cruise_speed_mps: 1.0
    hold_s: 2.0
    land_at_end: true
