# Motor-health EKF (thesis 4.7, Table 4.1 defaults in safemav.fault.core.FaultParams).
fault:
  ros__parameters:
    fail_threshold: 0.5                    # L(h + 3 sigma) < 0.5 -> failed
    # around a commanded stop (|f_ref| < stop_thrust_n) the motors of the simulated hex_bidir spin
    # down and restart slowly (vehicles/hex_bidir.yaml sim.plant.motors: tau_up 30 ms, tau_down 45 ms,
    # thrust ~ w^2 from rest); identify this on the real vehicle.  Without it, hard yaw steps that
    # stop three motors raise false alarms (python -m safemav.fault.soak: the first at 22 s)
    tau_f_stop: 0.03
