"""Aerial manipulation (thesis 2.3 and ch. 5): delta arm kinematics, writing trajectories,
extrinsics calibration and the hybrid MAV-arm NMPC.  Pure cores, no ROS."""
