"""Fields read straight from CDR bytes (safemav.common.rosconv, for serialized subscriptions) equal the
message rclpy serializes, whatever the lengths of the frame names before them (they shift the alignment)."""
import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from safemav_interfaces.msg import MotorHealth

from safemav.common.rosconv import motor_health_cdr, odometry_pose_cdr

FRAMES = ["", "w", "world", "body_frame_x", "a" * 13]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("child", FRAMES)
def test_odometry_pose_from_cdr(frame, child):
    rng = np.random.default_rng(len(frame) * 31 + len(child))
    m = Odometry()
    m.header.frame_id, m.child_frame_id = frame, child
    m.header.stamp.sec, m.header.stamp.nanosec = 1234, 567_891_000
    v = rng.normal(size=7)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = (float(x) for x in v)
    m.pose.covariance = [float(x) for x in rng.normal(size=36)]
    t, pose = odometry_pose_cdr(serialize_message(m))
    assert t == pytest.approx(1234.567891, abs=1e-9)
    np.testing.assert_array_equal(pose, v)


@pytest.mark.parametrize("frame", FRAMES)
def test_motor_health_from_cdr(frame):
    rng = np.random.default_rng(len(frame))
    m = MotorHealth()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 7, 250_000_000
    h, lo, up = rng.random(6), rng.random(6), rng.random(6)
    failed = rng.random(6) > 0.5
    m.health, m.health_lower, m.health_upper = list(h), list(lo), list(up)
    m.failed = [bool(x) for x in failed]
    m.thrust_est_n = list(rng.random(6))
    t, h2, lo2, up2, f2 = motor_health_cdr(serialize_message(m))
    assert t == pytest.approx(7.25)
    np.testing.assert_array_equal(h2, h)
    np.testing.assert_array_equal(lo2, lo)
    np.testing.assert_array_equal(up2, up)
    np.testing.assert_array_equal(f2, failed)


def test_big_endian_or_garbage_is_refused():
    with pytest.raises(ValueError):
        odometry_pose_cdr(b"\x00\x00\x00\x00" + bytes(200))
