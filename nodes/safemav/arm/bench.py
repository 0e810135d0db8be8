"""``safemav bench nmpc-arm``: hybrid MAV-arm NMPC solve times in the closed-loop RSS wall writing
(thesis 5.9: 6.7 ms per iteration incl. the allocation QP; goal here: median ≤ 3 ms).

Times are wall-clock of ``ArmNmpc.solve`` (Python call, observer, reference handling, C
linearisation, HPIPM QP), one per 10 ms control tick; the end effector accuracy of the same run is
reported alongside (per axis of the contact frame, contact segments only).  ``quick``: the first
10 s of the trajectory instead of all of "RSS" (~76 s simulated, ~20 s wall); the full run also
times the thesis's grid (N = 200 × 10 ms, first 10 s).
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np


def bench(name: str = "nmpc-arm", quick: bool = False) -> dict:
    from safemav.common import params as P

    from . import closedloop as CL
    from .nmpc import ArmNmpc, ArmNmpcParams

    # the overrun fallback is disabled (1 s) so that the run does not depend on machine load;
    # ticks over 10 ms are counted instead
    p = P.build(ArmNmpcParams, {"deadline_ms": (1000.0, "bench")})
    t0 = time.perf_counter()
    nm = ArmNmpc(p)
    build_s = time.perf_counter() - t0
    sc = CL.Scenario(max_time_s=10.0 if quick else None)
    tr = CL.run(sc, controller=nm)
    ms = tr.solve_ms
    out = {"name": name, "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
           "max_ms": float(ms.max()), "mean_ms": float(ms.mean()), "n": int(ms.size),
           "over_10ms": int((ms > 10.0).sum()), "backend": nm.backend, "N": nm.N, "dt_s": nm.p.dt_s,
           "build_s": round(build_s, 3), "quick": bool(quick)}
    out.update({k: v for k, v in tr.summary.items() if k not in ("solve_median_ms", "solve_p99_ms")})
    if not quick:
        # the thesis's grid (10 ms × 200 = 2 s) on the first 10 s of the same run
        pt = P.build(ArmNmpcParams, {"deadline_ms": (1000.0, "bench"), "horizon_steps": (200, "bench"),
                                     "dt_s": (0.01, "bench")})
        tt = CL.run(CL.Scenario(max_time_s=10.0), controller=ArmNmpc(pt))
        out["thesis_grid_N200_dt10ms"] = {"median_ms": float(np.median(tt.solve_ms)),
                                          "p99_ms": float(np.percentile(tt.solve_ms, 99)), "n": int(tt.solve_ms.size),
                                          "ee_max_abs_mm": tt.summary["ee_max_abs_mm"]}
    return out


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench("nmpc-arm", quick="--quick" in sys.argv)))
