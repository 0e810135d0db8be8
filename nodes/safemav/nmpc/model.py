"""Hexacopter rigid-body model of thesis eq 4.1 in CasADi (for the NMPC) and numpy (for plants).

State x = [r_WB (3), q_WB xyzw (4), v_WB (3), w_B (3)] (13), input u = [M_B (3), T] (4).
Tangent (error) state dx = [dr, dtheta, dv, dw] (12) with q = q_bar ⊗ Exp(dtheta) (thesis 4.5.2).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from safemav.common.vehicle import G

NX, NDX, NU = 13, 12, 4
_EPS = 1e-24


# ------------------------------------------------------------------ CasADi quaternion helpers

def ca_qmul(p, q):
    px, py, pz, pw = p[0], p[1], p[2], p[3]
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    return ca.vertcat(pw * qx + px * qw + py * qz - pz * qy,
                      pw * qy - px * qz + py * qw + pz * qx,
                      pw * qz + px * qy - py * qx + pz * qw,
                      pw * qw - px * qx - py * qy - pz * qz)


def ca_qconj(q):
    return ca.vertcat(-q[0], -q[1], -q[2], q[3])


def ca_qmat(q):
    x, y, z, w = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def ca_qexp(th):
    """Exp of a rotation vector, smooth at 0 (sinc written with a guarded norm)."""
    a2 = ca.dot(th, th)
    a = ca.sqrt(a2 + _EPS)
    s = ca.if_else(a2 < 1e-12, 0.5 - a2 / 48.0, ca.sin(0.5 * a) / a)
    c = ca.if_else(a2 < 1e-12, 1.0 - a2 / 8.0, ca.cos(0.5 * a))
    return ca.vertcat(th * s, c)


def ca_qlog(q):
    """Log (rotation vector, angle in [0, pi]) of a unit quaternion, smooth at identity."""
    sg = ca.if_else(q[3] < 0, -1.0, 1.0)
    v = sg * q[0:3]
    w = sg * q[3]
    n2 = ca.dot(v, v)
    n = ca.sqrt(n2 + _EPS)
    f = ca.if_else(n2 < 1e-12, 2.0 / w, 2.0 * ca.atan2(n, w) / n)
    return f * v


def ca_plus(x, dx):
    q = ca_qmul(x[3:7], ca_qexp(dx[3:6]))
    return ca.vertcat(x[0:3] + dx[0:3], q, x[7:10] + dx[6:9], x[10:13] + dx[9:12])


def ca_minus(x1, x0):
    """x1 ⊟ x0 such that x0 ⊞ (x1 ⊟ x0) = x1."""
    dth = ca_qlog(ca_qmul(ca_qconj(x0[3:7]), x1[3:7]))
    return ca.vertcat(x1[0:3] - x0[0:3], dth, x1[7:10] - x0[7:10], x1[10:13] - x0[10:13])


def ca_xdot(x, u, mass, J, f_W=None, m_B=None):
    """Continuous dynamics eq 4.1 (J is the 3-vector of principal inertias), plus an external force
    f_W (world, N) and moment m_B (body, N m) when given (the disturbance observer's, issue 19)."""
    q = x[3:7]
    v = x[7:10]
    w = x[10:13]
    M = u[0:3]
    T = u[3]
    qdot = 0.5 * ca_qmul(q, ca.vertcat(w, 0))
    C = ca_qmat(q)
    vdot = C[:, 2] * (T / mass) + ca.DM([0, 0, -G])
    if f_W is not None:
        vdot = vdot + f_W / mass
    Jw = ca.vertcat(J[0] * w[0], J[1] * w[1], J[2] * w[2])
    wxJw = ca.cross(w, Jw)
    if m_B is not None:
        M = M + m_B
    wdot = ca.vertcat((M[0] - wxJw[0]) / J[0], (M[1] - wxJw[1]) / J[1], (M[2] - wxJw[2]) / J[2])
    return ca.vertcat(v, qdot, vdot, wdot)


def ca_rk4(x, u, dt, mass, J, steps: int = 1, f_W=None, m_B=None):
    h = dt / steps
    for _ in range(steps):
        k1 = ca_xdot(x, u, mass, J, f_W, m_B)
        k2 = ca_xdot(x + 0.5 * h * k1, u, mass, J, f_W, m_B)
        k3 = ca_xdot(x + 0.5 * h * k2, u, mass, J, f_W, m_B)
        k4 = ca_xdot(x + h * k3, u, mass, J, f_W, m_B)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    q = x[3:7] / ca.sqrt(ca.dot(x[3:7], x[3:7]))
    return ca.vertcat(x[0:3], q, x[7:13])


# ------------------------------------------------------------------ numpy plant (closed loop)

def xdot(x: np.ndarray, u: np.ndarray, mass: float, J: np.ndarray, f_W=None, m_B=None) -> np.ndarray:
    """eq 4.1 with a full (3×3) or diagonal (3,) inertia (and an external world force f_W / body
    moment m_B when given); numpy, no allocation-heavy helpers."""
    J = np.asarray(J, dtype=float)
    Jm = np.diag(J) if J.ndim == 1 else J
    qx, qy, qz, qw = x[3], x[4], x[5], x[6]
    w = x[10:13]
    wx, wy, wz = w
    qdot = 0.5 * np.array([qw * wx + qy * wz - qz * wy,
                           qw * wy - qx * wz + qz * wx,
                           qw * wz + qx * wy - qy * wx,
                           -qx * wx - qy * wy - qz * wz])
    zb = np.array([2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy)])
    vdot = zb * (u[3] / mass) + np.array([0.0, 0.0, -G])
    M = u[0:3]
    if f_W is not None:
        vdot = vdot + np.asarray(f_W) / mass
    if m_B is not None:
        M = M + np.asarray(m_B)
    wdot = np.linalg.solve(Jm, M - np.cross(w, Jm @ w))
    return np.concatenate([x[7:10], qdot, vdot, wdot])


