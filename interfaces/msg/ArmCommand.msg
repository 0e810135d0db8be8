# Delta-arm end-effector command (thesis 2.3, 5.5) and the joint angles that realise it.
std_msgs/Header header                # frame_id: arm base frame A
geometry_msgs/Point r_ae              # end-effector position in A [m]
float64[3] joint_angles_rad           # servo angles from inverse kinematics
bool contact                          # writing segment: pen expected in contact
bool reprojected                      # command was outside the workspace and was moved onto its boundary
