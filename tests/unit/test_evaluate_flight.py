"""The scenario evaluator: a run whose vehicle never left the ground is a failure with a reason, not a
tracking error of hundreds of metres; tracking counts from the take-off; a scenario's require: rules."""
import numpy as np
import pytest

from safemav_tools import evaluate as E


def _series(z_of_t, t_takeoff=None):
    t = np.arange(0.0, 20.0, 0.01)
    z = z_of_t(t)
    gt = np.zeros((len(t), 11))
    gt[:, 0], gt[:, 3], gt[:, 7] = t, z, 1.0
    ref = gt[::5, :8].copy()
    ref[:, 3] = np.where(t[::5] >= (t_takeoff or 0.0), 2.0, 0.0) if t_takeoff is not None else 0.0
    ref[:, 1] = np.where(t[::5] < (t_takeoff or 0.0), 300.0, 0.0)   # nonsense before the start is not scored
    mission = [(0.0, "Idle", "pre-flight checks failed: no fresh state estimate")]
    if t_takeoff is not None:
        mission += [(t_takeoff - 0.5, "Arming", "start"), (t_takeoff, "TakeOff", "armed in offboard")]
    s = {k: np.zeros((0, 1)) for k in ("health", "nmpc", "alloc", "mpc", "motors", "odom")}
    return dict(s, gt=gt, ref=ref, mission=mission, events=[], fcu=[])


SC = {"_name": "t", "duration_s": 20, "end_state": "Landed"}


def test_a_vehicle_that_never_took_off_fails_without_a_tracking_error():
    m = E.evaluate("generic", _series(lambda t: np.full_like(t, 0.1)), SC, wall_s=20.0)
    assert m["took_off"] is False and m["passed"] is False
    assert "position_rmse_m" not in m


def test_tracking_is_scored_from_the_take_off():
    m = E.evaluate("generic", _series(lambda t: np.where(t >= 5.0, 2.0, 0.1), t_takeoff=5.0), SC, wall_s=20.0)
    assert m["took_off"] is True and m["passed"] is True
    assert m["position_rmse_m"] < 0.05                  # the 300 m "reference" before the take-off is not in it


def test_require_rules_bools_bounds_and_per_axis_lists():
    from safemav_tools.evaluate import _passed
    m = {"took_off": True, "recovered": True, "rmse": 0.04, "ee": [1.0, 4.9, 2.0]}
    assert _passed("x", dict(m), {"require": {"recovered": True, "rmse": 0.05, "ee": [5, 5, 5]}})
    for req in ({"recovered": False}, {"rmse": 0.03}, {"ee": [5, 4, 5]}, {"ee": [5, 5]}, {"missing_metric": 1.0}):
        got = dict(m)
        assert not _passed("x", got, {"require": req}), req
        assert got["require_failed"] and list(req)[0] in got["require_failed"][0]
    assert not _passed("x", {"took_off": False}, {"require": {}})
    assert _passed("x", {"took_off": False}, {"require": {}, "flies": False})
    with pytest.raises(ValueError, match="require.rmse"):
        _passed("x", dict(m), {"require": {"rmse": "small"}})


def test_every_scenario_says_what_passing_means():
    import yaml
    from safemav_tools import ROOT
    files = sorted((ROOT / "params" / "scenarios").glob("*.yaml"))
    assert len(files) > 10
    missing = [f.name for f in files if not (yaml.safe_load(f.read_text()) or {}).get("require")]
    assert missing == [], f"scenarios without require: {missing}"


def _fault_series(z_after_failure):
    """Hover at 2 m, motor 1 fails at 5 s, the landing reference descends from 15 s to 0.1 m at 17 s."""
    t = np.arange(0.0, 20.0, 0.01)
    gt = np.zeros((len(t), 11))
    gt[:, 0], gt[:, 7] = t, 1.0
    gt[:, 3] = np.where(t < 5.0, 2.0, z_after_failure(t))
    ref = np.zeros((len(t), 8))
    ref[:, 0], ref[:, 7] = t, 1.0
    ref[:, 3] = np.clip(2.0 - 0.95 * (t - 15.0), 0.1, 2.0)
    health = np.zeros((len(t), 25))
    health[:, 0] = t
    health[t >= 5.07, 19] = 1.0
    return {"gt": gt, "ref": ref, "health": health}


FAULT_SC = {"fault": {"motor": 1, "at_s": 5.0}}


def test_a_vehicle_that_fell_is_not_recovered_when_the_landing_reference_reaches_it():
    fell = E.fault(_fault_series(lambda t: np.full_like(t, 0.1)), FAULT_SC)
    assert fell["ground_contact_after_failure"] is True
    assert fell["recovered"] is False and fell["recovery_time_s"] is None
    dip = E.fault(_fault_series(lambda t: 2.0 - 0.15 * np.exp(-(t - 5.0))), FAULT_SC)
    assert dip["recovered"] is True and dip["ground_contact_after_failure"] is False
    assert dip["detection_delay_s"] == pytest.approx(0.07, abs=0.011)
    assert dip["altitude_loss_m"] == pytest.approx(0.15, abs=0.01)
