"""``safemav campaign mpc-vs-nmpc``: the same print-path references at increasing speed, flown with the
linear MPC graph (sim_lmpc: attitude + thrust to the emulated PixRacer, thesis 3.4-3.7) and with the
NMPC graph (sim_nmpc: NMPC + allocation, motor commands, thesis 4.5); tracking error vs speed.

    python -m safemav_tools.campaign_mpc [--speeds 0.05,0.1,0.2,0.4,0.8] [--controllers lmpc,nmpc]
                                         [--seed 1] [--layers 1] [--out DIR]

Each run is a normal ``safemav sim`` run of a generated scenario (its own folder with metrics.json);
the reference is the wavy print path of the ``path`` mission (missions/aabm.yaml geometry, one
0.3 m layer by default) at the given maximum speed.  The campaign writes ``campaign.json``,
``campaign.md`` (the table) and ``error_vs_speed.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from datetime import datetime
from pathlib import Path


from . import ROOT
from .runs import run_doc

GRAPHS = {"lmpc": "sim_lmpc", "nmpc": "sim_nmpc"}


def path_length(radius: float, wave: float, lobes: int, layers: int, layer_h: float) -> float:
    """Arc length of the wavy print path (numerically)."""
    import numpy as np
    ph = np.linspace(0.0, 2 * math.pi * layers, 20001)
    rad = radius + wave * np.sin(lobes * ph)
    p = np.stack([rad * np.cos(ph), rad * np.sin(ph), layer_h * ph / (2 * math.pi)], axis=1)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def scenario_doc(controller: str, speed: float, a) -> dict:
    radius, wave, lobes = a.radius, a.wave, a.lobes
    ramp = a.ramp_s
    L = path_length(radius, wave, lobes, a.layers, 0.02)
    # the mission keeps |v| <= speed with the fastest point of the wave; the mean speed is lower
    dur = 3.0 + 1.0 + a.settle_s + 2 * ramp + 1.6 * L / speed + 5.0
    sets = [f"mission.path_center=[{-radius},0.0,1.0]", f"mission.path_radius_m={radius}",
            f"mission.path_wave_m={wave}", f"mission.path_lobes={lobes}", f"mission.path_layers={a.layers}",
            f"mission.path_speed_mps={speed}", f"mission.path_ramp_s={ramp}",
            f"mission.path_settle_s={a.settle_s}"]
    return {"description": f"mpc-vs-nmpc: {controller} on the wavy path at {speed:g} m/s",
            "graph": GRAPHS[controller], "params": ["missions/aabm.yaml"], "set": sets,
            "duration_s": round(dur, 1), "end_state": "Hold", "end_hold_s": 0.5, "evaluate": "aabm"}


def campaign(a) -> list[dict]:
    rows = []
    combos = [(s, c) for s in a.speeds for c in a.controllers]
    for k, (speed, ctl) in enumerate(combos, 1):
        out = a.out / f"{ctl}-v{speed:g}"
        print(f"[{k}/{len(combos)}] {ctl} at {speed:g} m/s", flush=True)
        res = run_doc(scenario_doc(ctl, speed, a), a.seed, out)
        m = res.get("metrics", {})
        e = m.get("aabm_max_abs_err_xyz_m") or [None] * 3
        r = m.get("aabm_rmse_xyz_m") or [None] * 3
        rows.append({"controller": ctl, "speed_mps": speed, "completed": bool(res.get("completed")),
                     "max_axis_err_m": m.get("aabm_max_axis_err_m"),
                     "max_err_x_m": e[0], "max_err_y_m": e[1], "max_err_z_m": e[2],
                     "rmse_x_m": r[0], "rmse_y_m": r[1], "rmse_z_m": r[2],
                     "position_rmse_m": m.get("position_rmse_m"), "real_time_factor": m.get("real_time_factor")})
    return rows


def table(rows: list[dict]) -> str:
    keys = ["controller", "speed_mps", "completed", "max_axis_err_m", "max_err_x_m", "max_err_y_m",
            "max_err_z_m", "rmse_x_m", "rmse_y_m", "rmse_z_m"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[k]:.4f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    return "\n".join(lines)


def plot(rows: list[dict], out: Path) -> Path | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ctl in sorted({r["controller"] for r in rows}):
        rr = [r for r in rows if r["controller"] == ctl and r["max_axis_err_m"] is not None]
        if not rr:
            continue
        v = [r["speed_mps"] for r in rr]
        axs[0].plot(v, [100 * r["max_axis_err_m"] for r in rr], "o-", label=ctl)
        axs[1].plot(v, [100 * max(r["rmse_x_m"], r["rmse_y_m"], r["rmse_z_m"]) for r in rr], "o-", label=ctl)
    speeds = sorted({r["speed_mps"] for r in rows})
    for ax, lab in zip(axs, ["max per-axis |error| [cm]", "largest per-axis RMSE [cm]"]):
        ax.set_xscale("log")
        ax.set_xticks(speeds, [f"{v:g}" for v in speeds])     # the speeds flown, no minor-tick clutter
        ax.minorticks_off()
        ax.set_xlabel("path speed [m/s]")
        ax.set_ylabel(lab)
        ax.grid(True, which="both", lw=0.3)
        ax.legend()
    axs[0].axhline(1.5, color="r", lw=0.8, ls="--")
    fig.suptitle("linear MPC vs NMPC: tracking error vs reference speed (wavy print path)")
    fig.tight_layout()
    p = out / "error_vs_speed.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="safemav campaign mpc-vs-nmpc", description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", default="0.05,0.1,0.2,0.4,0.8",
                    type=lambda s: [float(x) for x in s.split(",") if x])
    ap.add_argument("--controllers", default="lmpc,nmpc", type=lambda s: [x for x in s.split(",") if x])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--layers", type=int, default=1)
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--wave", type=float, default=0.03)
    ap.add_argument("--lobes", type=int, default=4)
    ap.add_argument("--ramp-s", dest="ramp_s", type=float, default=2.0)
    ap.add_argument("--settle-s", dest="settle_s", type=float, default=4.0)
    ap.add_argument("--out", type=Path, default=None)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "mpc-vs-nmpc":
        argv = argv[1:]
    a = build_parser().parse_args(argv)
    bad = [c for c in a.controllers if c not in GRAPHS]
    if bad or any(not (0 < s <= 5) for s in a.speeds):
        print(f"safemav: controllers must be in {sorted(GRAPHS)}, speeds in (0, 5] m/s", file=sys.stderr)
        return 2
    a.out = a.out or ROOT / "runs" / f"campaign-mpc-vs-nmpc-{datetime.now():%Y%m%d-%H%M%S}"
    a.out.mkdir(parents=True, exist_ok=True)
    rows = campaign(a)
    (a.out / "campaign.json").write_text(json.dumps(rows, indent=2))
    md = table(rows)
    (a.out / "campaign.md").write_text(md + "\n")
    p = plot(rows, a.out)
    print(md)
    print(f"campaign: {a.out / 'campaign.json'}" + (f"\nplot:     {p}" if p else ""))
    return 0 if all(r["completed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
