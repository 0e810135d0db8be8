"""Benchmark of the linear MPC: N = 20 solves over a closed-loop run, with daqp on the same QPs.

``bench('lmpc')`` flies hover -> 2 m step -> step back -> a piece of the wavy print path
against the plant of :mod:`safemav.mpc.closedloop`, records every tick's three axis QPs, and
then re-solves each recorded tick (interleaved, same process) with

* ours: the numba Goldfarb-Idnani solver on the three axis QPs (what ``solve()`` runs),
* daqp (Model, workspace reused, update of f/b per tick) on the monolithic QP of eq 3.19,
* daqp.solve (cold) on the monolithic QP and on the three axis QPs.

Reported: the full ``LinearMpc.solve()`` time in the loop (wall; Python wrapper included)
as median_ms / p99_ms (and its thread CPU time, less sensitive to the shared 2-core machine),
the QP-only times, the daqp times and the ratios daqp / ours.  In the re-solve loop each
solver runs right after the others (cold caches), so QP-only medians can exceed the in-loop
tick; compare solvers with each other there, and the controller tick with median_ms.
Variants: 'lmpc' (AABM model, default params), 'lmpc_second_order', 'lmpc_horizon_slack'.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from safemav.common.params import build

from . import closedloop as cl
from . import qp as _qp
from .core import LinearMpc
from .model import monolithic_qp
from .params import MpcParams

VARIANTS = {
    "lmpc": {},
    "lmpc_second_order": {"model": ("second_order", "bench")},
    "lmpc_horizon_slack": {"envelope.slack_mode": ("horizon", "bench")},
}


@njit(cache=False)
def _solve3(Hinvs, J1s, R1s, inits, Cps, Cis, Cvs, lams, dims, G_, B_, max_iter, xs, acts, us, Js,
            Rs, works, N, stat):
    """The three recorded axis QPs (g, b given), as in :func:`kernel.mpc_tick`."""
    for j in range(3):
        n, m, ns = dims[j, 0], dims[j, 1], dims[j, 3]
        J = Js[j, :n, :n]
        R = Rs[j, :n, :n]
        J[:, :] = J1s[j, :n, :n]
        R[:, :] = R1s[j, :n, :n]
        x = xs[j, :n]
        for i in range(N):
            acc = 0.0
            for k in range(N):
                acc -= Hinvs[j, i, k] * G_[j, k]
            x[i] = acc
        for i in range(ns):
            x[N + i] = 0.0
            acts[j, i] = inits[j, i]
            us[j, i] = lams[j, i]
        st, q, it = _qp.gi_iterate(J, R, ns, Cps[j, :m + 1], Cis[j], Cvs[j], B_[j, :m], max_iter,
                                   x, acts[j, :n], us[j, :n], works[j, :4 * n + m])
        stat[j] = st


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float) * 1e3
    return {"median_ms": float(np.median(x)), "p99_ms": float(np.percentile(x, 99)),
            "max_ms": float(x.max())}


def _scenario(quick: bool):
    pos_print, _, _ = cl.wavy_print_path(settle_s=0.0, ramp_s=2.0, v_max_mps=0.05)
    t_step1, t_step2, t_print = 2.0, 8.0, 14.0
    dur = 18.0 if quick else 30.0

    def pos(t):
        t = np.asarray(t, float)
        r = np.tile([0.4, 0.0, 1.0], (len(t), 1))
        s1 = (t >= t_step1) & (t < t_step2)
        r[s1] = [2.4, -1.0, 1.5]
        pr = t >= t_print
        if pr.any():
            r[pr] = pos_print(t[pr] - t_print)
        return r
    return pos, dur


def bench(name: str = "lmpc", quick: bool = False) -> dict:
    if name not in VARIANTS:
        raise ValueError(f"unknown benchmark {name!r}; one of {', '.join(VARIANTS)}")
    import daqp

    p = build(MpcParams, dict(VARIANTS[name]))
    mpc = LinearMpc(p)
    rec = []

    def hook(m):
        w = m._buf.work
        rec.append(([w[0][j, :a.n].copy() for j, a in enumerate(m.axes)],
                    [w[1][j, :a.m].copy() for j, a in enumerate(m.axes)]))

    pos, dur = _scenario(quick)
    lg = cl.run(mpc, pos, dur, seed=7, qp_hook=hook)
    # the same closed loop with every QP started cold (no warm start from the previous active set)
    cold_p = build(MpcParams, dict(VARIANTS[name], warm_start=(False, "bench")))
    lg_cold = cl.run(LinearMpc(cold_p), pos, dur, seed=7)
    axes = mpc.axes
    # our solver on the recorded QPs: one numba call solving the three axis QPs exactly as the
    # kernel does (start at the slack-bound set, Goldfarb-Idnani iterations)
    const = mpc._const
    wk = mpc._buf.work
    dims = const[-1]
    nm, mm = wk[0].shape[1], wk[1].shape[1]

    def ours(gs, bs):
        G_ = np.zeros((3, nm))
        B_ = np.zeros((3, mm))
        for j, a in enumerate(axes):
            G_[j, :a.n] = gs[j]
            B_[j, :a.m] = bs[j]
        return G_, B_

    packed = [ours(gs, bs) for gs, bs in rec]
    H0, g0, C0, b0 = monolithic_qp(axes, rec[0][0], rec[0][1])
    big = np.full(len(b0), -1e30)
    model = daqp.Model()
    model.setup(H0, g0, -C0, -b0, big)
    t_ours, t_model, t_mono, t_split, c_ours, c_model = [], [], [], [], [], []
    internal_model, worst_diff, n_fail = [], 0.0, 0
    stat3 = np.zeros(3, dtype=np.int64)
    _solve3(const[0], const[1], const[2], const[3], const[4], const[5], const[6], const[11], dims,
            packed[0][0], packed[0][1], p.max_iterations, wk[2], wk[3], wk[4], wk[5], wk[6], wk[7],
            p.horizon_steps, stat3)  # compile
    for k, (gs, bs) in enumerate(rec):
        _, g, _, b = monolithic_qp(axes, gs, bs)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        _solve3(const[0], const[1], const[2], const[3], const[4], const[5], const[6], const[11],
                dims, packed[k][0], packed[k][1], p.max_iterations, wk[2], wk[3], wk[4], wk[5],
                wk[6], wk[7], p.horizon_steps, stat3)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        model.update(f=g, bupper=-b)
        xm, _, exm, info = model.solve()
        t2 = time.perf_counter()
        c2 = time.thread_time()
        xd, _, exd, _ = daqp.solve(H0, g, -C0, -b, big)
        t3 = time.perf_counter()
        for a, gg, bb in zip(axes, gs, bs):
            daqp.solve(a.H, gg, -a.C, -bb, np.full(len(bb), -1e30))
        t4 = time.perf_counter()
        t_ours.append(t1 - t0)
        t_model.append(t2 - t1)
        t_mono.append(t3 - t2)
        t_split.append(t4 - t3)
        c_ours.append(c1 - c0)
        c_model.append(c2 - c1)
        internal_model.append(info["solve_time"] + info["setup_time"])
        xo = np.concatenate([wk[2][j, :a.n] for j, a in enumerate(axes)])
        if exm != 1 or exd != 1 or stat3.any():
            n_fail += 1
        else:
            worst_diff = max(worst_diff, float(np.max(np.abs(xo - xd))))
    s_loop = _stats(lg.solve_ms / 1e3)
    s_loop_cpu = _stats(lg.solve_cpu_ms / 1e3)
    s_ours, s_model = _stats(t_ours), _stats(t_model)
    s_mono, s_split = _stats(t_mono), _stats(t_split)
    e = np.abs(lg.r_true - lg.r_ref)
    sel = lg.t >= 14.0
    return {
        "name": name, "n": int(len(rec)), "horizon_steps": p.horizon_steps, "model": p.model,
        "slack_mode": p.envelope.slack_mode,
        "qp_sizes": [[a.n, a.m] for a in axes], "monolithic_qp_size": [int(H0.shape[0]), int(C0.shape[0])],
        # the controller tick: LinearMpc.solve() wall time in the closed loop
        "median_ms": s_loop["median_ms"], "p99_ms": s_loop["p99_ms"], "max_ms": s_loop["max_ms"],
        "solve_cpu": s_loop_cpu,
        # QP only, same recorded QPs, interleaved (ours: cold start, as daqp's)
        "qp_ours": s_ours, "qp_ours_cpu": _stats(c_ours),
        "daqp_model_mono": s_model, "daqp_model_mono_cpu": _stats(c_model),
        "daqp_model_mono_internal_median_ms": float(np.median(internal_model) * 1e3),
        "daqp_cold_mono": s_mono, "daqp_cold_split3": s_split,
        "ratio_median_daqp_model_over_ours": s_model["median_ms"] / s_ours["median_ms"],
        "ratio_p99_daqp_model_over_ours": s_model["p99_ms"] / s_ours["p99_ms"],
        "ratio_median_daqp_cold_over_ours": s_mono["median_ms"] / s_ours["median_ms"],
        "ratio_p99_daqp_cold_over_ours": s_mono["p99_ms"] / s_ours["p99_ms"],
        "ratio_p99_cpu_daqp_model_over_ours": _stats(c_model)["p99_ms"] / _stats(c_ours)["p99_ms"],
        "warm_start": bool(p.warm_start),
        "cold_start_closed_loop": dict(_stats(lg_cold.solve_ms / 1e3), iterations_total=int(lg_cold.iterations.sum()),
                                       ticks_over_50_iterations=int((lg_cold.iterations > 50).sum())),
        "iterations_total": int(lg.iterations.sum()), "ticks_over_50_iterations": int((lg.iterations > 50).sum()),
        "ratio_p99_cold_over_warm": _stats(lg_cold.solve_ms / 1e3)["p99_ms"] / s_loop["p99_ms"],
        "max_abs_diff_vs_daqp": worst_diff, "failures": n_fail,
        "iterations_median": float(np.median(lg.iterations)), "iterations_max": int(lg.iterations.max()),
        "qp_nonoptimal_ticks": int(np.sum(lg.qp_status != 0)),
        "print_segment_max_err_cm": [float(v) for v in 100 * e[sel].max(0)] if sel.any() else None,
    }


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys
    print(json.dumps(bench(sys.argv[1] if len(sys.argv) > 1 else "lmpc",
                           quick="--quick" in sys.argv), indent=1))
