# Attitude + collective-thrust setpoint (linear MPC output, thesis 3.4), sent via SET_ATTITUDE_TARGET.
std_msgs/Header header      # frame_id: world (ENU)
geometry_msgs/Quaternion q_wb   # desired orientation of B in W
geometry_msgs/Vector3 w_b       # feed-forward body rates [rad/s] (used when use_rates is true)
float64 thrust_n            # collective thrust [N]
float64 thrust_normalized   # NaN from the MPC: the link converts thrust_n at the measured voltage (mavlink.thrust)
bool use_rates
