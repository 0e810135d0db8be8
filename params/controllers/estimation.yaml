# IMU + pose error-state EKF (thesis 2.4.1); defaults in safemav.estimation.params.
estimation:
  ros__parameters:
    publish_every: 1                       # /odometry at IMU rate (400 Hz)
    init:
      # The mocap marker frame V of the simulated vehicle coincides with the IMU frame (as after the lab's
      # calibration run): do not re-estimate r_SV/q_SV in flight, where hover makes them unobservable
      # and they would drift within their prior (the estimator's own tests show the calibration converging).
      estimate_calibration: false
