"""Bridge core: envelope, replay guard, rate limits, command rules, link monitor, throttle."""
import json
import math

import pytest

from safemav.common import params as P
from safemav_bridge import core
from safemav_bridge.params import BridgeParams, CommandParams

KEY = bytes(range(32))
CP = CommandParams()
T0 = 1_800_000_000.0


def body(cmd="hold", seq=1, t=T0, args=None, channel="cmd", vehicle="mav1", sender="gcs"):
    return {"vehicle": vehicle, "sender": sender, "channel": channel, "cmd": cmd,
            "args": args or {}, "seq": seq, "t": t}


def flying(**kw):
    d = dict(state="Waypoint", mission_armed=True, state_age_s=0.1, position=(0.0, 0.0, 1.0))
    d.update(kw)
    return core.VehicleView(**d)


def test_envelope_roundtrip_and_tamper_detection():
    wire = core.seal(KEY, body("goto", args={"goal": [1, 2, 3, 0]}))
    assert core.open_envelope(KEY, wire)["args"]["goal"] == [1, 2, 3, 0]
    outer = json.loads(wire)
    outer["body"] = outer["body"].replace('"goal":[1,2,3,0]', '"goal":[9,2,3,0]')
    with pytest.raises(core.EnvelopeError, match="bad signature"):
        core.open_envelope(KEY, json.dumps(outer).encode())
    with pytest.raises(core.EnvelopeError, match="bad signature"):
        core.open_envelope(bytes(32), wire)


@pytest.mark.parametrize("wire,reason", [
    (b"", "empty"), (b"\xff\xfe", "not JSON"), (b"[1,2]", "malformed envelope"),
    (b'{"v":2,"body":"{}","mac":"00"}', "version"), (b"x" * 5000, "too large"),
])
def test_malformed_envelopes_are_rejected_with_reason(wire, reason):
    with pytest.raises(core.EnvelopeError, match=reason):
        core.open_envelope(KEY, wire)


def test_body_fields_are_type_checked_after_mac():
    b = body()
    b["seq"] = "1"
    text = json.dumps(b)
    wire = json.dumps({"v": 1, "body": text, "mac": core._mac(KEY, text)}).encode()
    with pytest.raises(core.EnvelopeError, match="seq"):
        core.open_envelope(KEY, wire)


def test_replay_guard_sequence_and_window():
    g = core.ReplayGuard(10.0)
    g.check(body(seq=5), T0)
    with pytest.raises(core.EnvelopeError, match="replayed"):
        g.check(body(seq=5), T0)
    with pytest.raises(core.EnvelopeError, match="replayed"):
        g.check(body(seq=4), T0)
    g.check(body(seq=6), T0)
    g.check(body(seq=1, channel="hb"), T0)           # independent space per channel
    with pytest.raises(core.EnvelopeError, match="stale"):
        g.check(body(seq=7, t=T0 - 11), T0)
    with pytest.raises(core.EnvelopeError, match="future"):
        g.check(body(seq=8, t=T0 + 11), T0)


def test_gate_accepts_valid_and_rejects_replay_even_if_first_was_refused_by_a_rule():
    gate = core.CommandGate(KEY, "mav1", CP)
    ground = core.VehicleView(state="Idle", mission_armed=True, state_age_s=0.1, position=(0, 0, 0))
    w = core.seal(KEY, body("goto", seq=10, args={"goal": [1, 1, 1, 0]}))
    d = gate.process(w, "goto", T0, 0.0, ground)
    assert not d.accepted and "not flying" in d.reason
    d = gate.process(w, "goto", T0, 1.0, flying())     # same bytes later, now it would pass the rules
    assert not d.accepted and "replayed" in d.reason
    d = gate.process(core.seal(KEY, body("goto", seq=11, args={"goal": [1, 1, 1, 0]})), "goto", T0, 2.0, flying())
    assert d.accepted and d.service == "mission" and d.request == {"mode": "goto", "goal": [1.0, 1.0, 1.0, 0.0]}


