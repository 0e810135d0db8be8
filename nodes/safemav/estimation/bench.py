"""Benchmark of the estimation core: ``bench('estimation')``.

Times every call of ``Eskf.propagate`` (400 Hz IMU) and ``Eskf.update_pose`` (100 Hz mocap, on time)
on a simulated flight, the delayed-pose path (restore + re-propagate + re-fuse) for 8 ms latency with
stamps between IMU samples (the simulator's mocap), 30 ms and ~0.95 buffer_s latency, and ``output``.  Baseline measured in the same run: the same propagate/update math in plain numpy
(dense 21x21 products, no numba), called on the same data.
"""
from __future__ import annotations

import math
import time

import numpy as np

from safemav.common import quat

from . import kernels as K
from .core import Eskf
from .params import EstimationParams
from .simdata import make_flight


def _stats(ns) -> dict:
    a = np.asarray(ns, dtype=float) / 1e6
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "n": int(a.size)}


def _run(fl, p, latency_s: float):  # noqa: ARG001 - latency is in fl; kept for the call sites
    f = Eskf(p)
    t_prop, t_upd, t_out = [], [], []
    ns = time.perf_counter_ns
    order = fl.events()
    for kind, i in order:
        if kind == 0:
            t0 = ns()
            f.propagate(fl.t_imu[i], fl.acc[i], fl.gyro[i])
            t_prop.append(ns() - t0)
            if i % 4 == 1 and f.initialised:
                t0 = ns()
                f.output(fl.t_imu[i])
                t_out.append(ns() - t0)
        else:
            t0 = ns()
            r = f.update_pose(fl.t_pose[i], fl.r_WV[i], fl.q_WV[i])
            dt = ns() - t0
            if r.reason == "ok":
                t_upd.append(dt)
    return f, t_prop, t_upd, t_out


# ---------------------------------------------------------------- plain-numpy baseline
def _np_step(x, P, a0, w0, a1, w1, dt, prm):
    xo = np.empty(K.NX)
    F15 = np.empty((15, 15))
    # the same discrete map written with numpy arrays (no numba)
    q, bg, ba = x[6:10], x[10:13], x[13:16]
    wm = 0.5 * (w0 + w1) - bg
    dq = quat.exp(wm * dt)
    R = quat.to_matrix(dq)
    q1 = quat.normalize(quat.multiply(q, dq))
    C0, C1 = quat.to_matrix(q), quat.to_matrix(q1)
    ah0, ah1 = a0 - ba, a1 - ba
    g = np.array([0.0, 0.0, prm[K.P_G]])
    aW0, aW1 = C0 @ ah0 - g, C1 @ ah1 - g
    e = math.exp(-dt / prm[K.P_TAU])
    xo[0:3] = x[0:3] + x[3:6] * dt + dt * dt / 6 * (2 * aW0 + aW1)
    xo[3:6] = x[3:6] + 0.5 * dt * (aW0 + aW1)
    xo[6:10] = q1
    xo[10:13] = bg
    xo[13:16] = e * ba
    xo[16:23] = x[16:23]
    I3 = np.eye(3)
    S0, S1 = C0 @ quat.skew(ah0), C1 @ quat.skew(ah1)
    S1R = S1 @ R.T
    F15[:] = np.eye(15)
    F15[0:3, 3:6] = dt * I3
    F15[0:3, 6:9] = -dt * dt / 6 * (2 * S0 + S1R)
    F15[3:6, 6:9] = -0.5 * dt * (S0 + S1R)
    F15[6:9, 6:9] = R.T
    F15[6:9, 9:12] = -dt * I3
    F15[0:3, 9:12] = dt ** 3 / 6 * S1
    F15[3:6, 9:12] = 0.5 * dt * dt * S1
    F15[0:3, 12:15] = -dt * dt / 6 * (2 * C0 + C1)
    F15[3:6, 12:15] = -0.5 * dt * (C0 + C1)
    F15[12:15, 12:15] = e * I3
    F = np.eye(K.NE)
    F[:15, :15] = F15
    Q = np.zeros((K.NE, K.NE))
    sa2 = prm[K.P_SA2]
    Q[0:3, 0:3] = sa2 * dt ** 3 / 3 * I3
    Q[0:3, 3:6] = Q[3:6, 0:3] = sa2 * dt * dt / 2 * I3
    Q[3:6, 3:6] = sa2 * dt * I3
    Q[6:9, 6:9] = prm[K.P_SG2] * dt * I3
    Q[9:12, 9:12] = prm[K.P_SBG2] * dt * I3
    Q[12:15, 12:15] = prm[K.P_SBA2] * 0.5 * prm[K.P_TAU] * (1 - e * e) * I3
    return xo, F @ P @ F.T + Q


