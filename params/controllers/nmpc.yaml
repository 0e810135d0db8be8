# Quaternion NMPC (thesis 4.5.2, Table 4.2): 10 ms x 2 s horizon, real-time iteration + HPIPM.
# Gains: the schema defaults (safemav.nmpc.params); Q_q = 5 I is the thesis' "low" orientation gain.
nmpc:
  ros__parameters:
    # The thesis horizon (2 s) on a geometric grid of 40 steps, the first 10 ms (safemav.nmpc.params
    # time_grid): 3x cheaper than 200 uniform 10 ms steps (bench nmpc: median 0.61 against 1.96 ms
    # here), and with the uniform grid the whole graph could not keep up in real time on two cores
    # (issue 18: the 400 Hz chain fell seconds behind the vehicle). Lockstep showcase at seed 1: RMSE
    # 0.057 m, detection 0.085 s, altitude loss 0.059 m, recovered (N = 200: 0.052 m, 0.093 s, 0.09 m).
    horizon_steps: 40
    time_grid: geometric
    dt_s: 0.01
    solver:
      n_cond: 0                            # 40 stages: no partial condensing (the benchmarked variant)
    rate_hz: 100.0
    # Offset-free NMPC (issue 19; safemav.nmpc.disturbance): a Kalman filter estimates an external force
    # (world) and moment (body) from /odometry and the NMPC's own commands; the prediction model and the
    # reference take it. Whole graph, 20 s hover: +15 % plant mass 101.5 -> 0.1 mm steady z offset, a 2 cm
    # CoM offset 131.7 -> 1.1 mm in x. Off on the ground (min_height_m) and after a motor failure.
    disturbance:
      enabled: true
    # Until session 11, 6 ms (ASSUMED): a command acts ~6 ms after the state it was computed from (real time here: IMU -> wire
    # 2.3 ms median, then the flight controller's next 250 Hz mixer step; lockstep models 4 ms). The NMPC
    # starts from the state predicted that far. Showcase seed 1 against the mismatched plant, real time:
    # without it the five-motor flight flipped at a square corner (1 of 2 runs; lockstep with 12 ms of
    # link delay too), with it RMSE 0.065 m, detection 0.060 s, altitude loss 0.150/0.195 m in 2 runs
    # (lockstep 0.066 m, 0.070 s, 0.162 m).
    # 20 ms since session 11 (safemav campaign robustness): a delay the compensation does not cover
    # costs far more than one it over-covers. Lockstep, seed 1: with 6 ms, 10 ms of extra command latency
    # already set the motors into a limit cycle (hover RMSE 0.10 m, the step never settled, motor 1's
    # failure not recovered); with 20 ms all three met their figures at +10 ms, and at 0 ms extra hover
    # 3.5 mm (3.1), step 2.44 s (2.43), showcase RMSE 0.056 m (0.054), detection 0.070 s, altitude loss
    # 0.143 m (0.13-0.14). Real time, realtime_square seeds 1-4 in a slow batch: no false declaration in
    # 3 of 4 runs with 20 ms, 0 of 4 with 6 ms.
    delay_compensation_s: 0.02
    deadline_ms: 40.0                      # core fallback only beyond this; ticks over 10 ms are counted as misses
    state_timeout_s: 0.1
    # Healthy flight uses positive thrust only (allocation: healthy_bidirectional false), so the 4-D
    # input box is the one whose every corner six unidirectional motors of Table 4.2 can produce
    # (safemav.nmpc.params.derive_input_box / the "unidirectional" preset).
    u_min: [-0.8, -0.8, -0.1, 8.0]
    u_max: [0.8, 0.8, 0.1, 36.0]
    weights:
      # ASSUMED: roll/pitch-rate weight 10x the schema default. With the small yaw-moment bound of
      # unidirectional motors the cheapest way to a 180 deg yaw step is a half flip about a horizontal
      # axis (thesis Fig 4.14, high gain), which on the simulated vehicle (motor lag) dove into the
      # ground; penalising roll/pitch rates keeps the yaw step a yaw rotation (safemav sim step).
      q_w: [2.0, 2.0, 0.2]
      qN_w: [2.0, 2.0, 0.2]
    # Motor failure (thesis 4.6, 4.8.2; safemav.recovery.policy, all values there are ASSUMED and
    # tuned in `python -m safemav.recovery.campaign`): stage 1 "stabilise" (no reversal, yaw dropped,
    # roll/pitch box of the five motors) until the roll/pitch rates and tilt are small, then stage 2
    # "recover" (the opposite motor may reverse, low yaw gain).  Keep strategy = allocation's
    # failure_strategy.
    recovery:
      enabled: true
      strategy: reverse_opposite
