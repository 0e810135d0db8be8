# Moving-target estimate (thesis 3.6.2, eq 3.20-3.25): constant-velocity model, tangent-space orientation.
std_msgs/Header header              # frame_id: world (ENU)
geometry_msgs/Pose pose             # target pattern frame T in W
geometry_msgs/Vector3 velocity      # v_WT [m/s]
float64 yaw_rate                    # [rad/s]
float64[] covariance                # row-major, state order [r(3), v(3), theta(3), yaw_rate]; size dim*dim
uint8 dim
bool valid
float64 time_since_detection_s
uint32 tracked_keypoints
