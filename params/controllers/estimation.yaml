# IMU + pose error-state EKF (thesis 2.4.1); defaults in safemav.estimation.params.
estimation:
  ros__parameters:
    publish_every: 1                       # /odometry at IMU rate (400 Hz)
    # Pose noise = the motion-capture system's (ASSUMED until measured in the lab: Vicon, sub-mm); the
    # simulated mocap of params/vehicles/*.yaml (sim.plant.mocap) uses the same numbers, and a unit test
    # keeps them equal. The IMU process noise stays at the schema's defaults, inflated over the sensor's
    # (vibration, unmodelled effects) and never below the simulated IMU's (same test): the filter is
    # then conservative, never overconfident, on simulated flights (NEES at or below the chi2 band,
    # tests/unit/test_estimation_on_sim_flight.py).
    # With the schema's pessimistic 2 mm / 5 mrad poses the filter leaned on integrated accelerometer
    # noise; its velocity error at 0.05-0.5 Hz (2.4 mm/s; 1.4 with these) went straight into the linear
    # MPC's print error (coherence 0.97, gain 0.68 s): AABM per-axis max 7.3 mm before.
    pose:
      sigma_r_m: 5.0e-4                    # m, per axis
      sigma_q_rad: 2.0e-3                  # rad, per axis
      # ASSUMED: a pose may arrive up to 100 ms before the IMU samples of its time have been processed
      # (real time on two cores: the IMU chain is handled once per 10 ms control tick, and a busy
      # moment delays it further); it waits for them. The schema's 20 ms rejected most poses of a
      # --realtime run and the estimate went ok/degraded dozens of times (issue 18).
      max_future_s: 0.1
    init:
      # The mocap marker frame V of the simulated vehicle coincides with the IMU frame (as after the lab's
      # calibration run): do not re-estimate r_SV/q_SV in flight, where hover makes them unobservable
      # and they would drift within their prior (the estimator's own tests show the calibration converging).
      estimate_calibration: false
    timeouts:
      # ASSUMED: 'degraded' after 0.25 s without an accepted pose (schema: 0.1 s). A pose may now wait
      # up to pose.max_future_s = 0.1 s for the IMU before it is fused (and counts as accepted), and a
      # late one is fused at its own, older stamp: with 0.1 s the status blinked ok/degraded in healthy
      # lockstep flight when a mocap sample came 60 ms late (composed onboard process, issue 18).
      degraded_s: 0.25
