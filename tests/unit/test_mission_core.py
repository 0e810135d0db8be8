"""Mission state machine and reference trajectories (pure core)."""
import math

import numpy as np
import pytest

from safemav.common import params as P
from safemav.mission.core import (ARMING, HOLD, IDLE, LAND, LANDED, TAKEOFF, WAYPOINT, Mission, MissionParams,
                                  VehicleView)
from safemav.mission.trajectory import Segment


def fly(p: MissionParams, t_end=60.0, dt=0.05, on_state=None):
    """Run the mission against a vehicle that tracks the reference perfectly (ground at z = 0)."""
    m = Mission(p)
    v = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False)
    states, t = [], 0.0
    for k in range(int(t_end / dt)):
        t = k * dt
        out = m.update(t, v)
        if out.request_arm is True:
            v.armed = v.offboard = True
        if out.request_arm is False:
            v.armed = v.offboard = False
        if out.reference is not None and v.armed:
            r = out.reference.r[0].copy()
            r[2] = max(r[2], 0.0)
            v.v_WB = (r - v.r_WB) / dt
            v.r_WB, v.yaw = r, out.reference.yaw[0]
        if out.changed:
            states.append((round(t, 2), out.state))
        if on_state:
            on_state(t, m, out, v)
    return m, states


def test_showcase_mission_visits_every_state_and_lands():
    p = P.build(MissionParams, {})
    m, states = fly(p, t_end=80)
    seq = [s for _, s in states]
    assert seq[:5] == [ARMING, TAKEOFF, WAYPOINT, LAND, LANDED]
    assert m.wp_index == 4


def test_reference_passes_through_every_waypoint():
    p = P.build(MissionParams, {})
    seen = []

    def check(t, m, out, v):
        if out.state == WAYPOINT:
            seen.append(out.reference.r[0].copy())
    fly(p, t_end=60, on_state=check)
    seen = np.array(seen)
    for wp in p.waypoint_list():
        assert np.min(np.linalg.norm(seen - np.array(wp[:3]), axis=1)) < 0.05


def test_trapezoid_respects_speed_and_acceleration_limits():
    seg = Segment(0.0, [0, 0, 1], [3, 4, 1], 0.0, math.pi / 2, v_max=1.0, a_max=0.5, yaw_rate=0.3)
    ts = np.arange(0, seg.duration + 1, 0.01)
    P_ = np.array([seg.sample(t)[0] for t in ts])
    V = np.array([seg.sample(t)[1] for t in ts])
    assert np.allclose(P_[-1], [3, 4, 1])
    assert np.max(np.linalg.norm(V, axis=1)) <= 1.0 + 1e-9
    acc = np.linalg.norm(np.diff(V, axis=0), axis=1) / 0.01
    assert acc.max() <= 0.5 + 1e-6
    # the finite-difference of position matches the reported velocity
    assert np.allclose(np.diff(P_, axis=0) / 0.01, V[:-1], atol=0.01)


def test_commands_follow_mode_rules():
    p = P.build(MissionParams, {"auto_start": (False, "test")})
    m = Mission(p)
    v = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False)
    m.update(0.0, v)
    ok, msg = m.command(0.1, "land")
    assert not ok and "flying" in msg
    ok, _ = m.command(0.2, "start")
    assert ok and m.state == ARMING
    v.armed = v.offboard = True
    m.update(0.3, v)
    assert m.state == TAKEOFF
    ok, msg = m.command(0.4, "goto", np.array([100.0, 0, 2, 0]))
    assert not ok and "geofence" in msg
    ok, _ = m.command(0.5, "hold")
    assert ok and m.state == HOLD
    ok, _ = m.command(0.6, "land")
    assert ok and m.state == LAND
    assert not m.command(0.7, "fly-to-the-moon")[0]


def test_arming_timeout_returns_to_idle():
    p = P.build(MissionParams, {"arm_timeout_s": (2.0, "test")})
    m = Mission(p)
    v = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False)
    for k in range(100):
        m.update(k * 0.05, v)
    assert m.state == IDLE and "timed out" in m.reason


def test_step_mission_jumps_at_the_configured_time():
    p = P.build(MissionParams, {"mission": ("step", "test")})
    jump = []

    def check(t, m, out, v):
        if out.state == WAYPOINT and not jump and np.linalg.norm(out.reference.r[0] - [-1, 0, 1]) < 1e-9:
            jump.append((t, out.reference.yaw[0]))
    fly(p, t_end=30, on_state=check)
    assert jump and abs(abs(jump[0][1]) - math.pi) < 1e-6


def test_waypoints_outside_geofence_are_a_parameter_error():
    with pytest.raises(P.ParamError) as e:
        P.build(MissionParams, {"waypoints": ([0, 0, 2, 0, 50, 0, 2, 0], "mission.yaml")})
    assert "geofence" in str(e.value) and "mission.yaml" in str(e.value)


