"""px4_dds core: PX4 topic names and time, frames against the MAVLink link's frames layer, motor
reversal onto CA_R_REV per motor, wrench/attitude outputs, the command/ack state machine, rejections."""
import math

import numpy as np
import pytest

from safemav.common.params import ParamError, build
from safemav.common.vehicle import Vehicle
from safemav.mavlink import core as MC
from safemav.px4_dds import core as C
from safemav.px4_dds.params import Px4DdsParams

VEH = Vehicle()
PROP = VEH.propulsion


def rand_q(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


# ------------------------------------------------------------------ topics and time
def test_topic_names_follow_the_client_rule():
    assert C.px4_topic("out", "vehicle_status") == "/fmu/out/vehicle_status"
    assert C.px4_topic("in", "vehicle_command", 0, "") == "/fmu/in/vehicle_command"
    assert C.px4_topic("out", "vehicle_status", 1) == "/fmu/out/vehicle_status_v1"
    assert C.px4_topic("in", "actuator_motors", 0, "/mav1/") == "/mav1/fmu/in/actuator_motors"
    with pytest.raises(ValueError):
        C.px4_topic("sideways", "x")


def test_px4_time_offset_both_directions():
    t = C.Px4Time("fcu_offset", "boot")
    assert t.px4_us(100.0) is None                       # no offset learnt yet: nothing may be stamped
    # PX4 boot clock at 5 s while the graph clock is at 1000 s; transport delays 3, 1, 2 ms
    for k, d in enumerate((0.003, 0.001, 0.002)):
        tp = 5.0 + 0.0025 * k
        s = t.stamp(tp, 995.0 + tp + d, "imu")
    assert s == pytest.approx(995.0 + 5.005 + 0.001, abs=1e-9)   # smallest delay wins
    assert t.px4_us(1000.0) == pytest.approx((1000.0 - 995.001) * 1e6, abs=1)
    synced = C.Px4Time("fcu_offset", "synced")
    assert synced.px4_us(12.5) == 12_500_000
    assert C.s_to_us(-3.0) == 0


def test_monotonic_stream_rejects_repeats_and_takes_reboots():
    s = C.MonotonicStream(reset_s=1.0)
    assert s.offer(0) == "no_timestamp"
    assert s.offer(10_000_000) == "ok"
    assert s.offer(10_000_000) == "out_of_order"
    assert s.offer(9_990_000) == "out_of_order"
    assert s.offer(10_002_500) == "ok"
    assert s.offer(1_000) == "ok" and s.resets == 1       # PX4 rebooted: boot clock back near zero


# ------------------------------------------------------------------ frames: the MAVLink layer's results
def test_attitude_conversions_are_the_mavlink_layers(rng=np.random.default_rng(3)):
    for _ in range(50):
        q_wb = rand_q(rng)
        att = C.attitude_setpoint(q_wb, 10.0, 15.2, VEH)
        assert att.q_d == pytest.approx(MC.px4_q_from_enu_flu(q_wb))
        back = C.attitude_from_px4(att.q_d)                 # round trip through PX4's frames
        assert abs(abs(float(np.dot(back, q_wb))) - 1.0) < 1e-12
        assert np.allclose(back, MC.q_enu_flu_from_px4(att.q_d))


def test_attitude_known_case_and_invalid_quaternions():
    # level, nose north in ENU = yaw +90 deg about z_W: PX4 sees identity in NED/FRD
    q_north = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    assert C.attitude_setpoint(q_north, 0.0, 15.2, VEH).q_d == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-12)
    for bad in ([math.nan, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0], [1, 0, math.inf, 0]):
        with pytest.raises(ValueError):
            C.attitude_from_px4(bad)


def test_imu_from_sensor_combined_frd_to_flu():
    acc, gyro = C.imu_from_sensor_combined([0.1, 0.2, 0.3], [0.0, 0.0, -9.81])
    assert acc == pytest.approx([0.0, 0.0, 9.81]) and gyro == pytest.approx([0.1, -0.2, -0.3])
    a2, g2 = MC.imu_from_highres([0.0, 0.0, -9.81], [0.1, 0.2, 0.3])
    assert np.allclose(acc, a2) and np.allclose(gyro, g2)
    for bad_g, bad_a in (([math.nan, 0, 0], [0, 0, 0]), ([0, 0], [0, 0, 0]), ([0, 0, 0], [0, 0, math.inf])):
        with pytest.raises(ValueError):
            C.imu_from_sensor_combined(bad_g, bad_a)


