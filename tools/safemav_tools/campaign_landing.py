"""``safemav campaign landing``: landing on the moving ground vehicle at Table 3.1's twelve speeds ×
seeds × wind, each a normal ``safemav sim landing --set target.speed=V`` run (its own folder with
metrics.json); the campaign writes ``campaign.json``, ``campaign.md`` (the table, with the thesis's
row for comparison) and ``landing_vs_speed.png`` (e_xy and the time from the first detection vs speed).

    safemav campaign landing [--speeds 1.3,1.7,...] [--seeds 1,2] [--winds none,breeze] [--out DIR]

Thesis (Table 3.1, real flights, estimates only): 10 of 12 landings, e_xy up to 45.8 cm.
Goal here: every speed succeeds and e_xy <= 15 cm (ground truth of the simulator).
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

# Table 3.1: average target velocity, e_xy [cm], duration [s], outcome
THESIS = [(1.3, 2.5, 5.1, "S"), (1.7, 11.8, 4.8, "S"), (2.0, 5.2, 5.6, "S"), (2.0, 30.6, 7.7, "S"),
          (2.3, 16.5, 7.1, "S"), (2.4, 6.6, 5.7, "S"), (3.5, 30.2, 5.0, "S"), (3.8, 18.6, 5.9, "S"),
          (4.0, 15.6, 7.5, "F"), (4.6, 29.8, 6.1, "S"), (5.0, 45.8, 5.6, "S"), (5.7, 7.6, 5.0, "F")]
SPEEDS = [r[0] for r in THESIS]
WIND = {"none": [],
        "breeze": ["sim.plant.wind.steady_mps=[2.0,1.0,0.0]", "sim.plant.wind.gust_sigma_mps=[0.8,0.8,0.3]"],
        "gusts": ["sim.plant.wind.steady_mps=[1.0,0.5,0.0]", "sim.plant.wind.gust_sigma_mps=[0.8,0.8,0.3]"]}


def campaign(a) -> list[dict]:
    rows = []
    combos = list(itertools.product(a.winds, a.seeds, a.speeds))
    for k, (wind, seed, speed) in enumerate(combos, 1):
        out = a.out / f"v{speed:g}-s{seed}-{wind}-{k}"
        print(f"[{k}/{len(combos)}] target {speed:g} m/s, seed {seed}, wind {wind}", flush=True)
        doc = run_once("landing", seed, out, [f"target.speed={speed}"] + WIND[wind], a.record)
        m = doc.get("metrics", {})
        e = m.get("landing_e_xy_m")
        row = {"speed_mps": speed, "seed": seed, "wind": wind, "completed": bool(doc.get("completed")),
               "success": bool(m.get("landing_success")), "e_xy_cm": None if e is None else 100 * e,
               "touchdown_speed_mps": m.get("landing_touchdown_speed_mps"),
               "touchdown_tilt_deg": m.get("landing_touchdown_tilt_deg"),
               "t_from_detection_s": m.get("landing_time_from_first_detection_s"),
               "target_losses": m.get("landing_target_losses"),
               "est_err_median_cm": None if m.get("target_est_err_median_m") is None else 100 * m["target_est_err_median_m"],
               "failure": m.get("landing_failure") or m.get("failure") or m.get("evaluation_error"),
               "run": out.name}
        print(f"    success {row['success']}  e_xy {row['e_xy_cm'] if e is None else round(row['e_xy_cm'], 1)} cm  "
              f"from detection {row['t_from_detection_s']}", flush=True)
        rows.append(row)
    return rows


def summary(rows: list[dict]) -> str:
    ok = [r for r in rows if r["success"]]
    e = [r["e_xy_cm"] for r in ok if r["e_xy_cm"] is not None]
    d = [r["t_from_detection_s"] for r in ok if r["t_from_detection_s"] is not None]
    s = f"success {len(ok)}/{len(rows)}"
    if e:
        s += (f"; e_xy median {np.median(e):.1f} cm, worst {max(e):.1f} cm ({sum(x <= 15.0 for x in e)}/{len(rows)}"
              f" within the 15 cm goal); time from the first detection median {np.median(d):.1f} s, "
              f"range {min(d):.1f}-{max(d):.1f} s")
    return s + ".  Thesis (Table 3.1): 10/12, e_xy up to 45.8 cm, 4.8-7.7 s."


def table(rows: list[dict]) -> str:
    keys = ["speed_mps", "seed", "wind", "success", "e_xy_cm", "touchdown_speed_mps", "touchdown_tilt_deg",
            "t_from_detection_s", "target_losses", "est_err_median_cm", "failure"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[k]:.2f}" if isinstance(r[k], float) else ("" if r[k] is None else str(r[k]))
                                       for k in keys) + " |")
    lines += ["", summary(rows), "",
              "Thesis Table 3.1: " + ", ".join(f"{v:g} m/s {o} {ex:g} cm {du:g} s" for v, ex, du, o in THESIS)]
    return "\n".join(lines)


def plot(rows: list[dict], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    tv = [r[0] for r in THESIS]
    axs[0].plot(tv, [r[1] for r in THESIS], "s", mfc="none", color="gray", label="thesis Table 3.1")
    axs[1].plot(tv, [r[2] for r in THESIS], "s", mfc="none", color="gray", label="thesis Table 3.1")
    for wind in sorted({r["wind"] for r in rows}):
        rr = [r for r in rows if r["wind"] == wind]
        good = [r for r in rr if r["success"] and r["e_xy_cm"] is not None]
        bad = [r for r in rr if not r["success"]]
        l, = axs[0].plot([r["speed_mps"] for r in good], [r["e_xy_cm"] for r in good], "o", label=f"here, wind {wind}")
        axs[0].plot([r["speed_mps"] for r in bad], [0.0] * len(bad), "x", color=l.get_color(), ms=10,
                    label=f"failed, wind {wind}" if bad else None)
        axs[1].plot([r["speed_mps"] for r in good], [r["t_from_detection_s"] for r in good], "o", color=l.get_color())
    axs[0].axhline(15.0, color="g", ls=":", lw=0.8, label="goal 15 cm")
    axs[0].set_ylabel("e_xy at touchdown [cm]")
    axs[1].set_ylabel("time from the first detection [s]")
    for ax in axs:
        ax.set_xlabel("target speed [m/s]")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("landing on the moving target vs its speed (" + summary(rows).split(";")[0] + ")", fontsize=10)
    fig.tight_layout()
    p = out / "landing_vs_speed.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="safemav campaign landing", description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS),
                    type=lambda s: [float(x) for x in s.split(",") if x])
    ap.add_argument("--seeds", default="1,2", type=lambda s: [int(x) for x in s.split(",") if x])
    ap.add_argument("--winds", default="breeze", type=lambda s: [x for x in s.split(",") if x])
    ap.add_argument("--record", action="store_true", help="also record every run to MCAP")
    ap.add_argument("--out", type=Path, default=None)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "landing":
        argv = argv[1:]
    a = build_parser().parse_args(argv)
    bad = [w for w in a.winds if w not in WIND]
    if bad or any(not (0 < s <= 10) for s in a.speeds):
        print(f"safemav campaign landing: winds must be in {sorted(WIND)}, speeds in (0, 10] m/s", file=sys.stderr)
        return 2
    a.out = a.out or ROOT / "runs" / f"campaign-landing-{datetime.now():%Y%m%d-%H%M%S}"
    a.out.mkdir(parents=True, exist_ok=True)
    rows = campaign(a)
    (a.out / "campaign.json").write_text(json.dumps(rows, indent=2))
    md = table(rows)
    (a.out / "campaign.md").write_text(md + "\n")
    p = plot(rows, a.out)
    print(md)
    print(f"campaign: {a.out / 'campaign.json'}\nplot:     {p}")
    return 0 if all(r["success"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
