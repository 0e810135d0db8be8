"""The robustness campaign (issue 19, item 3): its axes set the plant they name, its margins are the
contiguous ranges around the default, and its goal check reports what the margins do not cover."""
import dataclasses
import math

import numpy as np
import pytest
import yaml

from safemav.common import params as P
from safemav_tools import PARAMS
from safemav_tools import campaign_robustness as C


def _sim_params(sets):
    from safemav.sim.node import SimNodeParams
    return P.load(SimNodeParams, [str(PARAMS / "vehicles" / "hex_bidir.yaml"), str(PARAMS / "sim" / "default.yaml")],
                  "sim", list(sets))


def test_every_axis_value_of_the_campaign_file_sets_the_plant_it_names():
    defn = yaml.safe_load(C.CAMPAIGN_FILE.read_text())
    base = C.Base.load()
    ref = _sim_params([])
    assert base.mass_scale == ref.plant.mass_scale and base.link_delay_s == ref.lockstep_link_delay_s > 0
    for ax, values in defn["axes"].items():
        for v in values:
            p = _sim_params(C.AXES[ax].sets(base, float(v)))
            got = {"mass_pct": (p.plant.mass_scale - 1.0) * 100.0,
                   "thrust_pct": float(np.mean(np.array(p.plant.k_T_scale) / np.array(ref.plant.k_T_scale)) - 1.0) * 100.0,
                   "com_x_cm": p.plant.com_offset_m[0] * 100.0,
                   "latency_ms": (p.lockstep_link_delay_s - ref.lockstep_link_delay_s) * 1000.0,
                   "wind_mps": p.plant.wind.steady_mps[0]}[ax]
            assert got == pytest.approx(v, abs=1e-4), (ax, v)
            # nothing else of the plant moves with the axis
            for f in ("mass_scale", "k_T_scale", "com_offset_m", "k_M_scale", "inertia_products_kgm2"):
                touched = {"mass_pct": "mass_scale", "thrust_pct": "k_T_scale", "com_x_cm": "com_offset_m"}.get(ax)
                if f != touched:
                    assert getattr(p.plant, f) == getattr(ref.plant, f), (ax, f)
            # the delay lockstep adds lands in the motors' dead time, inside its bound
            mo = p.plant.motors
            dataclasses.replace(mo, command_delay_s=mo.command_delay_s + p.lockstep_link_delay_s)
    # each axis's default is the vehicle file's plant
    assert C.AXES["mass_pct"].default(base) == pytest.approx(4.0)
    assert C.AXES["com_x_cm"].default(base) == pytest.approx(ref.plant.com_offset_m[0] * 100)


def test_the_plan_flies_the_default_plant_once_per_scenario_and_seed():
    base = C.Base.load()
    runs = C.plan({}, base, ["hover", "step"], {"mass_pct": [-10, 4, 10], "latency_ms": [0, 20]}, [1, 2])
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    assert sum(r.axis == "default" for r in runs) == 4
    # the axis value that is the default plant is the default run, not a second flight
    assert not any(r.axis == "mass_pct" and r.value == 4 for r in runs)
    assert not any(r.axis == "latency_ms" and r.value == 0 for r in runs)
    assert len(runs) == 2 * 2 * (1 + 2 + 1)


def _row(sc, ax, v, meets, stable, seed=1):
    return {"scenario": sc, "axis": ax, "value": v, "seed": seed, "meets_figure": meets, "stable": stable,
            "metric": "hover_rmse_m", "value_metric": 0.01 if meets else 0.05, "figure_failed": [],
            "unstable_because": []}


