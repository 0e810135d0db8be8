"""Message ↔ array conversions used by several nodes (node-side: imports ROS message types)."""
from __future__ import annotations

import struct
from typing import NamedTuple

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
    if pose_cov is not None:      # a float64 array of 36 is taken as it is (no per-element conversion)
        m.pose.covariance = np.array(pose_cov, dtype=np.float64).reshape(36)
    if twist_cov is not None:
        m.twist.covariance = np.array(twist_cov, dtype=np.float64).reshape(36)
    return m


class ReferenceArrays(NamedTuple):
    """/reference's native type (type adaptation, safemav.common.localbus): K samples of the
    trajectory the controllers track, absolute times on the graph clock."""
    t: np.ndarray        # (K,) s
    r_W: np.ndarray      # (K, 3) m, position in W
    q_WB: np.ndarray     # (K, 4) [x, y, z, w]
    v_W: np.ndarray      # (K, 3) m/s
    a_W: np.ndarray      # (K, 3) m/s^2
    w_z: np.ndarray      # (K,) rad/s, yaw rate


def reference_from_msg(msg) -> ReferenceArrays | None:
    """trajectory_msgs/MultiDOFJointTrajectory → :class:`ReferenceArrays` (the subscribers' ``adapt``);
    None for a malformed message (a point without a transform): the subscriber counts it rejected."""
    try:
        return ReferenceArrays(*reference_arrays(msg, lambda s: float(s.sec) + 1e-9 * float(s.nanosec)))
    except (IndexError, AttributeError):
        return None


