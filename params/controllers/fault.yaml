# Motor-health EKF (thesis 4.7, Table 4.1 defaults in safemav.fault.core.FaultParams).
fault:
  ros__parameters:
    fail_threshold: 0.5                    # L(h + 3 sigma) < 0.5 -> failed
