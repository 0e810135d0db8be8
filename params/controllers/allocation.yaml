# Control allocation (thesis 4.5.3, eq 4.6-4.8): weighted QP over the 64 direction patterns.
allocation:
  ros__parameters:
    weights: [10.0, 10.0, 1.0, 1.0]        # ASSUMED: roll/pitch and thrust over yaw (W of eq 4.6a)
    failure_strategy: reverse_opposite     # thesis 4.8.2: reverse the motor opposite the failed one
    # thesis 2.2.3: "inverted rotation was only used in the event of a motor failure and was completely
    # disabled during failure-free operation"
    healthy_bidirectional: false
