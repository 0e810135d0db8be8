"""Shared helpers of the node-level tests (not a test module)."""
from __future__ import annotations

import array

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Imu

from safemav.common import topics as T
from safemav.common.rosnode import s_to_stamp


def same_message(ref, other, path="msg"):
    """Field-by-field equality of an rclpy message with a decoded one (mcap_ros2 / rosbags)."""
    if hasattr(ref, "get_fields_and_field_types"):
        for f in ref.get_fields_and_field_types():
            same_message(getattr(ref, f), getattr(other, f), f"{path}.{f}")
        return
    if isinstance(ref, bytes) and len(ref) == 1 and isinstance(other, int):  # octet: bytes in rclpy
        assert ref[0] == other, f"{path}: {ref!r} != {other!r}"
        return
    if isinstance(ref, array.array) and ref.typecode == "B":  # uint8[] (image pixels): as a whole
        assert bytes(ref) == bytes(other), f"{path}: the {len(ref)} bytes differ"
        return
    if isinstance(ref, (str, bool, int, float)):
        assert ref == other, f"{path}: {ref!r} != {other!r}"
        return
    a, b = list(ref), list(other)
    assert len(a) == len(b), f"{path}: length {len(a)} != {len(b)}"
    for i, (x, y) in enumerate(zip(a, b)):
        same_message(x, y, f"{path}[{i}]")


def count_core_calls(node) -> dict:
    """Count the estimator core calls an EstimationNode makes (to step in lockstep without sleeping)."""
    n = {"imu": 0, "pose": 0}
    prop, upd = node.core.propagate, node.core.update_pose

    def propagate(*a, **k):
        n["imu"] += 1
        return prop(*a, **k)

    def update_pose(*a, **k):
        n["pose"] += 1
        return upd(*a, **k)
    node.core.propagate, node.core.update_pose = propagate, update_pose
    return n


def feed_flight(ros, flight, imu_pub, pose_pub, calls: dict, t0: float) -> None:
    """Publish a simulated flight's IMU samples and poses in delivery order, stamped t0 + t, each one
    once the estimator has taken the previous (``calls`` from :func:`count_core_calls`)."""
    for kind, i in flight.events():
        if kind == 0:
            m = Imu()
            m.header.stamp = s_to_stamp(t0 + flight.t_imu[i])
            m.header.frame_id = T.IMU_FRAME
            (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z) = map(float, flight.acc[i])
            (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) = map(float, flight.gyro[i])
            want = calls["imu"] + 1
            imu_pub.publish(m)
            assert ros.spin_until(lambda: calls["imu"] >= want, 5)
        else:
            m = PoseStamped()
            m.header.stamp = s_to_stamp(t0 + flight.t_pose[i])
            m.header.frame_id = T.WORLD_FRAME
            (m.pose.position.x, m.pose.position.y, m.pose.position.z) = map(float, flight.r_WV[i])
            (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
             m.pose.orientation.w) = map(float, flight.q_WV[i])
            want = calls["pose"] + 1
            pose_pub.publish(m)
            assert ros.spin_until(lambda: calls["pose"] >= want, 5)
