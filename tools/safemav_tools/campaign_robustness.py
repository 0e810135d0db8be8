"""``safemav campaign robustness``: the stability margins of issue 19 (item 3).

    safemav campaign robustness [--axes mass_pct,latency_ms] [--scenarios hover,step] [--seeds 1]
                                [--values latency_ms=0,20,40] [--set KEY=VALUE] [--resume] [--record] [--out DIR]
                                [--file params/campaigns/robustness.yaml]

The campaign file (``params/campaigns/robustness.yaml``) lists the scenarios, the axes with their
values and the goal. Every axis is swept alone from the vehicle file's default mismatch; every run
is a normal ``safemav sim SCENARIO --set ...`` run of the whole graph (lockstep) in its own folder
``OUT/SCENARIO-AXIS-VALUE-sSEED``. For each run the campaign records whether the scenario met its
figure (the scenario file's own ``require:``) and whether it stayed stable (the campaign file's
``stable:`` rule for that scenario), and for each scenario and axis the *margins*: the contiguous
range around the default over which every run met its figure, and over which every run was stable.

Output: ``campaign.json`` (one row per run, every metric the table uses, the ``--set`` strings and
the run's folder), ``campaign.md`` (the margins, the goal check and the rows) and
``robustness.png`` (per axis: each scenario's figure metric as a fraction of its bound; crosses mark
the runs that went unstable). ``--resume`` reuses every run folder that already has a metrics.json.
Exit code 0 when the goal of the campaign file is met, 1 when it is not, 2 on a usage error.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Callable

import yaml

from . import PARAMS, ROOT

CAMPAIGN_FILE = PARAMS / "campaigns" / "robustness.yaml"


@dataclass(frozen=True)
class Base:
    """The default mismatch the axes start from (vehicle file + simulator defaults)."""
    mass_scale: float
    k_T_scale: tuple
    com_offset_m: tuple
    wind_mps: tuple
    link_delay_s: float

    @classmethod
    def load(cls, vehicle_file: Path = PARAMS / "vehicles" / "hex_bidir.yaml",
             sim_file: Path = PARAMS / "sim" / "default.yaml") -> "Base":
        from safemav.common import params as P
        from safemav.sim.schema import SimConfig
        plant = P.load(SimConfig, [str(vehicle_file)], "sim").plant
        sim = (yaml.safe_load(Path(sim_file).read_text()) or {}).get("sim", {}).get("ros__parameters", {})
        return cls(plant.mass_scale, tuple(plant.k_T_scale), tuple(plant.com_offset_m),
                   tuple(plant.wind.steady_mps), float(sim.get("lockstep_link_delay_s", 0.0)))


def _vec(v) -> str:
    return "[" + ",".join(f"{float(x):.6g}" for x in v) + "]"


@dataclass(frozen=True)
class Axis:
    unit: str
    doc: str
    default: Callable[[Base], float]        # the axis value of the default plant
    sets: Callable[[Base, float], list]     # value -> the run's --set strings


AXES: dict[str, Axis] = {
    "mass_pct": Axis("%", "plant mass against the model's (Table 4.2)",
                     lambda b: round((b.mass_scale - 1.0) * 100.0, 6),
                     lambda b, v: [f"sim.plant.mass_scale={1.0 + v / 100.0:.6g}"]),
    "thrust_pct": Axis("%", "every motor's thrust coefficient, on top of the file's per-motor spread",
                       lambda b: 0.0,
                       lambda b, v: [f"sim.plant.k_T_scale={_vec([k * (1.0 + v / 100.0) for k in b.k_T_scale])}"]),
    "com_x_cm": Axis("cm", "centre of mass off the geometric centre along x_B (y, z as in the file)",
                     lambda b: round(b.com_offset_m[0] * 100.0, 6),
                     lambda b, v: [f"sim.plant.com_offset_m={_vec([v / 100.0, *b.com_offset_m[1:]])}"]),
    "latency_ms": Axis("ms", "command latency on top of lockstep's link delay (sim.lockstep_link_delay_s)",
                       lambda b: 0.0,
                       lambda b, v: [f"sim.lockstep_link_delay_s={b.link_delay_s + v / 1000.0:.6g}"]),
    "wind_mps": Axis("m/s", "steady wind along x_W (y, z as in the file)",
                     lambda b: float(b.wind_mps[0]),
                     lambda b, v: [f"sim.plant.wind.steady_mps={_vec([v, *b.wind_mps[1:]])}"]),
}


@dataclass(frozen=True)
class Run:
    scenario: str
    axis: str           # "default" for the default plant (shared by every axis)
    value: float
    seed: int
    sets: tuple

    @property
    def name(self) -> str:
        return f"{self.scenario}-default-s{self.seed}" if self.axis == "default" else \
            f"{self.scenario}-{self.axis}-{self.value:g}-s{self.seed}"


def plan(defn: dict, base: Base, scenarios: list[str], axes: dict[str, list[float]], seeds: list[int]) -> list[Run]:
    """Every (scenario, seed): the default plant once, then each axis's values but its default."""
    runs = []
    for sc in scenarios:
        for seed in seeds:
            runs.append(Run(sc, "default", math.nan, seed, ()))
            for ax, values in axes.items():
                d = AXES[ax].default(base)
                for v in values:
                    if not math.isclose(v, d, abs_tol=1e-9):
                        runs.append(Run(sc, ax, float(v), seed, tuple(AXES[ax].sets(base, float(v)))))
    return runs