def rk4(x: np.ndarray, u: np.ndarray, dt: float, mass: float, J: np.ndarray, f_W=None, m_B=None) -> np.ndarray:
    k1 = xdot(x, u, mass, J, f_W, m_B)
    k2 = xdot(x + 0.5 * dt * k1, u, mass, J, f_W, m_B)
    k3 = xdot(x + 0.5 * dt * k2, u, mass, J, f_W, m_B)
    k4 = xdot(x + dt * k3, u, mass, J, f_W, m_B)
    xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn[3:7] /= np.linalg.norm(xn[3:7])
    return xn


def predict(x: np.ndarray, u: np.ndarray, tau_s: float, mass: float, J, f_W=None, m_B=None) -> np.ndarray:
    """The state tau_s later under a constant input u: the NMPC's delay compensation starts from it (the
    command being computed acts only then). Second order in tau (exact for a constant acceleration and
    angular acceleration): r + v tau + a tau^2 / 2, v + a tau, w + wdot tau, q (x) Exp(w tau + wdot tau^2 / 2);
    for the few milliseconds of a link's latency, and ~10x cheaper than RK4 steps (issue 18)."""
    x = np.array(x, dtype=float)
    if tau_s <= 0:
        return x
    J = np.asarray(J, dtype=float)
    Jd = J if J.ndim == 1 else np.diag(J)
    qx, qy, qz, qw = x[3], x[4], x[5], x[6]
    T = u[3] / mass
    a = np.array([2 * (qx * qz + qy * qw) * T, 2 * (qy * qz - qx * qw) * T, (1 - 2 * (qx * qx + qy * qy)) * T - G])
    if f_W is not None:
        a = a + np.asarray(f_W, dtype=float) / mass
    w = x[10:13]
    M = np.asarray(u[0:3], dtype=float) if m_B is None else np.asarray(u[0:3], dtype=float) + np.asarray(m_B)
    Jw = Jd * w
    wdot = (M - np.array([w[1] * Jw[2] - w[2] * Jw[1], w[2] * Jw[0] - w[0] * Jw[2], w[0] * Jw[1] - w[1] * Jw[0]])) / Jd
    h2 = 0.5 * tau_s * tau_s
    x[0:3] += x[7:10] * tau_s + a * h2
    x[7:10] += a * tau_s
    th = w * tau_s + wdot * h2                      # body-frame rotation vector over tau
    ang = math.sqrt(th @ th)
    s_ = 0.5 if ang < 1e-9 else math.sin(0.5 * ang) / ang
    dx, dy, dz, dw = th[0] * s_, th[1] * s_, th[2] * s_, math.cos(0.5 * ang)
    x[3:7] = [qw * dx + qx * dw + qy * dz - qz * dy, qw * dy - qx * dz + qy * dw + qz * dx,
              qw * dz + qx * dy - qy * dx + qz * dw, qw * dw - qx * dx - qy * dy - qz * dz]
    x[10:13] = w + wdot * tau_s
    return x