def test_gate_binds_command_to_key_vehicle_and_channel():
    gate = core.CommandGate(KEY, "mav1", CP)
    assert "sent on key" in gate.process(core.seal(KEY, body("abort", seq=1)), "hold", T0, 0, flying()).reason
    assert "vehicle" in gate.process(core.seal(KEY, body("abort", seq=2, vehicle="mav2")), "abort", T0, 0,
                                     flying()).reason
    assert "channel" in gate.process(core.seal(KEY, body("abort", seq=3, channel="hb")), "abort", T0, 0,
                                     flying()).reason
    assert gate.process(core.seal(KEY, body("abort", seq=4)), "abort", T0, 0, flying()).accepted


def test_rate_limit_burst_then_refill_and_abort_exempt():
    gate = core.CommandGate(KEY, "mav1", CommandParams(rate_per_s=1.0, burst=2))
    v = flying()
    res = [gate.process(core.seal(KEY, body("hold", seq=i)), "hold", T0, 0.0, v) for i in range(1, 5)]
    assert [r.accepted for r in res] == [True, True, False, False]
    assert "rate limit" in res[2].reason
    assert gate.process(core.seal(KEY, body("abort", seq=5)), "abort", T0, 0.0, v).accepted
    assert gate.process(core.seal(KEY, body("hold", seq=6)), "hold", T0, 1.01, v).accepted
    assert gate.rejected == {"rate": 2}


@pytest.mark.parametrize("cmd,view,args,ok,reason", [
    ("arm", core.VehicleView(state="Idle", mission_armed=False, state_age_s=0), {}, True, "ok"),
    ("arm", flying(), {}, False, "flying"),
    ("arm", core.VehicleView(state="Idle", mission_armed=True, state_age_s=0), {}, False, "already armed"),
    ("arm", core.VehicleView(), {}, False, "unknown"),
    ("arm", core.VehicleView(state="Idle", mission_armed=False, state_age_s=5), {}, False, "stale"),
    ("disarm", flying(), {}, False, "while flying"),
    ("disarm", core.VehicleView(state="Landed", mission_armed=True, state_age_s=0), {}, True, "ok"),
    ("start", core.VehicleView(state="Idle", mission_armed=False, state_age_s=0), {}, True, "ok"),
    ("start", core.VehicleView(state="Arming", mission_armed=False, state_age_s=0), {}, False, "already running"),
    ("start", flying(), {}, False, "already running"),
    ("resume", flying(state="Hold"), {}, True, "ok"),
    ("resume", flying(), {}, False, "not holding"),
    ("hold", core.VehicleView(state="Arming", mission_armed=True, state_age_s=0), {}, False, "not flying"),
    ("land", core.VehicleView(state="Landed", mission_armed=True, state_age_s=0), {}, False, "not flying"),
    ("hold", flying(), {}, True, "ok"),
    ("goto", flying(mission_armed=False), {"goal": [1, 1, 1, 0]}, False, "disarmed"),
    ("goto", core.VehicleView(state="Landed", mission_armed=True, state_age_s=0), {"goal": [1, 1, 1, 0]}, False,
     "not flying"),
    ("goto", flying(), {"goal": [11, 0, 1, 0]}, False, "outside geofence (x = 11"),
    ("goto", flying(), {"goal": [0, 0, -0.5, 0]}, False, "outside geofence (z"),
    ("goto", flying(), {"goal": [0, 0, float("nan"), 0]}, False, "not finite"),
    ("goto", flying(), {"goal": [0, 0, 1]}, False, "goal must be"),
    ("goto", flying(), {"goal": [0, 0, True, 0]}, False, "goal must be"),
    ("goto", flying(position=None), {"goal": [0, 0, 1, 0]}, False, "no position"),
    ("goto", flying(position=(-9.0, -9.0, 1.0)), {"goal": [9, 9, 1, 0]}, False, "m away"),
    ("goto", flying(state="Abort"), {"goal": [0, 0, 1, 0]}, False, "aborted"),
    ("abort", core.VehicleView(), {}, True, "ok"),
    ("selfdestruct", flying(), {}, False, "unknown command"),
])
def test_mode_rules(cmd, view, args, ok, reason):
    got_ok, got_reason, req = core.check_rules(cmd, args, view, CP)
    assert got_ok is ok and reason in got_reason
    if ok and cmd in ("arm", "disarm"):
        assert req == {"arm": cmd == "arm", "force": False}