def _np_update(x, P, zr, zq, prm, gate):
    C, Csv = quat.to_matrix(x[6:10]), quat.to_matrix(x[19:23])
    y = np.concatenate([zr - (x[0:3] + C @ x[16:19]),
                        quat.log(quat.multiply(quat.conjugate(quat.multiply(x[6:10], x[19:23])), zq))])
    H = np.zeros((6, K.NE))
    H[0:3, 0:3] = np.eye(3)
    H[0:3, 6:9] = -C @ quat.skew(x[16:19])
    H[0:3, 15:18] = C
    H[3:6, 6:9] = Csv.T
    H[3:6, 18:21] = np.eye(3)
    Rm = np.diag([prm[K.P_SR2]] * 3 + [prm[K.P_SQ2]] * 3)
    S = H @ P @ H.T + Rm
    Sinv = np.linalg.inv(S)
    nis = float(y @ Sinv @ y)
    if nis > gate:
        return x, P, nis
    Kg = P @ H.T @ Sinv
    dx = Kg @ y
    IKH = np.eye(K.NE) - Kg @ H
    P = IKH @ P @ IKH.T + Kg @ Rm @ Kg.T
    xo = x.copy()
    K.inject(xo, dx)
    return xo, 0.5 * (P + P.T), nis


def _baseline(fl, f_ref: Eskf, n_max: int):
    """Plain-numpy step/update on the same samples, from the reference filter's final state."""
    prm = f_ref._prm
    s = (f_ref._n - 1) % f_ref._N
    x, P = f_ref._X[s].copy(), f_ref._P[s].copy()
    dt = 1.0 / f_ref.params.imu.rate_hz
    ns = time.perf_counter_ns
    tp, tu = [], []
    for k in range(1, min(n_max, len(fl.t_imu))):
        t0 = ns()
        x, P = _np_step(x, P, fl.acc[k - 1], fl.gyro[k - 1], fl.acc[k], fl.gyro[k], dt, prm)
        tp.append(ns() - t0)
    for i in range(min(n_max // 4, len(fl.t_pose))):
        t0 = ns()
        _np_update(x, P, fl.r_WV[i] * 0 + x[0:3], quat.multiply(x[6:10], x[19:23]), prm, 1e9)
        tu.append(ns() - t0)
    return tp, tu


def bench(name: str = "estimation", quick: bool = False) -> dict:
    if name != "estimation":
        raise ValueError(f"unknown benchmark {name!r} (this module has: estimation)")
    p = EstimationParams()
    duration = 3.0 if quick else 15.0
    warm = make_flight(1.0, p, seed=99)
    _run(warm, p, 0.0)                                   # JIT / cache load, not timed
    fl = make_flight(duration, p, seed=1, latency_s=0.0)
    f, t_prop, t_upd, t_out = _run(fl, p, 0.0)
    fl_late = make_flight(duration, p, seed=1, latency_s=0.03)
    _, _, t_late, _ = _run(fl_late, p, 0.03)
    fl_8 = make_flight(duration, p, seed=1, latency_s=0.008, pose_offset_s=0.0013)  # the simulator's
    _, _, t_8, _ = _run(fl_8, p, 0.008)
    worst = 0.95 * p.pose.buffer_s                        # near the oldest replayable stamp
    fl_worst = make_flight(min(duration, 5.0), p, seed=1, latency_s=worst)
    _, _, t_worst, _ = _run(fl_worst, p, worst)
    bp, bu = _baseline(fl, f, 1600 if quick else 4000)
    prop, upd = _stats(t_prop[10:]), _stats(t_upd[2:])
    base_p, base_u = _stats(bp), _stats(bu)
    return {
        "name": name,
        "median_ms": prop["median_ms"], "p99_ms": prop["p99_ms"], "n": prop["n"],
        "propagate": prop,
        "update": upd,
        "update_delayed_8ms_offset": _stats(t_8[2:]),
        "update_delayed_30ms": _stats(t_late[2:]),
        f"update_delayed_{round(worst * 1000)}ms": _stats(t_worst[2:]),
        "output": _stats(t_out),
        "baseline_numpy_propagate": base_p,
        "baseline_numpy_update": base_u,
        "ratio_propagate": base_p["median_ms"] / prop["median_ms"],
        "ratio_update": base_u["median_ms"] / upd["median_ms"],
        "goal_ms": {"propagate_median": 0.050, "update_median": 0.150},
        "note": "median_ms/p99_ms are Eskf.propagate per call (Python API incl. validation); "
                "update = on-time update_pose; baseline = same math in plain numpy, same run",
        "counters": f.counters,
    }
