# Control allocation (thesis 4.5.3, eq 4.6-4.8): weighted QP over the 64 direction patterns.
allocation:
  ros__parameters:
    weights: [10.0, 10.0, 1.0, 1.0]        # ASSUMED: roll/pitch and thrust over yaw (W of eq 4.6a)
    failure_strategy: reverse_opposite     # thesis 4.8.2: reverse the motor opposite the failed one
    # thesis 2.2.3: "inverted rotation was only used in the event of a motor failure and was completely
    # disabled during failure-free operation"
    healthy_bidirectional: false
    # Motor failure: the allocation half of safemav.recovery.policy (stage 1 keeps every motor in its
    # direction, stage 2 = failure_strategy with post-failure weights and t_hyst; stage rule on
    # /odometry as in the NMPC node).  ASSUMED values, see `python -m safemav.recovery.campaign`.
    recovery:
      enabled: true
      alloc_weights_post: [10.0, 10.0, 0.3, 1.0]
      t_hyst_post_s: 0.5