# ------------------------------------------------------------------ motors: reversal per motor
def test_actuator_motors_order_and_reversal_per_motor():
    order = MC.PX4_HEXA_X_ORDER
    f = np.array([3.0, -2.0, 4.0, -1.0, 2.5, 0.0])
    out = C.actuator_motors(f, 15.2, PROP, order, ca_r_rev=0b111111)
    ref = MC.motor_controls(f, 15.2, PROP, order)
    for i, k in enumerate(order):
        assert out.control[k] == pytest.approx(ref.commands[i])
        assert math.copysign(1.0, out.control[k]) == math.copysign(1.0, f[i]) or f[i] == 0.0
    assert out.reversible_flags == 0b111111
    assert not out.reverse_blocked.any()
    assert all(math.isnan(c) for c in out.control[6:])            # motors 7..12 are not driven
    # back to thrust on PX4's side
    assert C.motor_thrusts_from_actuator(out.control, 15.2, PROP, order) == pytest.approx(f, abs=1e-9)


def test_motor_outside_ca_r_rev_is_clipped_and_counted():
    order = [0, 1, 2, 3, 4, 5]
    f = np.array([-2.0, -2.0, 3.0, 3.0, -1.0, 1.0])
    # only PX4 motors 1 and 5 (bits 0 and 4) reversible
    out = C.actuator_motors(f, 15.2, PROP, order, ca_r_rev=0b010001)
    assert out.control[0] < 0 and out.control[4] < 0           # reversible: kept negative
    assert out.control[1] == 0.0                                # not reversible: clipped
    assert list(out.reverse_blocked) == [False, True, False, False, False, False]
    assert out.control[2] > 0 and out.control[5] > 0
    # a vehicle without bidirectional ESCs blocks every reversal whatever CA_R_REV says
    uni = Vehicle().propulsion.__class__(bidirectional=False)
    out2 = C.actuator_motors(f, 15.2, uni, order, ca_r_rev=0b111111)
    assert list(out2.reverse_blocked) == [True, True, False, False, True, False]
    assert all(out2.control[k] >= 0 for k in range(6))


def test_reversible_mapping_follows_motor_to_output():
    assert list(C.reversible_in_px4(MC.PX4_HEXA_X_ORDER, 0b000100)) == [True, False, False, False, False, False]
    assert list(C.reversible_in_px4(MC.PX4_HEXA_X_ORDER, 0b000001)) == [False, False, False, False, True, False]


def test_actuator_motors_rejects_bad_input():
    for bad in ([1.0] * 5, [1.0, 1.0, math.nan, 1.0, 1.0, 1.0]):
        with pytest.raises(ValueError):
            C.actuator_motors(bad, 15.2, PROP, range(6), 63)


# ------------------------------------------------------------------ wrench and attitude
def test_wrench_setpoint_signs_and_saturation():
    w = C.wrench_setpoint([0.1, 0.2, 0.05], 20.0, 40.0, [1.0, 1.0, 0.5])
    assert w.thrust_xyz == pytest.approx([0.0, 0.0, -0.5])        # FRD: up is -z
    assert w.torque_xyz == pytest.approx([0.1, -0.2, -0.1])       # FLU → FRD: y and z flip
    assert not w.saturated
    s = C.wrench_setpoint([3.0, 0.0, 0.0], 60.0, 40.0, [1.0, 1.0, 0.5])
    assert s.saturated and s.thrust_xyz[2] == -1.0 and s.torque_xyz[0] == 1.0
    with pytest.raises(ValueError):
        C.wrench_setpoint([0.0, math.nan, 0.0], 10.0, 40.0, [1, 1, 1])
    with pytest.raises(ValueError):
        C.wrench_setpoint([0.0, 0.0, 0.0], 10.0, 0.0, [1, 1, 1])
    # default scale: six motors at full command at the voltage, eq 2.8 / 2.9
    assert C.full_thrust_n(15.2, VEH) == pytest.approx(6 * float(PROP.thrust_from_command(1.0, 15.2)))


def test_attitude_thrust_is_the_mavlink_thrust_model():
    hover = VEH.mass_kg * 9.81
    att = C.attitude_setpoint([0, 0, 0, 1], hover, 14.8, VEH)
    c, _ = MC.collective_thrust_command(hover, 14.8, VEH)
    assert att.thrust_body == pytest.approx([0.0, 0.0, -c]) and 0 < c < 1


