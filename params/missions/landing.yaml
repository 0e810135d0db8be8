# Landing on a moving target (thesis 3.6.3): the Fig 3.10 state machine with the Table 3.2
# parameters (the schema defaults: safemav.tracking.landing.LandingParams).
mission:
  ros__parameters:
    mission: landing
    rate_hz: 50.0                       # ASSUMED: the reference follows the target estimate closely
    geofence_min_m: [-60.0, -40.0, -0.5]   # the figure-eight is 90 m x 45 m
    geofence_max_m: [60.0, 40.0, 30.0]
    landing:
      waypoint_xy_m: [0.0, 0.0]          # the figure-eight's cross point
      # Fig 3.9's t_Prediction (Table 3.2: 0.1 s) was tuned to counteract the thesis system's delays
      # (unsynchronised camera, a controller fed one reference point).  Here the estimate is propagated
      # to the present exactly (its stamp is the exposure time) and the MPC gets the target's velocity
      # over its whole horizon: a further 0.1 s lead put the MAV 0.1 s x v ahead of the pattern
      # (measured: 0.2 m at 3.3 m/s), so the lead is 0.
      predict_to_now: true
      t_prediction_s: 0.0
      # not in Fig 3.10: hold the altitude in LandP1/LandP2 while farther than 0.5 m from the target
      # (seen once in 14 runs before: a tracker velocity glitch threw the MAV 1.4 m ahead in LandP1,
      # it kept descending and slid off the deck's edge)
      descent_gate_xy_m: 0.5
# The linear MPC has to fly the target's speed (up to 5.7 m/s, curves of 3.5 m/s^2) and descend at
# ż_DescendingP2 = 1.8 m/s: widen its soft envelope (the lab defaults are for indoor flight).
mpc:
  ros__parameters:
    envelope:
      vel_xy_soft_max: 9.0
      vel_z_soft_max: 2.2
      tilt_soft_max_deg: 25.0
      tilt_cmd_max_deg: 35.0
