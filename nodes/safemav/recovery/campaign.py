"""Motor-failure campaign in the pure harness: every motor x {hover, square} x seeds.

    python -m safemav.recovery.campaign [--motors 1,2,...] [--scenarios hover,square] [--seeds 0,1]
        [--strategy reverse_opposite|drop_yaw|all_bidirectional] [--no-policy] [--no-noise]
        [--known-failure] [--set recovery.key=value ...] [--json FILE]

Prints one row per run, a summary per scenario and the JSON (stdout, or --json FILE).  Goals
(issue 7): recovered in 100 % of the runs, altitude loss <= 0.3 m (thesis 0.3-0.52 m); recovered =
within 0.2 m of the reference and 15 deg of the reference yaw from some time after the failure to
the end of the run (at least the last 1 s), without touching the ground.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from safemav.common import params as P

from .harness import Case, Setup, run
from .policy import RecoveryParams


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def _recovery(setup: Setup, sets: list[str], enabled: bool) -> RecoveryParams:
    flat = {k: (v, "defaults") for k, v in P.to_flat(setup.recovery).items()}
    for s in sets:
        if s.startswith("recovery."):
            _, key, val = P.parse_set(s)
            flat[key] = (val, "--set")
    flat["enabled"] = (enabled, "--no-policy" if not enabled else "defaults")
    return P.build(RecoveryParams, flat)


def summarise(rows: list[dict]) -> dict:
    def med(k):
        v = [r[k] for r in rows if r[k] is not None]
        return float(np.median(v)) if v else None

    def mx(k):
        v = [r[k] for r in rows if r[k] is not None]
        return float(np.max(v)) if v else None

    n = len(rows)
    return {"runs": n, "recovered": sum(bool(r["recovered"]) for r in rows),
            "recovered_pct": 100.0 * sum(bool(r["recovered"]) for r in rows) / max(n, 1),
            "alt_loss_median_m": med("alt_loss_m"), "alt_loss_max_m": mx("alt_loss_m"),
            "detect_delay_median_s": med("detect_delay_s"), "detect_delay_max_s": mx("detect_delay_s"),
            "rmse_post_median_m": med("rmse_post_m"), "max_yaw_err_max_deg": mx("max_yaw_err_deg"),
            "recovery_time_max_s": mx("recovery_time_s"),
            "position_recovered": sum(bool(r["pos_recovered"]) for r in rows), "wrong_motor": sum(bool(r["wrong_motor"]) for r in rows),
            "crashed": sum(bool(r["crashed"]) for r in rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="safemav.recovery.campaign", description=__doc__.split("\n")[0])
    ap.add_argument("--motors", default="1,2,3,4,5,6", help="1-based motor numbers")
    ap.add_argument("--scenarios", default="hover,square")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--strategy", default="reverse_opposite",
                    choices=["reverse_opposite", "drop_yaw", "all_bidirectional"])
    ap.add_argument("--no-policy", action="store_true", help="only set_failed in the allocation (the old behaviour)")
    ap.add_argument("--no-noise", action="store_true", help="noise-free IMU for the health EKF")
    ap.add_argument("--known-failure", action="store_true",
                    help="no EKF: the failure is declared detect_delay s after the injection")
    ap.add_argument("--detect-delay", type=float, default=0.085)
    ap.add_argument("--latency-ms", default="0",
                    help="state sample -> motor command delay(s), comma-separated (the graph's real-time chain)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.KEY=VALUE",
                    help="override nmpc./allocation./fault./sim./recovery. parameters")
    ap.add_argument("--json", default=None, help="write the JSON here instead of stdout")
    ap.add_argument("--quiet", action="store_true", help="no per-run rows")
    a = ap.parse_args(argv)
    t0 = time.time()
    setup = Setup([s for s in a.set if not s.startswith("recovery.")])
    rp = _recovery(setup, a.set, not a.no_policy)
    rows = []
    hdr = (f"{'scen':6s} {'mot':>3s} {'seed':>4s} {'rec':>4s} {'det_s':>6s} {'alt_m':>6s} {'maxe_m':>6s} "
           f"{'maxyaw':>6s} {'rmse_m':>6s} {'trec_s':>6s} {'rev':>3s} {'lat_ms':>6s}")
    if not a.quiet:
        print(hdr)
    for scen in a.scenarios.split(","):
        for m in _ints(a.motors):
            for seed, lat in [(s, l) for s in _ints(a.seeds) for l in _floats(a.latency_ms)]:
                case = Case(motor=m - 1, scenario=scen, seed=seed, imu_noise=not a.no_noise,
                            strategy=a.strategy, known_failure=a.known_failure, detect_delay_s=a.detect_delay,
                            latency_s=lat * 1e-3)
                r = run(setup, case, rp)
                row = r.row()
                rows.append(row)
                if not a.quiet:
                    f = lambda v, n=3: "  n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
                        else f"{v:.{n}f}"
                    print(f"{scen:6s} {m:3d} {seed:4d} {'yes' if r.recovered else 'NO':>4s} {f(row['detect_delay_s']):>6s} "
                          f"{f(row['alt_loss_m']):>6s} {f(row['max_pos_err_m'], 2):>6s} {f(row['max_yaw_err_deg'], 0):>6s} "
                          f"{f(row['rmse_post_m']):>6s} {f(row['recovery_time_s'], 2):>6s} {row['reversals']:3d} {lat:6.1f}",
                          flush=True)
    summary = {s: summarise([r for r in rows if r["scenario"] == s]) for s in a.scenarios.split(",")}
    summary["all"] = summarise(rows)
    for k, s in summary.items():
        print(f"# {k}: recovered {s['recovered']}/{s['runs']} (position only {s['position_recovered']}), altitude loss median {s['alt_loss_median_m']} "
              f"max {s['alt_loss_max_m']} m, detection median {s['detect_delay_median_s']} max "
              f"{s['detect_delay_max_s']} s, post-failure RMSE median {s['rmse_post_median_m']} m")
    out = {"strategy": a.strategy, "policy": P.to_flat(rp), "known_failure": a.known_failure,
           "imu_noise": not a.no_noise, "summary": summary, "runs": rows, "wall_s": round(time.time() - t0, 1)}
    text = json.dumps(out, indent=1, default=float)
    if a.json:
        with open(a.json, "w") as fh:
            fh.write(text)
        print(f"# JSON written to {a.json}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
