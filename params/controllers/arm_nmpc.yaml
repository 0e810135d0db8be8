# Aerial writing (thesis ch. 5): the hybrid MAV-arm NMPC node "writing" (safemav.arm.node) and the
# allocation of the writing MAV.  NMPC model = Table 5.1 (safemav.arm.nmpc defaults); the gains of
# eq 5.7 are not given by the thesis: ASSUMED (schema defaults, tuned in safemav.arm.closedloop).
writing:
  ros__parameters:
    text: RSS                            # --set writing.text=E=mc^2 / Hello
    height_m: 0.10                       # thesis: sizes 10-40 cm
    speed_mps: 0.075                     # thesis RSS: 7.5 cm/s (sweep 7.5-27.5 cm/s)
    accel_mps2: 0.025                    # thesis RSS: 2.5 cm/s^2
    surface_r_WT_m: [1.0, 0.0, 1.5]      # the simulated wall x_W = 1 m; text centred at 1.5 m height
    rate_hz: 100.0
    tick_deadline_ms: 10.0
    sequence:
      settle_s: 3.0
      approach_speed_mps: 0.3            # ASSUMED
      dwell_s: 1.5
      land_after: true
    nmpc:
      horizon_steps: 50                  # ASSUMED: 50 x 40 ms = 2 s (thesis 200 x 10 ms = 2 s)
      dt_s: 0.04
      deadline_ms: 40.0
# thesis 5.7: motor reversal is disabled on the aerial manipulator (unidirectional ESCs)
allocation:
  ros__parameters:
    allow_reversal: false
    healthy_bidirectional: false
    follow_health: false                 # no fault EKF in the writing graph
    recovery:
      enabled: false
