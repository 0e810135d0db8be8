"""Benchmark of the health EKF: ``bench('fault')`` times one ``HealthEkf.step`` (input checks,
direction-aware noise, numba predict + update, failure test, result object) and the numba
kernel alone, on inputs recorded from the test simulation (aggressive flight)."""
from __future__ import annotations

import time

import numpy as np

from . import ekf as K
from .core import FaultParams, HealthEkf


def _inputs(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    p = FaultParams()
    hover = p.vehicle.hover_thrust_n / 6
    k = np.arange(n)[:, None]
    fr = hover + 2.0 * np.sin(2 * np.pi * 0.004 * k * np.arange(1, 7)[None, :]) + rng.normal(0, 0.2, (n, 6))
    gy = 2.0 * np.sin(2 * np.pi * 0.002 * k * np.array([1.0, 1.3, 0.7])[None, :]) + rng.normal(0, 0.01, (n, 3))
    az = fr.sum(axis=1) / p.vehicle.mass_kg + rng.normal(0, 0.1, n)
    return fr, gy, az


def bench(name: str = "fault", quick: bool = False) -> dict:
    if name != "fault":
        raise ValueError(f"unknown benchmark {name!r} (have: fault)")
    ekf = HealthEkf(FaultParams(max_failures=6))
    n = 2000 if quick else 20000
    fr, gy, az = _inputs(n)
    dt = 0.0025
    ts = []
    for k in range(n):
        t0 = time.perf_counter()
        ekf.step(dt, fr[k], gy[k], az[k])
        ts.append(time.perf_counter() - t0)
    ti = []                                   # the isolation test on a full buffer (runs once per declaration)
    for _ in range(5 if quick else 30):
        t0 = time.perf_counter()
        ekf._isolate(0, True)
        ti.append(time.perf_counter() - t0)
    x, P = ekf.x.copy(), ekf.P.copy()
    tau = np.full(6, ekf.params.tau_f)
    sig = np.full(6, ekf.params.sigma_f)
    fixed = np.zeros(6, dtype=np.bool_)
    y = np.zeros(4)
    tk = []
    for k in range(n):
        t0 = time.perf_counter()
        K.ekf_step(x, P, dt, fr[k], gy[k], 1.871 * az[k], ekf._par, ekf._Apos, ekf._Aneg, tau, sig, fixed, y)
        tk.append(time.perf_counter() - t0)
    a = np.asarray(ts) * 1e6
    b = np.asarray(tk) * 1e6
    return {"name": name, "median_ms": float(np.median(a)) / 1e3, "p99_ms": float(np.percentile(a, 99)) / 1e3,
            "n": n, "median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "kernel_median_us": float(np.median(b)), "kernel_p99_us": float(np.percentile(b, 99)),
            "isolation_median_ms": float(np.median(ti)) * 1e3, "isolation_max_ms": float(np.max(ti)) * 1e3,
            "isolations": int(ekf.n_isolation_rejected), "goal_median_us": 50.0, "states": K.NX, "rejected": ekf.n_rejected}
