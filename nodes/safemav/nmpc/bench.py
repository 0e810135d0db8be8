"""``safemav bench nmpc``: closed-loop solve times of the quaternion NMPC vs CasADi + IPOPT.

Scenario (thesis 4.8.1): hover at (1, 0, 3) yaw 0, at t = 0.2 s the reference jumps to
(-1, 0, 1) yaw 180°; 320 control ticks at 100 Hz, plant RK4 at 1 kHz with a physical inertia
(Jz = 0.062, the model keeps Table 4.2).  Times are wall-clock of ``Nmpc.solve`` (Python call,
validation, reference handling, C linearisation, HPIPM QP).

Variants (each in its own process, because only one HPIPM build can be loaded per process) are
run unless ``quick``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

BEST: dict = {}          # the defaults of NmpcParams are the best scheme found
VARIANTS: dict[str, dict] = {
    "no_partial_condensing": {"solver.n_cond": 0},
    "n_cond_20": {"solver.n_cond": 20},
    "casadi_generic_blasfeo_n_cond_40": {"solver.hpipm_dir": "casadi"},
    "casadi_generic_blasfeo_no_cond": {"solver.hpipm_dir": "casadi", "solver.n_cond": 0},
    "qp_mu0_1": {"solver.qp_mu0": 1.0},
    "geometric_grid_N40_2s": {"time_grid": "geometric", "horizon_steps": 40, "solver.n_cond": 0},
    "geometric_grid_N60_2s": {"time_grid": "geometric", "horizon_steps": 60, "solver.n_cond": 0},
}


def _num(v):
    """JSON has no NaN: None for 'did not settle'."""
    return None if v is None or not np.isfinite(v) else float(v)


def _stats(ms) -> dict:
    a = np.asarray(ms, dtype=float)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "mean_ms": float(a.mean()), "std_ms": float(a.std()), "n": int(a.size)}


def _params(overrides: dict):
    """Bench parameters: the deadline fallback is disabled (1 s) so that the closed loop, and hence
    the sequence of QPs, does not depend on machine load; ticks over 10 ms are counted instead."""
    from safemav.common import params as P
    from safemav.nmpc.params import NmpcParams
    flat = {"deadline_ms": (1000.0, "bench")}
    flat.update({k: (v, "bench") for k, v in overrides.items()})
    return P.build(NmpcParams, flat)


def run_rti(overrides: dict, steps: int = 320) -> dict:
    from safemav.nmpc import closedloop as CL
    from safemav.nmpc.core import Nmpc

    p = _params(overrides)
    t0 = time.perf_counter()
    n = Nmpc(p)
    build_s = time.perf_counter() - t0
    sc = CL.Scenario(duration_s=steps * 0.01)
    n.solve(CL.hover_state(sc.r_start), CL.NmpcReference.hover(sc.r_start, 0.0, p))   # warm-up call
    n.reset()
    tr = CL.run(n, sc, CL.Plant())
    out = _stats(tr.solve_ms)
    cpu = _stats(tr.solve_cpu_ms)
    out.update({"cpu_median_ms": cpu["median_ms"], "cpu_p99_ms": cpu["p99_ms"]})
    out.update({"over_10ms": int((tr.solve_ms > 10.0).sum()), "settle_time_s": _num(tr.settle_time_s), "settled": bool(tr.settled),
                "fallbacks": int(tr.fallback.sum()), "qp_iter_median": float(np.median(tr.qp_iter)),
                "qp_iter_max": int(tr.qp_iter.max()), "backend": n.backend, "N": p.horizon_steps,
                "n_cond": p.solver.n_cond, "time_grid": p.time_grid, "build_s": round(build_s, 3),
                "compiled": bool(n.build_info.compiled), "overrides": overrides})
    return out


def run_split(overrides: dict, steps: int = 320) -> dict:
    """Same scenario with the split RTI: prepare() after each command, feedback() on the state.
    Reports the feedback latency (state in -> command out) and the preparation time."""
    from safemav.common import quat
    from safemav.nmpc import closedloop as CL
    from safemav.nmpc.core import Nmpc, NmpcReference, hover_state

    p = _params(overrides)
    n = Nmpc(p)
    sc = CL.Scenario(duration_s=steps * 0.01)
    ra = NmpcReference.hover(sc.r_start, sc.yaw_start, p)
    rb = NmpcReference.hover(sc.r_goal, sc.yaw_goal, p)
    x, plant = hover_state(sc.r_start, sc.yaw_start), CL.Plant()
    fb, prep, pe, ae, tt = [], [], [], [], []
    n.solve(x, ra)
    for k in range(1, steps):
        ref = rb if k * 0.01 >= sc.t_step_s else ra
        t0 = time.perf_counter()
        n.prepare(ref)
        prep.append((time.perf_counter() - t0) * 1e3)
        s = n.feedback(x)
        fb.append(s.solve_time_ms)
        for _ in range(10):
            x = plant.step(x, s.u0)
        tt.append(k * 0.01 + 0.01)
        pe.append(float(np.linalg.norm(x[0:3] - np.asarray(sc.r_goal))))
        ae.append(quat.angle_between(x[3:7], quat.from_yaw(sc.yaw_goal)))
    ts, ok = CL.settle_time(np.array(tt), np.array(pe), np.array(ae), sc.t_step_s)
    f, pr = _stats(fb), _stats(prep)
    return {"feedback_median_ms": f["median_ms"], "feedback_p99_ms": f["p99_ms"],
            "prepare_median_ms": pr["median_ms"], "prepare_p99_ms": pr["p99_ms"], "n": f["n"],
            "settle_time_s": _num(ts), "settled": bool(ok), "backend": n.backend}


def run_ipopt(steps: int = 40) -> dict:
    from safemav.nmpc import closedloop as CL
    from safemav.nmpc.ipopt_baseline import IpoptNmpc

    p = _params({})
    n = IpoptNmpc(p)
    # same scenario, step early so most of the (fewer) ticks are the hard part
    sc = CL.Scenario(t_step_s=0.05, duration_s=steps * 0.01)
    tr = CL.run(n, sc, CL.Plant())
    out = _stats(tr.solve_ms)
    cpu = _stats(tr.solve_cpu_ms)
    out.update({"cpu_median_ms": cpu["median_ms"], "cpu_p99_ms": cpu["p99_ms"]})
    out.update({"iter_median": float(np.median(tr.qp_iter)), "failures": int(tr.fallback.sum()),
                "N": p.horizon_steps, "solver": "casadi nlpsol ipopt (warm-started, exact Hessian)"})
    return out


def _subprocess(name: str, overrides: dict, steps: int) -> dict:
    code = ("import json,sys; from safemav.nmpc.bench import run_rti; "
            f"print('@@' + json.dumps(run_rti(json.loads(sys.argv[1]), {steps})))")
    r = subprocess.run([sys.executable, "-c", code, json.dumps(overrides)], capture_output=True,
                       text=True, timeout=300, env=dict(os.environ))
    for line in r.stdout.splitlines():
        if line.startswith("@@"):
            return json.loads(line[2:])
    return {"error": (r.stderr or r.stdout)[-500:]}


def bench(name: str = "nmpc", quick: bool = False) -> dict:
    if name != "nmpc":
        raise ValueError(f"unknown benchmark {name!r} (this module provides 'nmpc')")
    steps = 260 if quick else 320
    load0 = os.getloadavg()[0]
    ipopt = run_ipopt(10 if quick else 40)
    best = run_rti(BEST, steps)
    out = {"name": "nmpc", "scheme": "RTI (1 Gauss-Newton QP/tick) + direct HPIPM, x0 eliminated, "
                                     f"partial condensing {best['n_cond']}",
           "median_ms": best["median_ms"], "p99_ms": best["p99_ms"], "n": best["n"],
           "max_ms": best["max_ms"], "cpu_median_ms": best["cpu_median_ms"], "cpu_p99_ms": best["cpu_p99_ms"],
           "settle_time_s": best["settle_time_s"], "settled": best["settled"],
           "fallbacks": best["fallbacks"], "over_10ms": best["over_10ms"], "backend": best["backend"], "N": best["N"],
           "qp_iter_median": best["qp_iter_median"], "qp_iter_max": best["qp_iter_max"],
           "baseline": ipopt, "ratio_baseline_over_best_median": ipopt["median_ms"] / best["median_ms"],
           "ratio_baseline_over_best_p99": ipopt["p99_ms"] / best["p99_ms"],
           "ratio_baseline_over_best_cpu_median": ipopt["cpu_median_ms"] / best["cpu_median_ms"],
           "mean_ms": best["mean_ms"], "std_ms": best["std_ms"],
           "thesis_ms": {"mean": 5.2, "std": 0.6},
           "loadavg_1min_at_start": load0, "cpus": os.cpu_count()}
    split = run_split(BEST, steps)
    out["split_rti"] = split
    if not quick:
        out["variants"] = {k: _subprocess(k, v, steps) for k, v in VARIANTS.items()}
    return out


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench("nmpc", quick="--quick" in sys.argv), indent=1))
