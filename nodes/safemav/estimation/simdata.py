"""Synthetic IMU + motion-capture data from a smooth analytic 3-D flight (tests and benchmarks).

The IMU frame S follows an analytic trajectory: position = sum of sines per axis, attitude = ZYX
Euler angles that are sums of sines.  Specific force and body rate are exact (analytic
derivatives); white noise and bias random walks (eq 2.19d-e) are added with the densities of an
``EstimationParams``.  Mocap poses of the frame V (eq 2.24: W_r_V = W_r_S + C_WS S_r_V,
q_WV = q_WS ⊗ q_SV) are sampled at their own rate with noise and a delivery latency.
Pure numpy; no clock.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safemav.common import quat

from .params import EstimationParams


# vectorised quaternion helpers: safemav.common.quat's row forms
q_from_euler, q_mul, q_exp, q_log = quat.from_euler_rows, quat.multiply_rows, quat.exp_rows, quat.log_rows
q_conj, q_to_matrix = quat.conjugate_rows, quat.to_matrix_rows


# ---------------------------------------------------------------- analytic trajectory
class Trajectory:
    """r_WS(t) and q_WS(t) with exact derivatives.  ``scale`` 0 gives a static vehicle."""

    def __init__(self, seed: int = 0, scale: float = 1.0, centre=(0.0, 0.0, 1.5)):
        rng = np.random.default_rng(seed)
        self.c = np.asarray(centre, dtype=float)
        # position: two sines per axis (amplitude m, frequency Hz, phase)
        self.pa = scale * np.array([[1.0, 0.3], [0.8, 0.25], [0.3, 0.1]])
        self.pf = np.array([[0.21, 0.53], [0.27, 0.61], [0.33, 0.71]])
        self.pp = rng.uniform(0, 2 * np.pi, (3, 2))
        # Euler angles roll, pitch, yaw: two sines each
        self.ea = scale * np.array([[0.25, 0.08], [0.22, 0.07], [0.9, 0.2]])
        self.ef = np.array([[0.37, 0.91], [0.43, 1.03], [0.11, 0.29]])
        self.ep = rng.uniform(0, 2 * np.pi, (3, 2))
        self.yaw0 = rng.uniform(-np.pi, np.pi)

    @staticmethod
    def _sines(t, a, f, p):
        w = 2 * np.pi * f
        arg = w[None, :, :] * t[:, None, None] + p[None, :, :]
        y = (a * np.sin(arg)).sum(-1)
        yd = (a * w * np.cos(arg)).sum(-1)
        ydd = (-a * w * w * np.sin(arg)).sum(-1)
        return y, yd, ydd

    def position(self, t):
        """(r, v, a) of S in W, each (len(t), 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        r, v, a = self._sines(t, self.pa, self.pf, self.pp)
        return r + self.c, v, a

    def euler(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        e, ed, _ = self._sines(t, self.ea, self.ef, self.ep)
        e[:, 2] += self.yaw0
        return e, ed

    def attitude(self, t):
        """(q_WS (n,4), w_S (n,3)) with the exact body rate of the ZYX Euler angles."""
        e, ed = self.euler(t)
        ph, th = e[:, 0], e[:, 1]
        dph, dth, dps = ed[:, 0], ed[:, 1], ed[:, 2]
        w = np.stack([dph - dps * np.sin(th),
                      dth * np.cos(ph) + dps * np.sin(ph) * np.cos(th),
                      -dth * np.sin(ph) + dps * np.cos(ph) * np.cos(th)], -1)
        return q_from_euler(e[:, 0], e[:, 1], e[:, 2]), w


@dataclass
class Flight:
    t_imu: np.ndarray      # (K,)
    acc: np.ndarray        # (K, 3) measured specific force in S
    gyro: np.ndarray       # (K, 3) measured rate in S
    r_WS: np.ndarray       # (K, 3) truth at IMU stamps
    v_WS: np.ndarray
    q_WS: np.ndarray       # (K, 4)
    w_S: np.ndarray        # (K, 3) true rate
    b_g: np.ndarray        # (K, 3) true gyro bias
    b_a: np.ndarray        # (K, 3) true accelerometer bias
    t_pose: np.ndarray     # (M,) pose stamps
    r_WV: np.ndarray       # (M, 3) measured
    q_WV: np.ndarray       # (M, 4) measured
    arrival: np.ndarray    # (M,) time at which each pose is delivered
    r_SV: np.ndarray       # true calibration
    q_SV: np.ndarray

    def events(self):
        """(kind, index) in delivery order; an IMU sample precedes a pose delivered at its stamp."""
        keys = np.concatenate([self.t_imu, self.arrival])
        kind = np.concatenate([np.zeros(len(self.t_imu), int), np.ones(len(self.arrival), int)])
        idx = np.concatenate([np.arange(len(self.t_imu)), np.arange(len(self.arrival))])
        order = np.lexsort((idx, kind, keys))
        return [(int(kind[o]), int(idx[o])) for o in order]


def make_flight(duration_s: float, params: EstimationParams | None = None, seed: int = 0, *,
                scale: float = 1.0, r_SV=(0.0, 0.0, 0.0), q_SV=(0.0, 0.0, 0.0, 1.0),
                pose_rate_hz: float = 100.0, pose_offset_s: float = 0.0, latency_s: float = 0.0,
                imu_noise: bool = True, pose_noise: bool = True, b_g0=None, b_a0=None,
                bias_walk: bool = True) -> Flight:
    """Simulated flight of ``duration_s`` (IMU at params.imu.rate_hz, poses at pose_rate_hz)."""
    p = params if params is not None else EstimationParams()
    rng = np.random.default_rng(10_000 + seed)
    traj = Trajectory(seed, scale)
    dt = 1.0 / p.imu.rate_hz
    K = int(round(duration_s * p.imu.rate_hz)) + 1
    t = np.arange(K) * dt
    r, v, a = traj.position(t)
    q, w = traj.attitude(t)
    C = q_to_matrix(q)
    f_S = np.einsum("kji,kj->ki", C, a + np.array([0.0, 0.0, p.gravity_mps2]))
    b_g = np.zeros((K, 3))
    b_a = np.zeros((K, 3))
    b_g[0] = np.zeros(3) if b_g0 is None else b_g0
    b_a[0] = np.zeros(3) if b_a0 is None else b_a0
    if bias_walk:
        e = np.exp(-dt / p.imu.acc_bias_tau_s)
        sba = p.imu.acc_bias_rw * np.sqrt(0.5 * p.imu.acc_bias_tau_s * (1 - e * e))
        ng = rng.standard_normal((K, 3)) * p.imu.gyro_bias_rw * np.sqrt(dt)
        na = rng.standard_normal((K, 3)) * sba
        for k in range(1, K):
            b_g[k] = b_g[k - 1] + ng[k]
            b_a[k] = e * b_a[k - 1] + na[k]
    else:
        b_g[:] = b_g[0]
        b_a[:] = b_a[0]
    acc = f_S + b_a
    gyro = w + b_g
    if imu_noise:
        acc = acc + rng.standard_normal((K, 3)) * p.imu.acc_noise_density / np.sqrt(dt)
        gyro = gyro + rng.standard_normal((K, 3)) * p.imu.gyro_noise_density / np.sqrt(dt)
    tp = np.arange(pose_offset_s, duration_s + 1e-12, 1.0 / pose_rate_hz)
    rp, _, _ = traj.position(tp)
    qp, _ = traj.attitude(tp)
    r_SV = np.asarray(r_SV, dtype=float)
    q_SV = quat.normalize(np.asarray(q_SV, dtype=float))
    r_WV = rp + np.einsum("kij,j->ki", q_to_matrix(qp), r_SV)
    q_WV = q_mul(qp, np.broadcast_to(q_SV, qp.shape))
    if pose_noise:
        r_WV = r_WV + rng.standard_normal(r_WV.shape) * p.pose.sigma_r_m
        q_WV = q_mul(q_WV, q_exp(rng.standard_normal((len(tp), 3)) * p.pose.sigma_q_rad))
    return Flight(t, acc, gyro, r, v, q, w, b_g, b_a, tp, r_WV, q_WV, tp + latency_s, r_SV, q_SV)


def run_filter(f, flight: Flight, on_pose=None, on_imu=None):
    """Feed ``flight`` to Eskf ``f`` in delivery order; callbacks get the sample index (and the
    UpdateResult for poses).  Returns the list of UpdateResults."""
    results = []
    for kind, i in flight.events():
        if kind == 0:
            f.propagate(flight.t_imu[i], flight.acc[i], flight.gyro[i])
            if on_imu is not None:
                on_imu(i)
        else:
            res = f.update_pose(flight.t_pose[i], flight.r_WV[i], flight.q_WV[i])
            results.append(res)
            if on_pose is not None:
                on_pose(i, res)
    return results


def body_truth(flight: Flight, params: EstimationParams, k):
    """True r_WB, v_WB, q_WB, w_B at IMU index k (via T_BS of the parameters)."""
    e = params.extrinsics
    q_BS = quat.normalize(np.array(e.q_BS))
    C_BS = quat.to_matrix(q_BS)
    r_BS = np.array(e.r_BS_m)
    q_WB = quat.multiply(flight.q_WS[k], quat.conjugate(q_BS))
    C_WB = quat.to_matrix(q_WB)
    w_B = C_BS @ flight.w_S[k]
    return (flight.r_WS[k] - C_WB @ r_BS, flight.v_WS[k] - C_WB @ np.cross(w_B, r_BS), q_WB, w_B)


def error_state(est, flight: Flight, k) -> np.ndarray:
    """21-dim true-minus-estimate error (eq 2.23b order) of an Estimate at IMU index k."""
    dx = np.empty(21)
    dx[0:3] = flight.r_WS[k] - est.r_WS
    dx[3:6] = flight.v_WS[k] - est.v_WS
    dx[6:9] = quat.boxminus(flight.q_WS[k], est.q_WS)
    dx[9:12] = flight.b_g[k] - est.b_g
    dx[12:15] = flight.b_a[k] - est.b_a
    dx[15:18] = flight.r_SV - est.r_SV
    dx[18:21] = quat.boxminus(flight.q_SV, est.q_SV)
    return dx
