"""``safemav campaign NAME``: many scenario runs, one table and box plots.

    safemav campaign faults [--seeds 1,2,3] [--motors 1,2,3,4,5,6] [--winds none,gusts] [--out DIR]
    safemav campaign mpc-vs-nmpc [--speeds ...]   (safemav_tools.campaign_mpc)
    safemav campaign landing [--speeds ...] [--seeds ...] [--winds ...]   (safemav_tools.campaign_landing)
    safemav campaign writing [--texts ...] [--speeds ...] [--sizes ...]   (safemav_tools.campaign_writing)
    safemav campaign robustness [--axes ...] [--scenarios ...] [--resume]  (safemav_tools.campaign_robustness)

``faults``: every motor × {motor_failure_hover, motor_failure_square} × seeds × wind, as thesis
4.8.2 and beyond.  Each run is a normal ``safemav sim`` run (its own folder with metrics.json);
the campaign writes ``campaign.json``, ``campaign.md`` (the table) and box plots.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
from datetime import datetime
from pathlib import Path

import numpy as np

from . import ROOT
from .runs import run_once

WIND = {"none": [], "gusts": ["sim.plant.wind.steady_mps=[1.0,0.5,0.0]", "sim.plant.wind.gust_sigma_mps=[0.8,0.8,0.3]"]}


def faults(a) -> list[dict]:
    rows = []
    combos = list(itertools.product(a.scenarios, a.motors, a.seeds, a.winds))
    for k, (sc, motor, seed, wind) in enumerate(combos, 1):
        out = a.out / f"{sc}-m{motor}-s{seed}-{wind}"
        print(f"[{k}/{len(combos)}] {sc} motor {motor} seed {seed} wind {wind}", flush=True)
        sets = [f"sim.fault.motor={motor}"] + WIND[wind]
        doc = run_once(sc, seed, out, sets)
        m = doc.get("metrics", {})
        rows.append({"scenario": sc, "motor": motor, "seed": seed, "wind": wind, "completed": doc.get("completed"),
                     "recovered": m.get("recovered"), "detection_delay_s": m.get("detection_delay_s"),
                     "altitude_loss_m": m.get("altitude_loss_m"), "false_positives": m.get("false_positives"),
                     "post_failure_position_rmse_m": m.get("post_failure_position_rmse_m")})
    return rows


def _table(rows: list[dict]) -> str:
    keys = list(rows[0].keys())
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()) + " |")
    det = [r["detection_delay_s"] for r in rows if r["detection_delay_s"] is not None]
    rec = [bool(r["recovered"]) for r in rows]
    alt = [r["altitude_loss_m"] for r in rows if r["altitude_loss_m"] is not None]
    lines.append("")
    lines.append(f"recovered {sum(rec)}/{len(rec)}; detection median {np.median(det):.3f} s, worst {max(det):.3f} s; "
                 f"altitude loss median {np.median(alt):.3f} m, worst {max(alt):.3f} m" if det and alt else
                 f"recovered {sum(rec)}/{len(rec)}")
    return "\n".join(lines)


def _boxplots(rows: list[dict], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, lab in ((axs[0], "detection_delay_s", "detection delay [s]"), (axs[1], "altitude_loss_m", "altitude loss [m]")):
        groups = sorted({r["scenario"] for r in rows})
        data = [[r[key] for r in rows if r["scenario"] == g and r[key] is not None] for g in groups]
        ax.boxplot(data, tick_labels=[g.replace("motor_failure_", "") for g in groups])
        ax.set_ylabel(lab)
    fig.tight_layout()
    p = out / "campaign_boxplots.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def main(argv: list[str]) -> int:
    if argv and argv[0] == "mpc-vs-nmpc":          # the linear MPC against the NMPC at increasing speed
        from . import campaign_mpc
        return int(campaign_mpc.main(argv) or 0)
    if argv and argv[0] == "writing":              # aerial writing: texts x speeds x sizes (thesis 5.9)
        from . import campaign_writing
        return int(campaign_writing.main(argv) or 0)
    if argv and argv[0] == "robustness":           # stability margins over mass, thrust, CoM, latency, wind
        from . import campaign_robustness
        return int(campaign_robustness.main(argv) or 0)
    if argv and argv[0] == "landing":              # landing on the moving target at Table 3.1's speeds
        from . import campaign_landing
        return int(campaign_landing.main(argv) or 0)
    ap = argparse.ArgumentParser(prog="safemav campaign", epilog="mpc-vs-nmpc, writing, landing and robustness have options "
                                 "of their own: safemav campaign NAME --help. The options below are faults'.")
    ap.add_argument("name", choices=["faults", "mpc-vs-nmpc", "writing", "landing", "robustness"],
                    help="faults: motor failures x seeds x winds (4.8); mpc-vs-nmpc: the linear MPC against the "
                         "NMPC at increasing speed (6.2); writing: texts x speeds x sizes (5.9); landing: the "
                         "moving target at Table 3.1's speeds (3.6); robustness: the stability margins over "
                         "mass, thrust, CoM, latency and wind (params/campaigns/robustness.yaml)")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--motors", default="1,2,3,4,5,6")
    ap.add_argument("--winds", default="none,gusts")
    ap.add_argument("--scenarios", default="motor_failure_hover,motor_failure_square")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    a.seeds = [int(x) for x in a.seeds.split(",")]
    a.motors = [int(x) for x in a.motors.split(",")]
    a.winds = a.winds.split(",")
    a.scenarios = a.scenarios.split(",")
    bad = [w for w in a.winds if w not in WIND]
    if bad:
        print(f"safemav campaign: unknown wind {bad[0]!r} (none, gusts)", file=sys.stderr)
        return 2
    a.out = Path(a.out) if a.out else ROOT / "runs" / f"campaign-{a.name}-{datetime.now():%Y%m%d-%H%M%S}"
    a.out.mkdir(parents=True, exist_ok=True)
    rows = faults(a)
    (a.out / "campaign.json").write_text(json.dumps(rows, indent=2))
    table = _table(rows)
    (a.out / "campaign.md").write_text(table + "\n")
    print(table)
    print(f"box plots: {_boxplots(rows, a.out)}")
    return 0 if all(r["recovered"] for r in rows) else 1
