# Aerial writing: the mission takes off and holds (the writing node then approaches the wall, writes,
# retreats and commands the landing).
mission:
  ros__parameters:
    mission: hover
    takeoff_altitude_m: 1.5              # text centre height (writing.surface_r_WT_m)
    takeoff_speed_mps: 0.6
