"""MAVLink core: frames, thrust models (eq 2.8/2.9, Fig 3.4), PX4 modes, URL, state machines."""
import math

import numpy as np
import pytest

from safemav.common import params as P
from safemav.common import quat as Q
from safemav.common.vehicle import Propulsion, Vehicle
from safemav.mavlink import core as C


def wxyz(q_xyzw):
    return [q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]]


# ----------------------------------------------------------------------------- frames

def test_px4_attitude_maps_to_enu_flu_euler():
    # PX4: roll 0.3 (right wing down), pitch 0.2 (nose up), yaw 0.5 (clockwise from north)
    q_nf = Q.from_euler(0.3, 0.2, 0.5)
    q_wb = C.q_enu_flu_from_px4(wxyz(q_nf))
    roll, pitch, yaw = Q.to_euler(q_wb)
    # FLU: same roll, pitch sign flips (y points left), ENU yaw is counter-clockwise from east
    assert roll == pytest.approx(0.3, abs=1e-9)
    assert pitch == pytest.approx(-0.2, abs=1e-9)
    assert yaw == pytest.approx(math.pi / 2 - 0.5, abs=1e-9)


def test_attitude_conversion_agrees_with_vector_conversions():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q_nf = Q.normalize(rng.normal(size=4))
        q_wb = C.q_enu_flu_from_px4(wxyz(q_nf))
        v_frd = rng.normal(size=3)
        # rotate a body vector to the world in PX4 frames, then convert; must equal ours
        expect = C.ned_to_enu(Q.rotate(q_nf, v_frd))
        got = Q.rotate(q_wb, C.frd_to_flu(v_frd))
        assert np.allclose(expect, got, atol=1e-12)
        back = C.px4_q_from_enu_flu(q_wb)
        assert min(np.linalg.norm(np.array(back) - wxyz(q_nf)), np.linalg.norm(np.array(back) + wxyz(q_nf))) < 1e-12


def test_nose_north_level_is_yaw_90_in_enu():
    q = C.q_enu_flu_from_px4([1.0, 0.0, 0.0, 0.0])
    assert np.allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)])