def reference_native(stamp_ns: int, dt_s: float, r_W, yaw, v_W, a_W, yaw_rate) -> tuple[ReferenceArrays, list]:
    """The mission's samples k = 0..K-1 at ``stamp + k dt`` → (native arrays, durations (sec, nanosec)
    of the message's points). Orientation from yaw (quat.from_yaw), as :func:`reference_cdr` encodes it."""
    K = len(yaw)
    yaw = np.asarray(yaw, float)
    q = np.zeros((K, 4))
    q[:, 2], q[:, 3] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    dur_ns = [int(k * dt_s * 1e9) for k in range(K)]          # as rclpy's Duration(seconds=k dt)
    t0 = stamp_ns * 1e-9
    t = np.array([t0 + (d // 1_000_000_000) + 1e-9 * (d % 1_000_000_000) for d in dur_ns])
    native = ReferenceArrays(t, np.asarray(r_W, float).reshape(K, 3), q, np.asarray(v_W, float).reshape(K, 3),
                             np.asarray(a_W, float).reshape(K, 3), np.asarray(yaw_rate, float).reshape(K))
    return native, [(d // 1_000_000_000, d % 1_000_000_000) for d in dur_ns]


def _cdr_string(buf: bytearray, s: str) -> None:
    b = s.encode() + b"\x00"
    buf += b"\x00" * (-(len(buf) - 4) % 4)
    buf += struct.pack("<I", len(b)) + b


_POINT_FMT: dict[int, struct.Struct] = {}


def _point_struct(offset: int) -> struct.Struct:
    """Layout of one MultiDOFJointTrajectoryPoint with one transform, velocity and acceleration,
    starting at CDR offset ``offset`` (XCDR1: primitives aligned to their size from the payload start)."""
    key = offset % 8
    if key not in _POINT_FMT:
        fmt, o = "<", offset

        def field(code, size, n=1):
            nonlocal fmt, o
            pad = -o % size
            fmt += "x" * pad + code * n
            o += pad + size * n
        field("I", 4); field("d", 8, 7)            # transforms: [1] translation, rotation
        field("I", 4); field("d", 8, 6)            # velocities: [1] linear, angular
        field("I", 4); field("d", 8, 6)            # accelerations: [1] linear, angular
        field("i", 4); field("I", 4)               # time_from_start sec, nanosec
        _POINT_FMT[key] = struct.Struct(fmt)
    return _POINT_FMT[key]


def reference_cdr(native: ReferenceArrays, stamp_ns: int, durations, frame: str = "world",
                  joint: str = "body") -> bytes:
    """The CDR bytes of the trajectory_msgs/MultiDOFJointTrajectory that :func:`reference_arrays`
    reads back as ``native`` (the bytes rclpy's serialize_message gives for it, test_rosconv): 100
    points in 0.1 ms instead of 6 ms of Python message objects (issue 18)."""
    buf = bytearray(b"\x00\x01\x00\x00")            # CDR little endian
    buf += struct.pack("<iI", stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    _cdr_string(buf, frame)
    buf += b"\x00" * (-(len(buf) - 4) % 4)
    buf += struct.pack("<I", 1)
    _cdr_string(buf, joint)
    K = len(native.t)
    buf += b"\x00" * (-(len(buf) - 4) % 4)
    buf += struct.pack("<I", K)
    r, q, v, a, wz = native.r_W, native.q_WB, native.v_W, native.a_W, native.w_z
    for k in range(K):
        st = _point_struct(len(buf) - 4)
        sec, nsec = durations[k]
        buf += st.pack(1, r[k, 0], r[k, 1], r[k, 2], q[k, 0], q[k, 1], q[k, 2], q[k, 3],
                       1, v[k, 0], v[k, 1], v[k, 2], 0.0, 0.0, wz[k],
                       1, a[k, 0], a[k, 1], a[k, 2], 0.0, 0.0, 0.0, sec, nsec)
    return bytes(buf)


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


# ------------------------------------------------------------------ reading CDR bytes (serialized subscriptions)
# For consumers that need a few fields of a fast stream (the scenario supervisor's evaluation series):
# the fields straight from the CDR bytes rclpy hands a serialized subscription, without building
# Python message objects (about half the cost of a message here, issue 18). XCDR1 little endian as
# Fast DDS writes it: 4-byte encapsulation, then each primitive aligned to its size from there.

def _cdr_align(off: int, n: int) -> int:
    return off + (-(off - 4) % n)


def _cdr_header(b: bytes) -> tuple[float, int]:
    """std_msgs/Header at the start: (stamp in s, offset after frame_id)."""
    if b[1] != 1:
        raise ValueError("not little-endian CDR")
    sec, nsec = struct.unpack_from("<iI", b, 4)
    n = struct.unpack_from("<I", b, 12)[0]
    return sec + 1e-9 * nsec, 16 + n


def odometry_pose_cdr(b: bytes) -> tuple[float, np.ndarray]:
    """nav_msgs/Odometry bytes → (stamp s, [x, y, z, qx, qy, qz, qw] of pose.pose)."""
    t, off = _cdr_header(b)
    off = _cdr_align(off, 4)
    off += 4 + struct.unpack_from("<I", b, off)[0]          # child_frame_id
    off = _cdr_align(off, 8)
    return t, np.frombuffer(b, np.float64, 7, off)


def motor_health_cdr(b: bytes) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """safemav_interfaces/MotorHealth bytes → (stamp s, health, health_lower, health_upper, failed)."""
    t, off = _cdr_header(b)
    off = _cdr_align(off, 8)
    h = np.frombuffer(b, np.float64, 18, off)
    failed = np.frombuffer(b, np.uint8, 6, off + 144).astype(bool)
    return t, h[0:6], h[6:12], h[12:18], failed


def motor_commands_cdr(b: bytes) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """safemav_interfaces/MotorCommands bytes → (stamp s, thrust_n (6,), reversed (6,) bool, failed (6,) bool)."""
    t, off = _cdr_header(b)
    off = _cdr_align(off, 8)
    thrust = np.frombuffer(b, np.float64, 6, off)
    flags = np.frombuffer(b, np.uint8, 12, off + 48).astype(bool)
    return t, thrust, flags[:6], flags[6:]


def solver_stats_cdr(b: bytes) -> tuple[float, float, bool, bool, int, int, int]:
    """safemav_interfaces/SolverStats bytes → (stamp s, solve_time_ms, fallback, deadline_missed,
    iterations, deadline_misses, fallbacks)."""
    t, off = _cdr_header(b)
    off = _cdr_align(off, 4)
    off += 4 + struct.unpack_from("<I", b, off)[0]          # solver
    off = _cdr_align(off, 8)
    solve_ms, _deadline_ms, iterations = struct.unpack_from("<2dI", b, off)
    off += 20
    off += 4 + struct.unpack_from("<I", b, off)[0]          # status
    fallback, missed = b[off] != 0, b[off + 1] != 0
    off = _cdr_align(off + 2, 8)
    _tick, misses, fallbacks = struct.unpack_from("<3Q", b, off)
    return t, solve_ms, fallback, missed, iterations, misses, fallbacks
