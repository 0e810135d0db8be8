# IMU + pose error-state EKF (thesis 2.4.1); defaults in safemav.estimation.params.
estimation:
  ros__parameters:
    publish_every: 1                       # /odometry at IMU rate (400 Hz)
