"""Message ↔ array conversions used by several nodes (node-side: imports ROS message types)."""
from __future__ import annotations

import numpy as np

from . import quat


def odometry_to_state(m) -> np.ndarray:
    """nav_msgs/Odometry (pose in W, twist in the child frame B) → x = [r_WB, q_WB, v_WB, w_B] (13,)."""
    p, q = m.pose.pose.position, m.pose.pose.orientation
    lv, av = m.twist.twist.linear, m.twist.twist.angular
    q_WB = np.array([q.x, q.y, q.z, q.w])
    n = np.linalg.norm(q_WB)
    if n > 1e-6:
        q_WB = q_WB / n
    v_B = np.array([lv.x, lv.y, lv.z])
    return np.concatenate([[p.x, p.y, p.z], q_WB, quat.to_matrix(q_WB) @ v_B, [av.x, av.y, av.z]])


def fill_odometry(m, t_stamp, r_WB, q_WB, v_WB, w_B, pose_cov=None, twist_cov=None):
    """Fill a nav_msgs/Odometry: pose in W, twist (linear and angular) in B."""
    m.header.stamp = t_stamp
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = (float(x) for x in r_WB)
    q.x, q.y, q.z, q.w = (float(x) for x in q_WB)
    v_B = quat.to_matrix(np.asarray(q_WB, float)).T @ np.asarray(v_WB, float)
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = (float(x) for x in v_B)
    m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z = (float(x) for x in w_B)
    if pose_cov is not None:
        m.pose.covariance = [float(x) for x in np.asarray(pose_cov, float).reshape(36)]
    if twist_cov is not None:
        m.twist.covariance = [float(x) for x in np.asarray(twist_cov, float).reshape(36)]
    return m


def reference_arrays(msg, stamp_to_s):
    """trajectory_msgs/MultiDOFJointTrajectory → times (K,), r (K,3), q (K,4), v (K,3), a (K,3), yaw_rate (K,)."""
    t0 = stamp_to_s(msg.header.stamp)
    K = len(msg.points)
    T = np.empty(K); R = np.empty((K, 3)); Q = np.empty((K, 4)); V = np.zeros((K, 3)); A = np.zeros((K, 3))
    WZ = np.zeros(K)
    for k, pt in enumerate(msg.points):
        tr = pt.transforms[0]
        T[k] = t0 + pt.time_from_start.sec + 1e-9 * pt.time_from_start.nanosec
        R[k] = (tr.translation.x, tr.translation.y, tr.translation.z)
        Q[k] = (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
        if pt.velocities:
            v = pt.velocities[0]
            V[k] = (v.linear.x, v.linear.y, v.linear.z)
            WZ[k] = v.angular.z
        if pt.accelerations:
            a = pt.accelerations[0].linear
            A[k] = (a.x, a.y, a.z)
    return T, R, Q, V, A, WZ
