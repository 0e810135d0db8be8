"""``safemav campaign writing``: aerial writing through the whole graph (sim_writing) over texts ×
end effector speeds × text sizes (thesis 5.9: velocity sweep 7.5–27.5 cm/s, size sweep 10–40 cm).

    safemav campaign writing [--texts RSS,E=mc^2,Hello] [--speeds 0.075,0.125,0.175,0.225,0.275]
                             [--sizes 0.10] [--accel-ratio 0.333] [--wind none|gusts] [--seed 1] [--out DIR] [--list]

Every combination text × speed × size is one normal ``safemav sim writing`` run (its own folder with
metrics.json and the Fig 5.5–5.11-style plots); the acceleration limit is speed × accel-ratio (the
thesis's RSS: 2.5 cm/s² at 7.5 cm/s).  The campaign writes ``campaign.json``, ``campaign.md`` (the
table) and ``errors_vs_speed.png`` / ``errors_vs_size.png``.  ``--list`` prints the runs and their
simulated durations without running them.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
from datetime import datetime
from pathlib import Path


from . import ROOT
from .runs import run_doc

# gusts: indoor air movement / rotor wash off the wall (ASSUMED), not in the thesis's runs
WIND = {"none": [], "gusts": ["sim.plant.wind.gust_sigma_mps=[0.3,0.3,0.1]"]}
KEYS = ["ee_max_abs_mm", "ee_p95_abs_mm", "ee_rmse_mm", "mav_max_abs_mm", "force_max_abs_err_n", "force_rmse_n",
        "contact_lost_fraction", "visual_mean_mm", "visual_p95_mm", "visual_max_mm", "visual_coverage",
        "nmpc_solve_median_ms", "nmpc_solve_p99_ms", "nmpc_fallbacks", "real_time_factor", "landed"]


def duration_s(text: str, speed: float, size: float, accel: float) -> float:
    from safemav.arm import writing as W
    tr = W.WritingTrajectory(W.WritingParams(text=text, height_m=size, v_max_mps=speed, a_max_mps2=accel))
    return tr.duration


def scenario_doc(text: str, speed: float, size: float, accel: float, wind: str = "none") -> dict:
    d = duration_s(text, speed, size, accel)
    sets = [f"writing.text={text}", f"writing.speed_mps={speed}", f"writing.accel_mps2={accel:.4g}",
            f"writing.height_m={size}"] + WIND[wind]
    return {"description": f"writing {text!r} at {speed * 100:g} cm/s, {size * 100:g} cm", "graph": "sim_writing",
            "set": sets, "duration_s": round(d + 45.0, 1), "end_state": "Landed", "end_hold_s": 1.0,
            "evaluate": "writing"}


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return "/".join(_fmt(x) for x in v)
    return str(v)


def table(rows: list[dict]) -> str:
    cols = ["text", "speed_cmps", "size_cm", "completed"] + KEYS
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines)


def plots(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    for xkey, lab, fname in (("speed_cmps", "end effector speed [cm/s]", "errors_vs_speed.png"),
                             ("size_cm", "text size [cm]", "errors_vs_size.png")):
        groups = {}
        for r in rows:
            if r.get("ee_max_abs_mm"):
                other = r["size_cm"] if xkey == "speed_cmps" else r["speed_cmps"]
                groups.setdefault((r["text"], other), []).append(r)
        groups = {k: sorted(v, key=lambda r: r[xkey]) for k, v in groups.items() if len(v) > 1}
        if not groups:
            continue
        fig, axs = plt.subplots(1, 3, figsize=(13, 4))
        for (text, other), rs in groups.items():
            x = [r[xkey] for r in rs]
            tag = f"{text} @ {other:g} {'cm' if xkey == 'speed_cmps' else 'cm/s'}"
            axs[0].plot(x, [max(r["ee_max_abs_mm"]) for r in rs], "o-", label=tag)
            axs[1].plot(x, [max(r["mav_max_abs_mm"]) for r in rs], "o-", label=tag)
            axs[2].plot(x, [r["visual_mean_mm"] for r in rs], "o-", label=tag + " mean")
            axs[2].plot(x, [r["visual_p95_mm"] for r in rs], "s--", label=tag + " p95")
        for ax, yl, lim in ((axs[0], "end effector max |e| (worst T axis) [mm]", 10), (axs[1], "MAV max |e| [mm]", 45),
                            (axs[2], "visual error [mm]", 10)):
            ax.axhline(lim, color="k", ls=":", lw=0.7)
            ax.set_xlabel(lab)
            ax.set_ylabel(yl)
            ax.legend(fontsize=7)
        fig.suptitle("aerial writing in the graph (dotted: thesis bounds)")
        fig.tight_layout()
        p = out / fname
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="safemav campaign writing")
    ap.add_argument("name", choices=["writing"])
    ap.add_argument("--texts", default="RSS,E=mc^2,Hello")
    ap.add_argument("--speeds", default="0.075,0.125,0.175,0.225,0.275")
    ap.add_argument("--sizes", default="0.10")
    ap.add_argument("--accel-ratio", type=float, default=1.0 / 3.0, help="a_max = speed × this (1/s)")
    ap.add_argument("--wind", choices=sorted(WIND), default="none")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--list", action="store_true", help="print the runs and their durations, run nothing")
    a = ap.parse_args(argv)
    texts = a.texts.split(",")
    try:
        speeds = [float(x) for x in a.speeds.split(",")]
        sizes = [float(x) for x in a.sizes.split(",")]
    except ValueError as e:
        print(f"safemav campaign writing: {e}", file=sys.stderr)
        return 2
    combos = list(itertools.product(texts, speeds, sizes))
    if a.list:
        for text, v, h in combos:
            print(f"{text:<8} {v * 100:5.1f} cm/s {h * 100:4.0f} cm  writing {duration_s(text, v, h, v * a.accel_ratio):6.1f} s")
        return 0
    out = Path(a.out) if a.out else ROOT / "runs" / f"campaign-writing-{datetime.now():%Y%m%d-%H%M%S}"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, (text, v, h) in enumerate(combos, 1):
        acc = v * a.accel_ratio
        name = f"{_slug(text)}-v{v * 1000:.0f}-h{h * 1000:.0f}" + ("" if a.wind == "none" else f"-{a.wind}")
        print(f"[{k}/{len(combos)}] {text} at {v * 100:g} cm/s, {h * 100:g} cm", flush=True)
        res = run_doc(scenario_doc(text, v, h, acc, a.wind), a.seed, out / name)
        m = res.get("metrics", {})
        row = {"text": text, "speed_cmps": round(v * 100, 2), "size_cm": round(h * 100, 1), "accel_cmps2": round(acc * 100, 2),
               "wind": a.wind, "completed": bool(res.get("completed")), "run": name}
        row.update({key: m.get(key) for key in KEYS})
        rows.append(row)
        (out / "campaign.json").write_text(json.dumps(rows, indent=2))     # partial results survive a stop
        (out / "campaign.md").write_text(table(rows) + "\n")
    print(table(rows))
    for p in plots(rows, out):
        print(f"plot: {p}")
    return 0 if all(r["completed"] for r in rows) else 1


__all__ = ["main", "scenario_doc", "table", "plots", "duration_s"]