def test_offboard_flags_one_level_each():
    for mode, key in (("motors", "direct_actuator"), ("wrench", "thrust_and_torque"), ("attitude", "attitude")):
        f = C.offboard_flags(mode)
        assert f[key] and sum(f.values()) == 1
    with pytest.raises(ValueError):
        C.offboard_flags("none")


# ------------------------------------------------------------------ commands and acks
def test_ack_state_machine():
    a = C.CommandAcks(timeout_s=0.5, retries=2, source_system=1, source_component=191)
    pc = a.start(C.VEHICLE_CMD_COMPONENT_ARM_DISARM, C.arm_params(True, False), t=0.0)
    assert pc is not None and a.start(C.VEHICLE_CMD_COMPONENT_ARM_DISARM, [1.0], 0.1) is None   # busy
    # an ack of the same command to a ground station is not ours
    assert a.on_ack(400, C.RESULT_ACCEPTED, 255, 190, 0.1)[0] == "foreign"
    assert a.on_ack(176, C.RESULT_ACCEPTED, 1, 191, 0.1)[0] == "unexpected"
    assert a.on_ack(400, C.RESULT_IN_PROGRESS, 1, 191, 0.4)[0] == "progress"
    assert a.poll(0.8) == []                              # IN_PROGRESS extended the deadline to 0.9
    acts = a.poll(0.95)
    assert acts[0][0] == "resend" and acts[0][1].confirmation == 1
    kind, done_pc, ok = a.on_ack(400, C.RESULT_TEMPORARILY_REJECTED, 1, 191, 1.0)
    assert kind == "done" and not ok and done_pc.attempts == 2
    assert 400 not in a.pending


def test_command_timeout_after_retries_and_fields():
    a = C.CommandAcks(timeout_s=0.5, retries=1, source_system=1, source_component=191)
    a.start(C.VEHICLE_CMD_DO_SET_MODE, C.set_offboard_params(), 0.0)
    assert [x[0] for x in a.poll(0.5)] == ["resend"]
    assert [x[0] for x in a.poll(1.0)] == ["timeout"]
    f = C.vehicle_command_fields(176, C.set_offboard_params(), 300, 1, 1, 1, 191)
    assert (f["param1"], f["param2"], f["param3"], f["param7"]) == (1.0, 6.0, 0.0, 0.0)
    assert f["confirmation"] == 300 & 0xFF and f["from_external"] and f["source_component"] == 191
    assert C.arm_params(True, True) == [1.0, 21196.0] and C.arm_params(False, False) == [0.0, 0.0]
    assert C.set_loiter_params() == [1.0, 4.0, 3.0]


def test_nav_state_names():
    assert C.nav_state_name(14) == "OFFBOARD" and C.nav_state_name(18) == "AUTO.LAND"
    assert C.nav_state_name(4) == "AUTO.LOITER" and C.nav_state_name(24) == "EXTERNAL2"
    assert C.nav_state_name(99) == "UNKNOWN(99)"


# ------------------------------------------------------------------ battery and parameters
def test_battery_conventions_and_rejections():
    b = C.battery_from_px4(15.1, 12.0, 0.8, math.nan, [3.8, 3.77, 3.76, 3.77] + [0.0] * 10, 4, True)
    assert b.voltage_v == 15.1 and b.current_a == -12.0 and b.percentage == 0.8
    assert math.isnan(b.temperature_c) and b.cells_v == [3.8, 3.77, 3.76, 3.77]
    assert math.isnan(C.battery_from_px4(15.1, -1.0, -1.0, 20.0, [0.0] * 14, 0, True).current_a)
    assert C.battery_from_px4(0.0, 1.0, 0.5, 20.0, [0.0] * 14, 0, True) is None
    assert C.battery_from_px4(15.0, 1.0, 0.5, 20.0, [0.0] * 14, 0, False) is None
    assert C.battery_from_px4(math.nan, 1.0, 0.5, 20.0, [0.0] * 14, 0, True) is None


def test_params_validate():
    p = build(Px4DdsParams, {})
    assert p.output_mode == "motors" and p.ca_r_rev == 63
    with pytest.raises(ParamError):
        build(Px4DdsParams, {"motor_to_output": ([0, 0, 1, 2, 3, 4], "t")})
    with pytest.raises(ParamError):
        build(Px4DdsParams, {"offboard_rate_hz": (2.0, "t")})       # PX4 needs more than 2 Hz
    with pytest.raises(ParamError):
        build(Px4DdsParams, {"output_mode": ("rates", "t")})