def test_margins_are_the_contiguous_range_around_the_default():
    d = {"mass_pct": 4.0, "latency_ms": 0.0}
    rows = [_row("hover", "default", math.nan, True, True),
            _row("hover", "mass_pct", -20, False, True), _row("hover", "mass_pct", -10, True, True),
            _row("hover", "mass_pct", 10, True, True), _row("hover", "mass_pct", 20, False, False),
            # a point further out that passes again does not widen the margin
            _row("hover", "latency_ms", 10, True, True), _row("hover", "latency_ms", 20, False, True),
            _row("hover", "latency_ms", 40, True, True),
            # a second seed that fails at 10 ms narrows it
            _row("hover", "latency_ms", 10, False, True, seed=2)]
    fig = C.margins(rows, d, "meets_figure")
    stab = C.margins(rows, d, "stable")
    assert fig[("hover", "mass_pct")] == (-10, 10, False, False)
    assert stab[("hover", "mass_pct")] == (-20, 10, True, False)
    assert fig[("hover", "latency_ms")] == (0.0, 0.0, True, False)
    assert stab[("hover", "latency_ms")] == (0.0, 40, True, True)
    goal = {"stable": {"mass_pct": [-20, 20]}, "figure": {"mass_pct": [-10, 10], "latency_ms": [0, 20]}}
    missed = C.goal_check(goal, fig, stab, ["hover"])
    assert len(missed) == 2 and any("stable over mass_pct" in m for m in missed) \
        and any("figure over latency_ms" in m for m in missed)
    assert C.goal_check({"figure": {"mass_pct": [-10, 10]}}, fig, stab, ["hover"]) == []
    # a default that fails has no margin at all
    bad = [dict(r, meets_figure=False) if r["axis"] == "default" else r for r in rows]
    assert C.margins(bad, d, "meets_figure")[("hover", "mass_pct")] is None


def test_a_crash_or_a_missing_run_is_not_stable_and_a_bound_decides_the_figure():
    rule = {"metric": "hover_rmse_m", "stable": {"position_max_err_m": 0.5}}
    good = {"completed": True, "metrics": {"took_off": True, "hover_rmse_m": 0.004, "position_max_err_m": 0.02,
                                           "passed": True, "require_failed": [], "events": []}}
    v = C.verdict(rule, good)
    assert v["stable"] and v["meets_figure"] and v["value_metric"] == 0.004
    assert v["motor_declarations"] == 0
    alarm = {"completed": True, "metrics": dict(good["metrics"], events=[
        "1.54s fault: armed: motor health estimation running",
        "2.67s fault: motor 6 failed: isolated (EKF choice 3, onset 55 ms ago, gain 530)",
        "2.67s nmpc: motor 6 failed: NMPC stage stabilise"])}
    assert C.verdict(rule, alarm)["motor_declarations"] == 1 and C.verdict(rule, alarm)["meets_figure"]
    strict = dict(rule, max_declarations=0)       # a healthy scenario: the declaration is a false alarm
    v = C.verdict(strict, alarm)
    assert v["stable"] and not v["meets_figure"] and "no false alarm" in v["figure_failed"][-1]
    crash = {"completed": True, "metrics": dict(good["metrics"], events=["12.00s sim: vehicle crashed"])}
    assert not C.verdict(rule, crash)["stable"] and not C.verdict(rule, crash)["meets_figure"]
    wide = {"completed": True, "metrics": dict(good["metrics"], position_max_err_m=0.9, passed=False,
                                               require_failed=["hover_rmse_m = 0.3 (required 0.02)"])}
    v = C.verdict(rule, wide)
    assert not v["stable"] and v["unstable_because"] and not v["meets_figure"]
    missed = {"completed": True, "metrics": dict(good["metrics"], passed=False, require_failed=["x"])}
    assert C.verdict(rule, missed)["stable"] and not C.verdict(rule, missed)["meets_figure"]
    assert not C.verdict(rule, {"completed": False, "metrics": {}})["stable"]


def test_the_table_and_the_plot_are_written(tmp_path):
    d = {"mass_pct": 4.0}
    rows = [_row("hover", "default", math.nan, True, True), _row("hover", "mass_pct", -10, True, True),
            _row("hover", "mass_pct", 20, False, False)]
    md = C.table(rows, d, {"stable": {"mass_pct": [-20, 20]}}, ["hover"])
    assert "figure -10 … 4 %" in md.replace("≤", "").replace("≥", "") and "not met" in md
    p = C.plot(rows, d, tmp_path)
    assert p.exists() and p.stat().st_size > 1000


def test_unknown_names_are_usage_errors(capsys):
    assert C.main(["robustness", "--axes", "gravity"]) == 2
    assert "unknown axis 'gravity'" in capsys.readouterr().err
    assert C.main(["robustness", "--axes", "mass_pct", "--values", "wind_mps=1"]) == 2
