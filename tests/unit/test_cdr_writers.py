"""safemav.common.cdr writes the bytes rclpy's serializer writes, for every type it knows, whatever the
lengths of the strings in front of the fields (they shift the alignment): the same length, the same
bytes everywhere but in the alignment padding (Fast CDR leaves padding uninitialised: it is not
zero in rclpy's output; ours is), and rclpy reads them back into the same message."""
import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from safemav_interfaces.msg import MotorCommands, MotorHealth, SolverStats
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from safemav.common import cdr

STRINGS = ["", "w", "ab", "abc", "world", "body_frame_x", "a" * 13, "ü-frame"]


def _header(m, rng, frame):
    m.header.frame_id = frame
    m.header.stamp.sec = int(rng.integers(-2**31, 2**31 - 1))
    m.header.stamp.nanosec = int(rng.integers(0, 10**9))


def _vec(v, rng, n=3):
    vals = rng.normal(size=n)
    for k, x in zip("xyzw"[:n], vals):
        setattr(v, k, float(x))


def make(kind, rng, frame, other):
    if kind == "imu":
        m = Imu(); _header(m, rng, frame)
        _vec(m.orientation, rng, 4); _vec(m.angular_velocity, rng); _vec(m.linear_acceleration, rng)
        m.orientation_covariance = rng.normal(size=9)
        m.angular_velocity_covariance = [float(x) for x in rng.normal(size=9)]   # a list is fine too
        m.linear_acceleration_covariance = rng.normal(size=9)
    elif kind == "odometry":
        m = Odometry(); _header(m, rng, frame); m.child_frame_id = other
        _vec(m.pose.pose.position, rng); _vec(m.pose.pose.orientation, rng, 4)
        _vec(m.twist.twist.linear, rng); _vec(m.twist.twist.angular, rng)
        m.pose.covariance = rng.normal(size=36); m.twist.covariance = rng.normal(size=36)
    elif kind == "health":
        m = MotorHealth(); _header(m, rng, frame)
        m.health, m.health_lower, m.health_upper = rng.random(6), rng.random(6), rng.random(6)
        m.failed = [bool(x) for x in rng.random(6) > 0.5]
        m.thrust_est_n = rng.normal(size=6)
        m.false_alarm_count = int(rng.integers(0, 2**32 - 1))
    elif kind == "commands":
        m = MotorCommands(); _header(m, rng, frame)
        m.thrust_n = rng.normal(size=6)
        m.reversed = [bool(x) for x in rng.random(6) > 0.5]
        m.failed = [bool(x) for x in rng.random(6) > 0.5]
        m.wrench_cmd, m.wrench_achieved = rng.normal(size=4), rng.normal(size=4)
        m.saturated = bool(rng.random() > 0.5)
    elif kind == "wrench":
        m = WrenchStamped(); _header(m, rng, frame)
        _vec(m.wrench.force, rng); _vec(m.wrench.torque, rng)
    else:
        m = SolverStats(); _header(m, rng, frame)
        m.solver, m.status = other, frame[::-1]
        m.solve_time_ms, m.deadline_ms, m.cost = (float(x) for x in rng.normal(size=3))
        m.iterations = int(rng.integers(0, 2**32 - 1))
        m.fallback, m.deadline_missed = bool(rng.random() > 0.5), bool(rng.random() > 0.5)
        m.tick, m.deadline_misses, m.fallbacks = (int(x) for x in rng.integers(0, 2**62, size=3))
    return m


KINDS = ["imu", "odometry", "health", "commands", "wrench", "stats"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("frame", STRINGS)
def test_bytes_equal_rclpy(kind, frame):
    for j, other in enumerate(STRINGS):
        rng = np.random.default_rng(hash((kind, frame, j)) % 2**32)
        m = make(kind, rng, frame, other)
        want = serialize_message(m)
        got = cdr.serialize(m)
        assert len(got) == len(want), (kind, frame, other)
        differ = [i for i, (a, b) in enumerate(zip(got, want)) if a != b]
        assert all(got[i] == 0 for i in differ), (kind, frame, other, differ)   # padding only
        assert deserialize_message(got, type(m)) == m, (kind, frame, other)


def test_every_kind_has_its_own_writer_and_others_fall_back_to_rclpy():
    assert all(cdr.writer_for(type(make(k, np.random.default_rng(0), "", ""))) is not None for k in KINDS)
    s = String(data="not a fast type")
    assert cdr.writer_for(String) is None
    assert cdr.serialize(s) == serialize_message(s)
