# The ground vehicle of the MBZIRC 2017 landing (thesis 3.6): a figure-eight (cross point at the
# world origin = the MAV's waypoint) at `speed` (Table 3.1: 1.3-5.7 m/s) with seeded speed and
# steering changes, the 1.5 m x 1.5 m pattern on its deck 1 m above the ground (ASSUMED height).
# The camera simulation (node `target`) and the simulator's platform contact read the same values
# (YAML anchor; the graph links --set target.speed / target.arrive_s to the sim).
target:
  ros__parameters: &ground_vehicle
    speed: 3.5
    arrive_s: 24.0               # ASSUMED: the vehicle reaches the cross point ~8 s after the MAV is there
sim:
  ros__parameters:
    platform:
      <<: *ground_vehicle
      enabled: true
    plant:
      ground:
        gear_height_m: 0.30      # ASSUMED: landing legs (CoM 0.3 m above the deck when landed)
        init_xy_m: [-3.0, -4.0]  # take-off beside the figure-eight's cross point
        crash_speed_mps: 3.0     # ASSUMED: legs + deck absorb a 3 m/s touchdown
# Recording the 20 Hz 752x480 images would write 7 MB/s; the tracker's output is recorded
recorder:
  ros__parameters:
    exclude: /camera/image
