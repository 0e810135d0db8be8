# Motor-health EKF (thesis 4.7, Table 4.1 defaults in safemav.fault.core.FaultParams).
fault:
  ros__parameters:
    fail_threshold: 0.5                    # L(h + 3 sigma) < 0.5 -> failed
    # around a commanded stop (|f_ref| < stop_thrust_n) the motors of the simulated hex_bidir spin
    # down and restart slowly (vehicles/hex_bidir.yaml sim.plant.motors: tau_up 30 ms, tau_down 45 ms,
    # thrust ~ w^2 from rest); identify this on the real vehicle.  Without it, hard yaw steps that
    # stop three motors raise false alarms (python -m safemav.fault.soak: the first at 22 s)
    tau_f_stop: 0.03
    # the isolation's replay models spin the motors up and down as the simulated hex_bidir motors do
    # (vehicles/hex_bidir.yaml: tau_up 30 ms, tau_down 45 ms; the filter's tau_f 10 ms is a detection
    # tuning): with the filter's 10 ms the no-failure model could not explain a hard healthy spin-up
    # either, and the fault soak declared a motor at 90 s; identify this on the real vehicle
    isolate_tau_f: 0.03
    isolate_tau_f_down: 0.045
    # an EKF declaration must beat the no-failure model too (gain: true failures >= 460 in the recovery
    # harness, >= 139 in the EKF test simulation; the soak's false alarm 14)
    isolate_min_gain_ekf: 100.0