def test_bad_quaternion_is_rejected():
    with pytest.raises(ValueError):
        C.q_enu_flu_from_px4([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        C.q_enu_flu_from_px4([math.nan, 0.0, 0.0, 1.0])


def test_imu_signs():
    acc, gyro = C.imu_from_highres([0.0, 0.0, -9.81], [0.1, 0.2, 0.3])
    assert np.allclose(acc, [0, 0, 9.81]) and np.allclose(gyro, [0.1, -0.2, -0.3])
    with pytest.raises(ValueError):
        C.imu_from_highres([0.0, math.inf, 0.0], [0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------- thrust models

def test_collective_thrust_round_trips_through_motor_model():
    v = Vehicle()
    for volt in (13.5, 15.2, 16.6):
        T = v.hover_thrust_n
        c, sat = C.collective_thrust_command(T, volt, v)
        assert 0.0 < c < 1.0 and not sat
        assert 6 * float(v.propulsion.thrust_from_command(c, volt)) == pytest.approx(T, rel=1e-9)


def test_hover_command_falls_with_battery_voltage_fig_3_4():
    v = Vehicle()
    volts = np.linspace(13.2, 16.8, 10)
    cs = [C.collective_thrust_command(v.hover_thrust_n, x, v)[0] for x in volts]
    assert all(b < a for a, b in zip(cs, cs[1:]))


def test_collective_thrust_saturates_and_clamps():
    v = Vehicle()
    c, sat = C.collective_thrust_command(500.0, 15.0, v)
    assert c == 1.0 and sat
    c, sat = C.collective_thrust_command(-3.0, 15.0, v)
    assert c == 0.0 and sat
    assert C.collective_thrust_command(0.0, 15.0, v) == (0.0, False)
    with pytest.raises(ValueError):
        C.collective_thrust_command(math.nan, 15.0, v)


def test_motor_controls_mapping_reversal_and_coefficients():
    prop = Propulsion()
    f = np.array([3.0, 2.0, -2.0, 3.5, 1.0, 0.0])
    mapping = [2, 1, 5, 3, 0, 4]
    out = C.motor_controls(f, 15.0, prop, mapping)
    assert len(out.controls) == 8 and out.controls[6] == out.controls[7] == 0.0
    for i, k in enumerate(mapping):
        assert out.controls[k] == pytest.approx(out.commands[i])
    assert out.commands[2] < 0 and all(out.commands[[0, 1, 3, 4]] > 0) and out.commands[5] == 0
    # reversed rotation uses k_T_neg (< k_T_pos): same |f| needs a larger |c|
    assert abs(out.commands[2]) > out.commands[1]
    back = prop.thrust_from_command(out.commands, 15.0)
    assert np.allclose(back, f, atol=1e-9)
    assert not out.saturated.any()


def test_motor_controls_voltage_compensation_and_saturation():
    prop = Propulsion()
    f = np.full(6, 3.0)
    lo = C.motor_controls(f, 13.5, prop, range(6)).commands
    hi = C.motor_controls(f, 16.5, prop, range(6)).commands
    assert np.all(lo > hi)
    sat = C.motor_controls([50.0, 0, 0, 0, 0, 0], 15.0, prop, range(6))
    assert sat.commands[0] == 1.0 and sat.saturated[0] and not sat.saturated[1:].any()


def test_unidirectional_propulsion_blocks_negative_thrust():
    prop = Propulsion(bidirectional=False)
    out = C.motor_controls([-1.0, 1, 1, 1, 1, 1], 15.0, prop, range(6))
    assert out.commands[0] == 0.0 and out.reverse_blocked[0] and out.saturated[0]


def test_motor_controls_rejects_bad_input():
    with pytest.raises(ValueError):
        C.motor_controls([1.0] * 5, 15.0, Propulsion(), range(6))
    with pytest.raises(ValueError):
        C.motor_controls([1.0, math.nan, 1, 1, 1, 1], 15.0, Propulsion(), range(6))


# ----------------------------------------------------------------------------- PX4 modes, URL, params

def test_px4_modes():
    assert C.px4_mode_name(C.px4_custom_mode(C.PX4_MAIN_OFFBOARD)) == "OFFBOARD"
    assert C.px4_mode_name(C.px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert C.px4_mode_name(C.px4_custom_mode(4, 6)) == "AUTO.LAND"
    assert C.px4_mode_name(196608) == "POSCTL"
    assert C.px4_mode_name(77 << 16).startswith("UNKNOWN")
    assert C.is_armed(129) and not C.is_armed(1)


@pytest.mark.parametrize("url,expect", [
    ("serial:/dev/ttyACM0:921600", ("serial", "/dev/ttyACM0", 921600)),
    ("udpin:0.0.0.0:14540", ("udpin", "udpin:0.0.0.0:14540", None)),
    ("udpout:127.0.0.1:14580", ("udpout", "udpout:127.0.0.1:14580", None)),
    ("tcp:localhost:5760", ("tcp", "tcp:localhost:5760", None)),
])
def test_parse_url(url, expect):
    assert C.parse_url(url) == expect


@pytest.mark.parametrize("url", ["", "/dev/ttyACM0", "serial:/dev/ttyACM0", "udp:1.2.3.4:5", "udpin:0.0.0.0:0",
                                 "udpin::14540", "udpout:host:99999", "serial:/dev/x:fast"])
def test_parse_url_rejects(url):
    with pytest.raises(ValueError):
        C.parse_url(url)


def test_params_validate_url_and_mapping():
    with pytest.raises(P.ParamError) as e:
        P.build(C.MavlinkParams, {"url": ("bogus:1", "f.yaml")})
    assert "url" in str(e.value) and "f.yaml" in str(e.value)
    with pytest.raises(P.ParamError):
        P.build(C.MavlinkParams, {"motor_to_output": ([0, 0, 1, 2, 3, 4], "f.yaml")})
    with pytest.raises(P.ParamError):
        P.build(C.MavlinkParams, {"stream_rate_hz": (5.0, "f.yaml")})   # PX4 needs > 2 Hz, we promise 20
    p = P.build(C.MavlinkParams, {})
    assert p.output_mode == "attitude" and p.vehicle.mass_kg == pytest.approx(1.871)


# ----------------------------------------------------------------------------- battery

def test_battery_voltage_from_cells():
    assert C.battery_voltage([3800, 3810, 3790, 3800] + [C.UINT16_MAX] * 6) == pytest.approx(15.2)
    assert C.battery_voltage([15200] + [C.UINT16_MAX] * 9) == pytest.approx(15.2)
    assert C.battery_voltage([C.UINT16_MAX] * 10, [0, 0, 0, 0]) is None
    assert C.battery_voltage([3800] * 10, [3800, 0, 0, 0]) == pytest.approx(41.8)


def test_voltage_filter():
    f = C.VoltageFilter(tau_s=1.0, v_min=6, v_max=30, timeout_s=5.0, nominal_v=15.0)
    assert f.get(0.0) == (15.0, False)
    assert not f.update(None, 0.0) and not f.update(math.nan, 0.0) and not f.update(55.0, 0.0)
    assert f.update(16.0, 0.0) and f.get(0.0) == (16.0, True)
    f.update(14.0, 1.0)   # one time constant: 63 % of the step
    assert f.get(1.0)[0] == pytest.approx(16.0 - 2.0 * (1 - math.exp(-1)))
    assert f.get(7.0) == (15.0, False)   # timed out → nominal


# ----------------------------------------------------------------------------- state machines

def test_link_monitor():
    m = C.LinkMonitor(1.0)
    assert m.state == "waiting" and m.poll(10.0) is None
    assert m.on_heartbeat(10.0) == "waiting->connected" and m.connected
    assert m.on_heartbeat(10.5) is None and m.poll(11.4) is None
    assert m.poll(11.6) == "connected->lost" and not m.connected and m.losses == 1
    assert m.poll(12.0) is None
    assert m.on_heartbeat(13.0) == "lost->connected"


def test_command_tracker_retries_then_times_out():
    t = C.CommandTracker(timeout_s=0.5, retries=2)
    pc = t.start(400, [1.0], 0.0)
    assert pc is not None and t.start(400, [1.0], 0.1) is None      # busy
    assert t.poll(0.4) == []
    (a, p1), = t.poll(0.5)
    assert a == "resend" and p1.attempts == 2 and p1.confirmation == 1
    (a, _), = t.poll(1.0)
    assert a == "resend"
    (a, p3), = t.poll(1.5)
    assert a == "timeout" and p3.attempts == 3 and 400 not in t.pending


def test_command_tracker_acks():
    t = C.CommandTracker(timeout_s=0.5, retries=1)
    t.start(176, [1, 6, 0], 0.0)
    assert t.on_ack(400, 0, 0.1) == (None, False, False)                  # not pending
    pc, done, ok = t.on_ack(176, C.MAV_RESULT_IN_PROGRESS, 0.4)
    assert not done and t.poll(0.8) == []                                 # deadline extended
    pc, done, ok = t.on_ack(176, C.MAV_RESULT_ACCEPTED, 0.85)
    assert done and ok and not t.pending
    t.start(400, [1], 1.0)
    pc, done, ok = t.on_ack(400, 2, 1.1)                                  # DENIED
    assert done and not ok


def test_setpoint_gate():
    g = C.SetpointGate(max_age_s=0.25, max_future_s=0.05)
    assert g.keepalive(0.0) == (None, None)
    assert g.offer("old", 9.0, 10.0) == "stale"
    assert g.offer("future", 10.2, 10.0) == "future"
    assert g.offer("nan", math.nan, 10.0) == "stale"
    assert g.offer("a", 10.0, 10.01) == "send"
    assert g.offer("older", 9.99, 10.02) == "out_of_order"
    assert g.fresh(10.2) and g.keepalive(10.2) == ("a", None)
    assert not g.fresh(10.3)
    assert g.keepalive(10.3) == (None, "stopped")
    assert g.keepalive(10.4) == (None, None)          # reported once
    assert g.offer("b", 10.4, 10.41) == "send" and g.streaming


def test_rate_estimator():
    r = C.RateEstimator()
    for k in range(200):
        r.update(k * 0.0025)
    assert r.rate_hz == pytest.approx(400.0)
    r.update(100.0)   # gap: restart
    assert r.rate_hz == 0.0


def test_px4_hexa_x_order_matches_geometry_and_spin():
    # PX4 Hexa-X (airframe reference): motor n at this angle clockwise from the nose (FRD), spin
    px4_angle_cw = {1: 90, 2: 270, 3: 330, 4: 150, 5: 30, 6: 210}
    px4_cw = {1: True, 2: False, 3: True, 4: False, 5: False, 6: True}
    from safemav.common.vehicle import motor_angles_rad, spin_signs
    for i, (a, s) in enumerate(zip(np.degrees(motor_angles_rad()), spin_signs())):
        n = C.PX4_HEXA_X_ORDER[i] + 1
        assert (a + px4_angle_cw[n]) % 360 == pytest.approx(0.0)      # CCW a == CW -a: same place
        # +Mz (reaction torque CCW seen from above) comes from a propeller spinning CW
        assert px4_cw[n] == (s > 0)


def test_stream_ids_are_pymavlinks():
    import os
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    for name, msg_id in C.STREAM_IDS.items():
        assert getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}") == msg_id, name


def test_stream_requests_parse_and_go_one_after_the_other():
    reqs = C.parse_stream_requests("odometry:off, HIGHRES_IMU:400 SYS_STATUS:default ALTITUDE")
    assert reqs == [("ODOMETRY", 331, -1.0), ("HIGHRES_IMU", 105, 2500.0), ("SYS_STATUS", 1, 0.0),
                    ("ALTITUDE", 141, -1.0)]
    for bad in ("NOPE:off", "HIGHRES_IMU:fast", "HIGHRES_IMU:0", "HIGHRES_IMU:5000"):
        with pytest.raises(ValueError, match=bad.split(":")[0].upper() if bad.startswith("NOPE") else "rate"):
            C.parse_stream_requests(bad)
    s = C.StreamRequests(reqs)
    assert s.next()[0] == "ODOMETRY"
    assert s.done(True, "ACCEPTED") == ("ODOMETRY", True, "ACCEPTED")
    assert s.done(False, "DENIED") == ("HIGHRES_IMU", False, "DENIED")
    assert s.summary == "1/4 accepted, 2 to ask"
    s.done(True, ""), s.done(True, "")
    assert s.next() is None and s.done(True, "") is None and s.summary == "3/4 accepted"
    s.reset()
    assert s.next()[0] == "ODOMETRY" and s.summary == "0/4 accepted, 4 to ask"


def test_bad_stream_requests_are_a_parameter_error():
    with pytest.raises(ValueError, match="stream_requests"):
        C.MavlinkParams(stream_requests="ODOMETRY:often").validate()


# ---------------------------------------------------------------- the thrust command model (Fig 3.4), the link's
@pytest.mark.parametrize("mode", ["propulsion", "linear_hover"])
def test_thrust_command_model_inverse_and_voltage_trend(mode):
    from safemav.common.vehicle import G
    veh, model = Vehicle(), C.ThrustCommandModel(mode=mode)
    V = np.linspace(13.4, 16.6, 7)
    for T in (5.0, 12.0, 18.35, 30.0):
        for v in V:
            c, sat = C.collective_thrust_command(T, v, veh, model)
            assert 0.0 < c < 1.0 and not sat
            assert C.collective_thrust_from_command(c, v, veh, model) == pytest.approx(T, rel=1e-9)
    hov = [C.collective_thrust_command(veh.mass_kg * G, v, veh, model)[0] for v in V]
    assert np.all(np.diff(hov) < 0)          # Fig 3.4: higher voltage, lower hover command
    assert C.collective_thrust_command(1e6, 15.0, veh, model) == (1.0, True)
    assert C.collective_thrust_command(-1.0, 15.0, veh, model) == (0.0, True)


def test_linear_hover_line_defaults_match_the_propulsion_model():
    """The default hover line (hover_a, hover_b) is the propulsion model's Fig 3.4 line, and the fit finds it."""
    from safemav.common.vehicle import G
    veh, d = Vehicle(), C.ThrustCommandModel()
    V = np.linspace(13.2, 16.8, 19)
    c = [C.collective_thrust_command(veh.mass_kg * G, v, veh)[0] for v in V]
    a, b, rmse = C.fit_hover_line(V, c)
    assert rmse < 0.006
    line = C.ThrustCommandModel(mode="linear_hover")
    assert np.allclose([C.collective_thrust_command(veh.mass_kg * G, v, veh, line)[0] for v in V], c, atol=0.01)
    assert a == pytest.approx(d.hover_a, abs=0.01) and b == pytest.approx(d.hover_b, abs=1e-3)