def test_preflight_refuses_to_arm_with_a_reason_and_starts_once_it_passes():
    p = P.build(MissionParams, {})
    m = Mission(p)
    v = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False, imu_rate_hz=120.0,
                    battery_v=13.1, pos_std_m=0.3, state_age_s=0.01)
    for k in range(60):
        out = m.update(k * 0.05, v)
    assert m.state == IDLE and out.request_arm is None
    assert "IMU rate 120 Hz < 350 Hz" in out.reason and "battery 13.10 V" in out.reason
    assert "estimator not converged" in out.reason
    v.imu_rate_hz, v.battery_v, v.pos_std_m = 400.0, 16.2, 0.01
    out = m.update(3.1, v)
    assert m.state == ARMING and out.request_arm is True
    v2 = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False, connected=False,
                     imu_rate_hz=float("nan"), battery_v=float("nan"), state_age_s=float("inf"))
    from safemav.mission.core import preflight
    why = preflight(p, v2)
    assert any("heartbeat" in w for w in why) and any("battery" in w for w in why) and any("state" in w for w in why)


def test_auto_start_retries_refused_preflight_then_gives_up_and_leaves_it_to_the_operator():
    p = P.build(MissionParams, {"start_timeout_s": (5.0, "test")})
    m = Mission(p)
    v = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=False, offboard=False, connected=False,
                    pos_std_m=0.3, state_age_s=0.01)
    for k in range(40):                         # 2 s without a heartbeat: the auto-start clock has not begun
        out = m.update(k * 0.05, v)
    assert m.state == IDLE and "heartbeat" in out.reason
    v.connected = True
    for k in range(40, 100):                    # connected at t = 2 s; refused (not converged) until t = 5 s
        out = m.update(k * 0.05, v)
    assert m.state == IDLE and "estimator not converged" in out.reason and "retries until t = 8 s" in out.reason
    v.pos_std_m = 0.01                          # converged within the window: it starts by itself
    out = m.update(5.0, v)
    assert m.state == ARMING and out.request_arm is True

    m = Mission(p)
    v.pos_std_m = 0.3
    for k in range(200):                        # never converges: gives up at t = 1 + 5 s
        out = m.update(k * 0.05, v)
    assert m.state == IDLE and out.reason.startswith("auto-start gave up after 5 s") and out.request_arm is None
    v.pos_std_m = 0.01                          # a later pass does not arm by surprise ...
    for k in range(200, 240):
        out = m.update(k * 0.05, v)
    assert m.state == IDLE and out.request_arm is None
    ok, _ = m.command(12.0, "start")            # ... the operator starts it
    assert ok and m.state == ARMING


def test_hold_then_resume_continues_the_mission_where_it_stopped():
    """hold mid-way, a goto elsewhere, then resume: back to the interrupted point, the remaining
    waypoints in order, then the mission ends as planned (lands); resume without a held mission is refused."""
    p = P.build(MissionParams, {})
    log = {"t_hold": None, "p_hold": None, "resumed": None, "after": [], "seq": []}

    def ops(t, m, out, v):
        if not log["seq"] or log["seq"][-1] != m.state:
            log["seq"].append(m.state)
        if out.state == WAYPOINT and m.wp_index == 1 and log["t_hold"] is None:
            ok, _ = m.command(t, "hold")
            assert ok
            log["t_hold"], log["p_hold"] = t, m._ref_now(t)[0].copy()
        elif log["t_hold"] is not None and log["resumed"] is None:
            if abs(t - log["t_hold"] - 3.0) < 1e-6:
                assert m.command(t, "goto", np.array([0.5, 0.5, 2.0, 0.0]))[0]
                assert m.state == HOLD and m.reason == "goto commanded"     # the state says what is going on
            if abs(t - log["t_hold"] - 8.0) < 1e-6:
                ok, msg = m.command(t, "resume")
                assert ok, msg
                log["resumed"] = t
        elif log["resumed"] is not None and out.state == WAYPOINT:
            log["after"].append(out.reference.r[0].copy())
        if not log["seq"] or log["seq"][-1] != m.state:
            log["seq"].append(m.state)
    m, _ = fly(p, t_end=120, on_state=lambda t, m, out, v: ops(round(t, 2), m, out, v))
    assert log["seq"] == [IDLE, ARMING, TAKEOFF, WAYPOINT, HOLD, WAYPOINT, LAND, LANDED], log["seq"]
    after = np.array(log["after"])
    # the transfer goes back to the point where the hold stopped the mission ...
    assert np.min(np.linalg.norm(after - log["p_hold"], axis=1)) < 0.02
    # ... and the waypoints not yet reached are all visited after the resume, in order
    later = p.waypoint_list()[1:]
    hits = [int(np.argmin(np.linalg.norm(after - np.array(wp[:3]), axis=1))) for wp in later]
    assert all(np.min(np.linalg.norm(after - np.array(wp[:3]), axis=1)) < 0.05 for wp in later)
    assert hits == sorted(hits)
    assert m.wp_index == len(p.waypoint_list())


def test_resume_without_a_held_mission_is_refused():
    p = P.build(MissionParams, {"mission": ("hover", "test")})
    out = {}

    def ops(t, m, o, v):
        if o.state == HOLD and "r" not in out:
            out["r"] = m.command(t, "resume")
    fly(p, t_end=20, on_state=ops)
    assert out["r"][0] is False and "nothing to resume" in out["r"][1]
