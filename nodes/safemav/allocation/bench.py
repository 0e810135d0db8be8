"""Benchmarks of the allocation: ``bench('allocation')``.

Times one full ``Allocator.allocate`` tick (all 64 pattern QPs + hysteresis selection + Python
wrapper) over hover-ish and random (partly infeasible) inputs, the numba kernel alone, and a
daqp loop over the same 64 QPs as the baseline, all in the same run.
"""
from __future__ import annotations

import time

import numpy as np

from .core import N_PATTERNS, AllocationParams, Allocator


def _inputs(n: int, mg: float, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    U = np.empty((n, 4))
    h = n // 2
    # hover-ish: small moments around hover thrust
    U[:h, :2] = rng.normal(0, 0.15, (h, 2))
    U[:h, 2] = rng.normal(0, 0.03, h)
    U[:h, 3] = mg + rng.normal(0, 2.0, h)
    # aggressive / partly infeasible: large moments, thrust from -10 N to 55 N
    U[h:, :2] = rng.normal(0, 1.5, (n - h, 2))
    U[h:, 2] = rng.normal(0, 0.3, n - h)
    U[h:, 3] = rng.uniform(-10, 55, n - h)
    return U


def _stats(ts_s: list[float]) -> tuple[float, float]:
    a = np.asarray(ts_s) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def bench(name: str = "allocation", quick: bool = False) -> dict:
    if name != "allocation":
        raise ValueError(f"unknown benchmark {name!r} (have: allocation)")
    import daqp

    al = Allocator(AllocationParams())
    n = 500 if quick else 3000
    U = _inputs(n, al.params.vehicle.hover_thrust_n)
    # full tick (all 64 patterns, hysteresis, result object), 100 Hz timestamps
    t_tick = []
    for k in range(n):
        t0 = time.perf_counter()
        al.allocate(U[k], 0.01 * k)
        t_tick.append(time.perf_counter() - t0)
    # kernel only
    t_kern = []
    for k in range(n):
        t0 = time.perf_counter()
        al.solve_all(U[k])
        t_kern.append(time.perf_counter() - t0)
    # daqp baseline: the same 64 QPs, one daqp.solve each
    A0 = np.zeros((0, 6))
    sense = np.zeros(6, dtype=np.intc)
    Hs = [np.ascontiguousarray(2.0 * al._Hs[p]) for p in range(N_PATTERNS)]
    AtWs = [al._AtWs[p] for p in range(N_PATTERNS)]
    lo = [al._lo[p].copy() for p in range(N_PATTERNS)]
    hi = [al._hi[p].copy() for p in range(N_PATTERNS)]
    nd = n if not quick else 300
    t_daqp = []
    max_gap = 0.0
    for k in range(nd):
        u = U[k]
        t0 = time.perf_counter()
        best = np.inf
        for p in range(N_PATTERNS):
            x, fval, flag, _ = daqp.solve(Hs[p], -2.0 * (AtWs[p] @ u), A0, hi[p], lo[p], sense)
            if fval < best:
                best = fval
        t_daqp.append(time.perf_counter() - t0)
        _, cost, _ = al.solve_all(u)
        uWu = float(u @ (al._W * u))
        max_gap = max(max_gap, abs(float(cost.min()) - (best + uWu)) / (1.0 + abs(best + uWu)))
    med, p99 = _stats(t_tick)
    kmed, kp99 = _stats(t_kern)
    dmed, dp99 = _stats(t_daqp)
    return {
        "name": name, "median_ms": med, "p99_ms": p99, "n": n,
        "what": "Allocator.allocate: 64 box QPs (numba primal active set) + hysteresis select",
        "kernel_median_ms": kmed, "kernel_p99_ms": kp99,
        "baseline": "daqp.solve loop over the 64 QPs",
        "baseline_median_ms": dmed, "baseline_p99_ms": dp99, "baseline_n": nd,
        "ratio_median": dmed / med, "ratio_p99": dp99 / p99,
        "max_rel_cost_gap_vs_daqp": max_gap,
        "not_converged": al.n_not_converged,
        "thesis_ms": "< 0.4 (CVXGEN, 64 QPs + sort)",
    }
