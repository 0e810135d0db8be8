"""Hamilton quaternions stored [x, y, z, w] (thesis and ROS order), rotation helpers.

All functions are pure numpy; they accept and return float arrays.  ``C(q)`` is the rotation
matrix C_AB of q_AB: it maps vectors expressed in B into A (v_A = C_AB v_B).
"""
from __future__ import annotations

import math

import numpy as np

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise quaternion {q}")
    return q / n


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q, both [x, y, z, w]."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    ])


def conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix C_AB of the unit quaternion q_AB."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def from_matrix(C: np.ndarray) -> np.ndarray:
    """Unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix."""
    m = np.asarray(C, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    qa = np.array(q)
    return qa if qa[3] >= 0 else -qa


def exp(theta: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector theta (axis * angle)."""
    theta = np.asarray(theta, dtype=float)
    a = float(np.linalg.norm(theta))
    if a < 1e-9:
        q = np.array([0.5 * theta[0], 0.5 * theta[1], 0.5 * theta[2], 1.0])
        return q / np.linalg.norm(q)
    s = math.sin(0.5 * a) / a
    return np.array([theta[0] * s, theta[1] * s, theta[2] * s, math.cos(0.5 * a)])


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vector of q (shortest: the result has angle in [0, pi])."""
    q = np.asarray(q, dtype=float)
    if q[3] < 0:
        q = -q
    v = q[:3]
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        return 2.0 * v
    return 2.0 * math.atan2(n, q[3]) * v / n


def boxplus(q: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """q ⊞ δθ = q ⊗ Exp(δθ) (perturbation on the right, in the body frame)."""
    return normalize(multiply(q, exp(dtheta)))


def boxminus(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """q ⊟ p = Log(p⁻¹ ⊗ q), so that p ⊞ (q ⊟ p) = q."""
    return log(multiply(conjugate(p), q))


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return to_matrix(q) @ np.asarray(v, dtype=float)


def from_yaw(yaw_rad: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)])


def yaw(q: np.ndarray) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def from_euler(roll: float, pitch: float, yaw_: float) -> np.ndarray:
    """ZYX (yaw, then pitch, then roll) Euler angles to q."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw_ / 2), math.sin(yaw_ / 2)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def to_euler(q: np.ndarray) -> tuple[float, float, float]:
    x, y, z, w = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, yaw(q)


def angle_between(p: np.ndarray, q: np.ndarray) -> float:
    """Rotation angle in [0, pi] between two orientations."""
    d = abs(float(np.dot(p, q)) / (np.linalg.norm(p) * np.linalg.norm(q)))
    return 2.0 * math.acos(min(1.0, d))


def omega_matrix(w: np.ndarray) -> np.ndarray:
    """Ω(ω) of eq 4.1e for [x, y, z, w] storage: q̇ = ½ Ω(ω) q with ω in the body frame."""
    wx, wy, wz = w
    # q̇ = ½ q ⊗ [ω, 0]  written as a matrix acting on q = [x, y, z, w]
    return np.array([
        [0.0, wz, -wy, wx],
        [-wz, 0.0, wx, wy],
        [wy, -wx, 0.0, wz],
        [-wx, -wy, -wz, 0.0],
    ])


# ------------------------------------------------------------------ angles

def wrap_pi(a: float) -> float:
    """An angle [rad] into [-pi, pi) (scalars: math, a few hundred ns; arrays: :func:`wrap_pi_rows`)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_pi_rows(a) -> np.ndarray:
    """Angles [rad] (any shape) into [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


# ------------------------------------------------------------------ rows: the same maps over (..., 4) arrays
# Vectorised forms for whole recordings, horizons and synthetic flights; each equals its single-quaternion
# form above row by row (tests/unit/test_quat.py).

def multiply_rows(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """p ⊗ q over the last axis (both (..., 4), [x, y, z, w]; broadcast)."""
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([pw * qx + px * qw + py * qz - pz * qy, pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw, pw * qw - px * qx - py * qy - pz * qz], axis=-1)


def conjugate_rows(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float) * np.array([-1.0, -1.0, -1.0, 1.0])


def to_matrix_rows(q: np.ndarray, normalise: bool = False) -> np.ndarray:
    """(..., 4) → (..., 3, 3) rotation matrices C_AB (``normalise``: of q / |q|, for recorded quaternions)."""
    q = np.asarray(q, dtype=float)
    if normalise:
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def exp_rows(theta: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors [rad] → (..., 4) unit quaternions."""
    th = np.asarray(theta, dtype=float)
    a = np.linalg.norm(th, axis=-1, keepdims=True)
    s = np.where(a > 1e-12, np.sin(0.5 * a) / np.where(a > 1e-12, a, 1.0), 0.5)
    q = np.concatenate([th * s, np.cos(0.5 * a)], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def log_rows(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions → (..., 3) rotation vectors [rad] (the short way: w >= 0 first)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., 3:4] < 0, -q, q)
    v = q[..., :3]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    f = np.where(n > 1e-12, 2.0 * np.arctan2(n, q[..., 3:4]) / np.where(n > 1e-12, n, 1.0), 2.0)
    return v * f


def from_euler_rows(roll, pitch, yaw_) -> np.ndarray:
    """ZYX Euler angles [rad] (broadcast) → (..., 4)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw_) / 2), np.sin(np.asarray(yaw_) / 2)
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)


def to_euler_rows(q: np.ndarray) -> np.ndarray:
    """(N, 4) (or one quaternion) → (N, 3) roll, pitch, yaw [rad] (ZYX)."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    x, y, z, w = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw_ = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw_], axis=1)
