# IMU + pose error-state EKF (thesis 2.4.1); defaults in safemav.estimation.params.
estimation:
  ros__parameters:
    publish_every: 1                       # /odometry at IMU rate (400 Hz)
    # The filter's noise model is the sensors' (ASSUMED until identified on the vehicle: PixRacer IMU with
    # vibration, Vicon poses); the simulated sensors of params/vehicles/*.yaml (sim.plant.imu, .mocap) use
    # the same numbers, and a unit test keeps them equal. With them the filter is consistent on simulated
    # flights (NEES in the chi2 95 % band, tests/unit/test_estimation_on_sim_flight.py). The schema
    # defaults (2 mm / 5 mrad poses, 1.5-5x noisier IMU) are pessimistic: the filter then leans on
    # integrated accelerometer noise, and its velocity error at 0.05-0.5 Hz (2.4 mm/s against 1.6 with
    # these) went straight into the linear MPC's print error (AABM max 7.3 mm against ~4 mm with these).
    imu:
      acc_noise_density: 2.0e-2            # m/s^2/sqrt(Hz)
      gyro_noise_density: 1.0e-3           # rad/s/sqrt(Hz)
      acc_bias_rw: 1.0e-3                  # m/s^3/sqrt(Hz)
      gyro_bias_rw: 2.0e-5                 # rad/s^2/sqrt(Hz)
      acc_bias_tau_s: 3600.0               # s
    pose:
      sigma_r_m: 5.0e-4                    # m, per axis
      sigma_q_rad: 2.0e-3                  # rad, per axis
    init:
      # The mocap marker frame V of the simulated vehicle coincides with the IMU frame (as after the lab's
      # calibration run): do not re-estimate r_SV/q_SV in flight, where hover makes them unobservable
      # and they would drift within their prior (the estimator's own tests show the calibration converging).
      estimate_calibration: false