def check(rule: dict, m: dict) -> list[str]:
    """The rules of ``rule`` that the metrics ``m`` break, in a scenario ``require:``'s language."""
    from .evaluate import _passed
    mm = dict(m)
    _passed("", mm, {"require": rule})
    return [f for f in mm["require_failed"] if f != "took_off"]


def crashed(m: dict) -> bool:
    return any("crashed" in e for e in m.get("events", []))


def declarations(m: dict) -> int:
    """Motor failures the health monitor declared (in a scenario without a fault, each is a false alarm)."""
    return sum(1 for e in m.get("events", []) if " fault: motor " in e and " failed" in e)


def verdict(scenario_rule: dict, doc: dict) -> dict:
    """One run's row fields: the metric, whether it met its figure and whether it stayed stable."""
    m = doc.get("metrics", {}) or {}
    completed = bool(doc.get("completed")) and bool(m)
    took_off = bool(m.get("took_off"))
    unstable = check(scenario_rule.get("stable", {}), m) if completed else ["no metrics"]
    stable = completed and took_off and not crashed(m) and not unstable
    figure_failed = list(m.get("require_failed", ["no metrics"]))
    n_decl = declarations(m) if completed else None
    allowed = scenario_rule.get("max_declarations")
    if allowed is not None and n_decl is not None and n_decl > int(allowed):
        figure_failed.append(f"motor_declarations = {n_decl} (at most {int(allowed)}: no false alarm)")
    return {"metric": scenario_rule["metric"], "value_metric": m.get(scenario_rule["metric"]),
            "completed": completed, "took_off": took_off, "crashed": crashed(m),
            "meets_figure": bool(stable and m.get("passed") and not figure_failed),
            "stable": bool(stable), "figure_failed": figure_failed, "unstable_because": unstable,
            "motor_declarations": n_decl,
            "false_positives": m.get("false_positives"), "detection_delay_s": m.get("detection_delay_s"),
            "position_max_err_m": m.get("position_max_err_m"), "real_time_factor": m.get("real_time_factor")}


def margins(rows: list[dict], defaults: dict[str, float], key: str) -> dict:
    """Per (scenario, axis): the contiguous range of values around the default over which every run of
    the grid (all seeds) has ``key`` true, as ``(lo, hi, lo_is_grid_end, hi_is_grid_end)``; ``None``
    when the default itself fails. The default plant's runs count for every axis."""
    out = {}
    for sc in sorted({r["scenario"] for r in rows}):
        rs = [r for r in rows if r["scenario"] == sc]
        ok_default = all(r[key] for r in rs if r["axis"] == "default")
        for ax, d in defaults.items():
            pts: dict[float, bool] = {}
            for r in rs:
                if r["axis"] == ax:
                    pts[r["value"]] = pts.get(r["value"], True) and bool(r[key])
            if not pts:
                continue
            pts[d] = pts.get(d, True) and ok_default
            vals = sorted(pts)
            i = vals.index(d)
            if not pts[d]:
                out[(sc, ax)] = None
                continue
            lo = i
            while lo > 0 and pts[vals[lo - 1]]:
                lo -= 1
            hi = i
            while hi < len(vals) - 1 and pts[vals[hi + 1]]:
                hi += 1
            out[(sc, ax)] = (vals[lo], vals[hi], lo == 0, hi == len(vals) - 1)
    return out


def _fmt_range(m, unit: str) -> str:
    if m is None:
        return "fails at the default"
    lo, hi, lo_end, hi_end = m
    return f"{'≤' if lo_end else ''}{lo:g} … {'≥' if hi_end else ''}{hi:g} {unit}"


