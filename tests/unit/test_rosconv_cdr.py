"""Fields read straight from CDR bytes (safemav.common.rosconv, for serialized subscriptions) equal the
message rclpy serializes, whatever the lengths of the frame names before them (they shift the alignment)."""
import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from safemav_interfaces.msg import MotorCommands, MotorHealth, SolverStats

from safemav.common.rosconv import motor_commands_cdr, motor_health_cdr, odometry_pose_cdr, solver_stats_cdr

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


@pytest.mark.parametrize("frame", FRAMES)
def test_motor_commands_from_cdr(frame):
    rng = np.random.default_rng(7 + len(frame))
    m = MotorCommands()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 5_000_000
    thrust = rng.normal(size=6)
    rev, failed = rng.random(6) > 0.5, rng.random(6) > 0.5
    m.thrust_n = list(thrust)
    m.reversed, m.failed = [bool(x) for x in rev], [bool(x) for x in failed]
    m.wrench_cmd, m.wrench_achieved = list(rng.normal(size=4)), list(rng.normal(size=4))
    m.saturated = True
    t, th2, rev2, f2 = motor_commands_cdr(serialize_message(m))
    assert t == pytest.approx(12.005)
    np.testing.assert_array_equal(th2, thrust)
    np.testing.assert_array_equal(rev2, rev)
    np.testing.assert_array_equal(f2, failed)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("status", ["", "ok", "fallback:qp_failed"])
def test_solver_stats_from_cdr(frame, status):
    m = SolverStats()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 10_000_000
    m.solver, m.status = "nmpc/" + frame, status
    m.solve_time_ms, m.deadline_ms, m.iterations = 1.25, 10.0, 7
    m.fallback, m.deadline_missed = True, False
    m.tick, m.deadline_misses, m.fallbacks, m.cost = 123456789012, 5, 2**40 + 3, 0.5
    assert solver_stats_cdr(serialize_message(m)) == (pytest.approx(3.01), 1.25, True, False, 7, 5, 2**40 + 3)


def test_big_endian_or_garbage_is_refused():
    with pytest.raises(ValueError):
        odometry_pose_cdr(b"\x00\x00\x00\x00" + bytes(200))