def test_fcu_armed_overrides_mission_armed():
    v = core.VehicleView(state="Idle", mission_armed=False, fcu_armed=True, state_age_s=0)
    assert core.check_rules("arm", {}, v, CP)[1] == "arm refused: already armed"


def test_setpoint_speed_limit_between_successive_gotos():
    ok, reason, _ = core.check_rules("goto", {"goal": [5, 0, 1, 0]}, flying(), CP, last_goal=(0, 0, 1, 0),
                                     dt_since_last_goal_s=1.0)
    assert not ok and "5.0 m/s" in reason
    ok, _, req = core.check_rules("goto", {"goal": [5, 0, 1, 7.0]}, flying(), CP, last_goal=(0, 0, 1, 0),
                                  dt_since_last_goal_s=2.0)
    assert ok and -math.pi <= req["goal"][3] <= math.pi and req["goal"][3] == pytest.approx(7.0 - 2 * math.pi)


def test_link_monitor_policy_only_after_timeout_and_only_while_flying():
    m = core.LinkMonitor(3.0, "land", retry_s=1.0)
    assert m.tick(100.0, True) == (None, None)           # never connected: nothing to lose
    assert m.heartbeat(100.0) == "connected"
    assert m.tick(102.9, True) == (None, None)
    assert m.tick(103.1, False) == ("lost", None)        # on the ground: pending, no action
    assert m.tick(103.5, True) == (None, "land")         # takes off while lost → action
    assert m.tick(104.0, True) == (None, None)           # retry only after retry_s
    assert m.tick(104.6, True) == (None, "land")
    m.delivered()
    assert m.tick(110.0, True) == (None, None)
    assert m.heartbeat(111.0) == "regained" and m.state == "ok" and m.losses == 1


def test_link_monitor_continue_policy_never_acts():
    m = core.LinkMonitor(1.0, "continue")
    m.heartbeat(0.0)
    assert m.tick(5.0, True) == ("lost", None) and m.tick(9.0, True) == (None, None)


def test_throttle_limits_average_rate_without_drift():
    th = core.Throttle(20.0)
    passed = sum(th.allow(i / 400.0) for i in range(4000))   # 10 s of 400 Hz
    assert 199 <= passed <= 201
    assert not core.Throttle(0.0).allow(0.0)


def test_keys_follow_ros2dds_convention():
    assert core.key("mav1", "/mission/state") == "mav1/mission/state"
    assert core.key("", "/odometry") == "odometry"
    assert core.topic_of_key("mav1", "mav1/nmpc/stats") == "/nmpc/stats"
    assert core.topic_of_key("mav1", "mav1/cmd/hold") is None
    assert core.topic_of_key("mav1", "mav2/odometry") is None


def test_params_validation_one_line_errors():
    with pytest.raises(P.ParamError, match="tls/"):
        P.build(BridgeParams, {"zenoh.listen": ("tcp/127.0.0.1:7447", "f.yaml")})
    with pytest.raises(P.ParamError, match="policy"):
        P.build(BridgeParams, {"link.policy": ("explode", "f.yaml")})
    with pytest.raises(P.ParamError, match="geofence_min"):
        P.build(BridgeParams, {"commands.geofence_min": ([0.0, 0.0, 6.0], "f.yaml")})
    with pytest.raises(P.ParamError, match="vehicle_id"):
        P.build(BridgeParams, {"vehicle_id": ("mav 1/**", "f.yaml")})
    p = P.load(BridgeParams, ["params/bridge.yaml"], "bridge")
    assert p.link.policy in ("continue", "hold", "land") and p.vehicle_id == "mav1"