def goal_check(goal: dict, fig: dict, stab: dict, scenarios: list[str]) -> list[str]:
    """What the campaign file's goal asks and the margins do not show (empty: the goal is met)."""
    missed = []
    for key, mm in (("stable", stab), ("figure", fig)):
        for ax, (want_lo, want_hi) in (goal.get(key) or {}).items():
            for sc in scenarios:
                if (sc, ax) not in mm:
                    continue                # the axis was not flown in this campaign
                m = mm[(sc, ax)]
                if m is None or m[0] > want_lo + 1e-9 or m[1] < want_hi - 1e-9:
                    missed.append(f"{sc}: {key} over {ax} {want_lo:g} … {want_hi:g} (has {_fmt_range(m, '')})")
    return missed


def table(rows: list[dict], defaults: dict[str, float], goal: dict, scenarios: list[str]) -> str:
    fig, stab = margins(rows, defaults, "meets_figure"), margins(rows, defaults, "stable")
    axes = [ax for ax in defaults if any((sc, ax) in stab for sc in scenarios)]
    lines = ["Margins: the range around the default plant (default in brackets) over which every run met its",
             "figure / stayed stable. ≤ and ≥ mark the end of the grid (the margin may be wider).", "",
             "| scenario | " + " | ".join(f"{ax} [{defaults[ax]:g}]" for ax in axes) + " |",
             "|---|" + "---|" * len(axes)]
    for sc in scenarios:
        cells = []
        for ax in axes:
            u = AXES[ax].unit
            cells.append(f"figure {_fmt_range(fig.get((sc, ax)), u)}<br>stable {_fmt_range(stab.get((sc, ax)), u)}"
                         if (sc, ax) in stab else "—")
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    missed = goal_check(goal, fig, stab, scenarios)
    lines += ["", "Goal (campaign file): " + ("met" if not missed else "not met:")]
    lines += [f"- {x}" for x in missed]
    keys = ["scenario", "axis", "value", "seed", "metric", "value_metric", "meets_figure", "stable",
            "motor_declarations", "figure_failed", "unstable_because"]
    lines += ["", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k)
            cells.append("" if v is None or (isinstance(v, float) and math.isnan(v)) else
                         f"{v:.4g}" if isinstance(v, float) else "; ".join(v) if isinstance(v, list) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _bound(scenario: str, metric: str) -> float | None:
    from .scenario import load_scenario
    b = (load_scenario(scenario).get("require") or {}).get(metric)
    return float(b) if isinstance(b, (int, float)) and not isinstance(b, bool) and b > 0 else None


def plot(rows: list[dict], defaults: dict[str, float], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    axes = [ax for ax in defaults if any(r["axis"] == ax for r in rows)]
    scen = sorted({r["scenario"] for r in rows})
    fig, axs = plt.subplots(1, max(1, len(axes)), figsize=(3.6 * max(1, len(axes)), 3.8), sharey=True, squeeze=False)
    for a, ax in zip(axs[0], axes):
        for sc in scen:
            rs = [r for r in rows if r["scenario"] == sc and r["axis"] in (ax, "default")]
            if not rs:
                continue
            bound = _bound(sc, rs[0]["metric"])
            pts = sorted(((defaults[ax] if r["axis"] == "default" else r["value"]), r) for r in rs)
            x = [p for p, _ in pts]
            y = [(r["value_metric"] / bound if bound and r["value_metric"] is not None else
                  (1.0 if r["meets_figure"] else 2.0)) for _, r in pts]
            y = [min(v, 3.0) for v in y]
            line, = a.plot(x, y, "o-", ms=4, label=sc)
            bad = [(xx, yy) for xx, yy, (_, r) in zip(x, y, pts) if not r["stable"]]
            if bad:
                a.plot([b[0] for b in bad], [b[1] for b in bad], "x", color=line.get_color(), ms=10, mew=2)
        a.axhline(1.0, color="k", lw=0.8, ls=":")
        a.axvline(defaults[ax], color="gray", lw=0.6, ls="--")
        a.set_xlabel(f"{ax} [{AXES[ax].unit}]")
        a.grid(True, lw=0.3)
    axs[0][0].set_ylabel("figure metric / its bound (≤ 1 meets; x: unstable)")
    axs[0][0].legend(fontsize=7)
    fig.suptitle("robustness: each axis alone from the default mismatch (dashed: default)", fontsize=10)
    fig.tight_layout()
    p = out / "robustness.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="safemav campaign robustness", description=__doc__.split("\n")[0])
    ap.add_argument("--file", type=Path, default=CAMPAIGN_FILE, help="campaign file (default %(default)s)")
    ap.add_argument("--scenarios", default=None, help="comma-separated subset of the file's scenarios")
    ap.add_argument("--axes", default=None, help="comma-separated subset of the file's axes")
    ap.add_argument("--values", action="append", default=[], metavar="AXIS=V1,V2",
                    help="replace an axis's values (repeatable)")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds (default: the file's)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a parameter for every run (a candidate setting against the same grid; repeatable)")
    ap.add_argument("--resume", action="store_true", help="reuse the run folders of OUT that have a metrics.json")
    ap.add_argument("--record", action="store_true", help="also record every run to MCAP")
    ap.add_argument("--out", type=Path, default=None)
    return ap


def _select(all_: list, pick: str | None, what: str) -> list:
    if pick is None:
        return list(all_)
    sel = [x for x in pick.split(",") if x]
    bad = [x for x in sel if x not in all_]
    if bad:
        raise ValueError(f"unknown {what} {bad[0]!r} (the campaign file has {', '.join(all_)})")
    return sel


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "robustness":
        argv = argv[1:]
    a = build_parser().parse_args(argv)
    try:
        defn = yaml.safe_load(Path(a.file).read_text()) or {}
        bad = [ax for ax in defn.get("axes", {}) if ax not in AXES]
        if bad:
            raise ValueError(f"{a.file}: unknown axis {bad[0]!r} (known: {', '.join(AXES)})")
        scenarios = _select(list(defn.get("scenarios", {})), a.scenarios, "scenario")
        axes = {ax: [float(v) for v in defn["axes"][ax]] for ax in _select(list(defn.get("axes", {})), a.axes, "axis")}
        for spec in a.values:
            ax, _, vals = spec.partition("=")
            if ax not in axes:
                raise ValueError(f"--values {spec!r}: {ax!r} is not one of the flown axes ({', '.join(axes)})")
            axes[ax] = [float(v) for v in vals.split(",") if v]
        seeds = [int(s) for s in (a.seeds.split(",") if a.seeds else defn.get("seeds", [1]))]
    except (OSError, ValueError, KeyError) as e:
        print(f"safemav campaign robustness: {e}", file=sys.stderr)
        return 2
    base = Base.load()
    defaults = {ax: AXES[ax].default(base) for ax in axes}
    runs = plan(defn, base, scenarios, axes, seeds)
    a.out = a.out or ROOT / "runs" / f"campaign-robustness-{datetime.now():%Y%m%d-%H%M%S}"
    a.out.mkdir(parents=True, exist_ok=True)
    print(f"robustness campaign: {len(runs)} runs ({len(scenarios)} scenarios x {len(seeds)} seeds x "
          f"{', '.join(f'{k} {len(v)}' for k, v in axes.items())}) -> {a.out}", flush=True)
    from .runs import run_once
    rows, t0, flown = [], time.monotonic(), 0
    for k, r in enumerate(runs, 1):
        out = a.out / r.name
        mf = out / "metrics.json"
        reused = a.resume and mf.exists()
        if reused:
            doc = json.loads(mf.read_text())
        else:
            doc = run_once(r.scenario, r.seed, out, list(a.sets) + list(r.sets), a.record)
            flown += 1
        row = {"scenario": r.scenario, "axis": r.axis, "value": r.value, "seed": r.seed, "sets": list(a.sets) + list(r.sets),
               "run": str(out.relative_to(a.out)), **verdict(defn["scenarios"][r.scenario], doc)}
        rows.append(row)
        left = sum(1 for rr in runs[k:] if not (a.resume and (a.out / rr.name / "metrics.json").exists()))
        eta = (time.monotonic() - t0) / flown * left if flown else 0.0
        v = row["value_metric"]
        print(f"[{k}/{len(runs)}] {r.name}: {row['metric']} {'—' if v is None else f'{v:.4g}'}  "
              f"{'meets' if row['meets_figure'] else 'misses'} its figure, {'stable' if row['stable'] else 'UNSTABLE'}"
              f"{' (reused)' if reused else ''}  | done {k}, failed {sum(not x['stable'] for x in rows)}, "
              f"ETA {eta / 60:.0f} min", flush=True)
        (a.out / "campaign.json").write_text(json.dumps(rows, indent=2))      # as it goes: nothing lost
    md = table(rows, defaults, defn.get("goal", {}), scenarios)
    (a.out / "campaign.md").write_text(md + "\n")
    p = plot(rows, defaults, a.out)
    print(md.split("\n\n| scenario | axis")[0])
    print(f"campaign: {a.out / 'campaign.json'}\ntable:    {a.out / 'campaign.md'}\nplot:     {p}")
    fig, stab = margins(rows, defaults, "meets_figure"), margins(rows, defaults, "stable")
    return 0 if not goal_check(defn.get("goal", {}), fig, stab, scenarios) else 1


if __name__ == "__main__":
    sys.exit(main())
