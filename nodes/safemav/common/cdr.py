"""CDR bytes of the graph's fast messages without rclpy's serializer (node-side: reads ROS messages).

Why: rclpy's ``serialize_message`` costs about 70 µs per message on this class of machine (cProfile of
the onboard process, issue 18): the in-process recorder of a composed graph serializes /imu,
/odometry and /motor_health at 400 Hz each, a tenth of a core in all. These writers read the fields
and pack them with one ``struct`` format per type, in a few µs, and give exactly the bytes rclpy
would (XCDR1 little endian as Fast DDS writes it: the 4-byte encapsulation header, then every
primitive aligned to its own size counted from after that header, no trailing padding); a test
compares them byte for byte with rclpy's for random messages of every type here.

:func:`serialize` takes any message: the types without a writer here go to rclpy's serializer.
"""
from __future__ import annotations

import struct
from typing import Callable

import numpy as np

_ENCAPSULATION = b"\x00\x01\x00\x00"


def _f64(a, n: int) -> bytes:
    """A float64[n] field (rclpy keeps them as numpy arrays; a list is accepted too)."""
    if isinstance(a, np.ndarray) and a.dtype == np.float64:
        return a.tobytes()
    return struct.pack(f"<{n}d", *a)


def _bools(a) -> bytes:
    return bytes(1 if x else 0 for x in a)


def _string(s: str) -> bytes:
    """CDR string: uint32 length including the NUL, the bytes, the NUL (alignment is the caller's)."""
    b = s.encode()
    return struct.pack("<I", len(b) + 1) + b + b"\x00"


def _pad(n: int, align: int) -> bytes:
    """Padding after ``n`` bytes of payload (counted after the encapsulation header)."""
    return b"\x00" * (-n % align)


def _header(h) -> bytes:
    """std_msgs/Header: int32 sec, uint32 nanosec, string frame_id (payload bytes, no encapsulation)."""
    st = h.stamp
    return struct.pack("<iI", st.sec, st.nanosec) + _string(h.frame_id)


def _aligned(parts: list[bytes], align: int) -> list[bytes]:
    n = sum(len(p) for p in parts)
    pad = -n % align
    if pad:
        parts.append(b"\x00" * pad)
    return parts


def imu_cdr(m) -> bytes:
    """sensor_msgs/Imu."""
    o, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
    p = _aligned([_header(m.header)], 8)
    p.append(struct.pack("<4d", o.x, o.y, o.z, o.w))
    p.append(_f64(m.orientation_covariance, 9))
    p.append(struct.pack("<3d", w.x, w.y, w.z))
    p.append(_f64(m.angular_velocity_covariance, 9))
    p.append(struct.pack("<3d", a.x, a.y, a.z))
    p.append(_f64(m.linear_acceleration_covariance, 9))
    return _ENCAPSULATION + b"".join(p)


def odometry_cdr(m) -> bytes:
    """nav_msgs/Odometry."""
    pp, pq = m.pose.pose.position, m.pose.pose.orientation
    tl, ta = m.twist.twist.linear, m.twist.twist.angular
    p = [_header(m.header)]
    p = _aligned(p, 4)
    p.append(_string(m.child_frame_id))
    p = _aligned(p, 8)
    p.append(struct.pack("<7d", pp.x, pp.y, pp.z, pq.x, pq.y, pq.z, pq.w))
    p.append(_f64(m.pose.covariance, 36))
    p.append(struct.pack("<6d", tl.x, tl.y, tl.z, ta.x, ta.y, ta.z))
    p.append(_f64(m.twist.covariance, 36))
    return _ENCAPSULATION + b"".join(p)


def motor_health_cdr(m) -> bytes:
    """safemav_interfaces/MotorHealth."""
    p = _aligned([_header(m.header)], 8)
    p += [_f64(m.health, 6), _f64(m.health_lower, 6), _f64(m.health_upper, 6), _bools(m.failed)]
    p = _aligned(p, 8)
    p.append(_f64(m.thrust_est_n, 6))
    p.append(struct.pack("<I", m.false_alarm_count))      # offset a multiple of 8 here: aligned
    return _ENCAPSULATION + b"".join(p)


def motor_commands_cdr(m) -> bytes:
    """safemav_interfaces/MotorCommands."""
    p = _aligned([_header(m.header)], 8)
    p += [_f64(m.thrust_n, 6), _bools(m.reversed), _bools(m.failed)]
    p = _aligned(p, 8)
    p += [_f64(m.wrench_cmd, 4), _f64(m.wrench_achieved, 4), b"\x01" if m.saturated else b"\x00"]
    return _ENCAPSULATION + b"".join(p)


def wrench_stamped_cdr(m) -> bytes:
    """geometry_msgs/WrenchStamped."""
    f, t = m.wrench.force, m.wrench.torque
    p = _aligned([_header(m.header)], 8)
    p.append(struct.pack("<6d", f.x, f.y, f.z, t.x, t.y, t.z))
    return _ENCAPSULATION + b"".join(p)


def solver_stats_cdr(m) -> bytes:
    """safemav_interfaces/SolverStats."""
    p = [_header(m.header)]
    p = _aligned(p, 4)
    p.append(_string(m.solver))
    p = _aligned(p, 8)
    p.append(struct.pack("<2dI", m.solve_time_ms, m.deadline_ms, m.iterations))
    p.append(_string(m.status))     # uint32 length right after a uint32: aligned
    p.append(b"\x01" if m.fallback else b"\x00")
    p.append(b"\x01" if m.deadline_missed else b"\x00")
    p = _aligned(p, 8)
    p.append(struct.pack("<3Qd", m.tick, m.deadline_misses, m.fallbacks, m.cost))
    return _ENCAPSULATION + b"".join(p)


def _writers() -> dict[type, Callable]:
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from safemav_interfaces.msg import MotorCommands, MotorHealth, SolverStats
    from sensor_msgs.msg import Imu
    return {Imu: imu_cdr, Odometry: odometry_cdr, MotorHealth: motor_health_cdr,
            MotorCommands: motor_commands_cdr, WrenchStamped: wrench_stamped_cdr, SolverStats: solver_stats_cdr}


_WRITERS: dict[type, Callable] | None = None


def writer_for(msg_type) -> Callable | None:
    """The fast writer of a message type, or None (rclpy's serializer then)."""
    global _WRITERS
    if _WRITERS is None:
        _WRITERS = _writers()
    return _WRITERS.get(msg_type)


def serialize(msg) -> bytes:
    """The message's CDR bytes: a writer of this module when the type has one, else rclpy's."""
    w = writer_for(type(msg))
    if w is not None:
        return w(msg)
    from rclpy.serialization import serialize_message
    return serialize_message(msg)
