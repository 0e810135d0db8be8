"""MAVLink node against the team's PixRacer emulator (safemav.sim.emulator) over loopback UDP.

The emulator is an independent implementation of PX4's side (its own frame conversions, offboard
rules, mixer and plant), so agreement here checks our conventions against someone else's.
"""
import math
import threading
import time
from collections import deque

import numpy as np
import pytest
from geometry_msgs.msg import QuaternionStamped
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import Imu

from safemav.common import quat as Q
from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.mavlink import core as C
from safemav.mavlink.node import FCU_ATTITUDE, MavlinkNode
from safemav.sim.core import Plant
from safemav.sim.emulator import EmulatorParams, Px4Emulator
from safemav_tools.scenario import free_port


class EmuRig:
    def __init__(self, ros, emu_params: EmulatorParams, overrides=None):
        self.ros = ros
        port = free_port()
        ov = {"url": f"udpin:127.0.0.1:{port}", "voltage_filter_tau_s": 0.0, "command_timeout_s": 0.5}
        ov.update(overrides or {})
        self.node = ros.add(MavlinkNode(overrides=ov, context=ros.context))
        self.plant = Plant()
        self.ticks = 0
        self.history = deque(maxlen=2000)     # TickInfo of the last 20 s (truth at each tick's end)
        self.emu = Px4Emulator(self.plant, emu_params, udp=("127.0.0.1", port), bind=("127.0.0.1", 0),
                               on_tick=self._tick)
        self.emu.start()
        self.probe = ros.node("probe")
        self.imu, self.state, self.att = [], [], []
        self.probe.create_subscription(Imu, topics.IMU, self.imu.append, QOS_STREAM)
        self.probe.create_subscription(QuaternionStamped, FCU_ATTITUDE, self.att.append, QOS_STREAM)
        self.probe.create_subscription(FcuState, topics.FCU_STATE, self.state.append, QOS_LATCHED)
        self.pub_att = self.probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
        self.pub_mot = self.probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
        self.arm = self.probe.create_client(Arm, topics.SRV_ARM)
        self.timer = None
        assert ros.spin_until(lambda: self.node.monitor.connected, 10)

    def _tick(self, info):
        self.ticks += 1
        self.history.append(info)

    def close(self):
        self.emu.stop()

    def attitude(self, q_wb=(0, 0, 0, 1), thrust_n=0.0):
        m = AttitudeThrust()
        m.header.stamp = self.probe.get_clock().now().to_msg()
        m.q_wb.x, m.q_wb.y, m.q_wb.z, m.q_wb.w = (float(v) for v in q_wb)
        m.thrust_n = float(thrust_n)
        self.pub_att.publish(m)

    def motors(self, f):
        m = MotorCommands()
        m.header.stamp = self.probe.get_clock().now().to_msg()
        m.thrust_n = [float(x) for x in f]
        m.reversed = [bool(x < 0) for x in f]
        self.pub_mot.publish(m)

    def stream(self, fn, rate_hz=50.0):
        self.timer = self.probe.create_timer(1.0 / rate_hz, fn)

    def stop_stream(self):
        self.probe.destroy_timer(self.timer)

    def call_arm(self, arm=True):
        return self.ros.call(self.arm, Arm.Request(arm=arm), 10)


@pytest.fixture
def emu_rig(ros):
    rigs = []

    def make(emu_params, overrides=None):
        r = EmuRig(ros, emu_params, overrides)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def test_emulator_imu_and_attitude_agree_with_the_plant_truth(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True))
    yaw = 0.7
    rig.emu.call(lambda: rig.plant.set_state(q_WB=Q.from_yaw(yaw)))     # nose 0.7 rad left of east
    assert ros.spin_until(lambda: len(rig.imu) > 200 and rig.imu[-1].orientation_covariance[0] > 0
                          and abs(Q.yaw(np.array([rig.imu[-1].orientation.x, rig.imu[-1].orientation.y,
                                                  rig.imu[-1].orientation.z, rig.imu[-1].orientation.w])) - yaw) < 0.01, 10)
    m = rig.imu[-1]
    q_truth = rig.plant.state.q_WB
    q_imu = np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
    assert Q.angle_between(q_imu, q_truth) < 2e-3
    # at rest on the ground: the specific force points up in FLU
    acc = np.array([[x.linear_acceleration.x, x.linear_acceleration.y, x.linear_acceleration.z]
                    for x in rig.imu[-100:]]).mean(axis=0)
    assert acc[2] == pytest.approx(9.81, abs=0.3) and abs(acc[0]) < 0.3 and abs(acc[1]) < 0.3
    assert rig.node.fcu_state().imu_rate_hz == pytest.approx(400.0, rel=0.02)
    assert ros.spin_until(lambda: rig.state and rig.state[-1].connected and rig.state[-1].mode == "POSCTL", 5)
    v_plant = rig.plant.battery().voltage_v
    assert ros.spin_until(lambda: rig.node.voltage.get(time.monotonic())[1], 5)
    assert rig.node.voltage.get(time.monotonic())[0] == pytest.approx(v_plant, abs=0.05)


def _stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _q(m) -> np.ndarray:
    return np.array([m.x, m.y, m.z, m.w])


# Body rates set in the plant (FLU, rad/s), one axis at a time, each with its own magnitude, so that a
# missing or extra FRD flip (y, z) or an ENU/NED world swap applied to the body (x <-> y) shows.  On the
# wire (FRD): +0.8 about x stays +0.8 (right wing down in both); -0.5 about FLU y is nose up = +0.5 FRD;
# +0.6 about FLU z is counter-clockwise seen from above = -0.6 FRD (z down).
_RATE_CASES = [(0.8, 0.0, 0.0), (0.0, -0.5, 0.0), (0.0, 0.0, 0.6)]


def test_emulator_body_rates_arrive_in_flu_with_the_right_signs(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True))
    mg = rig.plant.mass_kg * 9.81
    q0 = Q.from_yaw(0.7)
    for w in _RATE_CASES:
        w = np.array(w)
        applied = threading.Event()

        def spin_in_the_air(w=w, applied=applied):
            # 20 m up, weight balanced by an external force, motors off (disarmed): torque-free, so a
            # rotation about a principal axis of the (diagonal) inertia keeps its rate exactly
            rig.plant.set_state(r_WB=(0.0, 0.0, 20.0), q_WB=q0, v_WB=(0.0, 0.0, 0.0), w_B=w, on_ground=False)
            rig.plant.set_external_wrench(F_W=(0.0, 0.0, mg))
            applied.set()
        rig.emu.call(spin_in_the_air)
        assert ros.spin_until(applied.is_set, 5)
        n = len(rig.imu)
        assert ros.spin_until(lambda: len(rig.imu) >= n + 20, 5)        # samples already in flight: drop
        i0, a0 = len(rig.imu), len(rig.att)
        assert ros.spin_until(lambda: len(rig.imu) >= i0 + 200 and len(rig.att) >= a0 + 40, 10)
        # the plant really turns at w (so the numbers below compare with the truth)
        truth = rig.history[-1].truth
        assert not truth.on_ground and np.allclose(truth.w_B, w, atol=1e-9)
        # /imu angular velocity: FLU, the plant's rate plus the simulated gyro's bias (known: the plant's
        # truth); white noise 0.02 rad/s per sample, 0.0014 in the mean of 200
        gyro = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                         for m in rig.imu[i0:i0 + 200]])
        g_mean = gyro.mean(axis=0)
        b_gyro = rig.plant.imu_biases[0]
        print(f"w_B {w}: /imu mean {g_mean}, minus the gyro bias {g_mean - b_gyro}")
        assert np.allclose(g_mean - b_gyro, w, atol=0.01), (w, g_mean, b_gyro)
        # /fcu/attitude: the body-frame rotation since the first message grows at w (least squares over
        # the receive stamps, so one late message does not decide it)
        att = rig.att[a0:]
        t = np.array([_stamp_s(m.header) for m in att])
        theta = np.array([Q.boxminus(_q(m.quaternion), _q(att[0].quaternion)) for m in att])
        w_att = np.array([np.polyfit(t - t[0], theta[:, k], 1)[0] for k in range(3)])
        print(f"w_B {w}: /fcu/attitude rate {w_att} over {len(att)} messages, {t[-1] - t[0]:.2f} s")
        assert np.allclose(w_att, w, atol=0.03 + 0.05 * np.linalg.norm(w)), (w, w_att)
        if w[2] != 0.0:   # counter-clockwise seen from above: the heading grows
            assert math.remainder(Q.yaw(_q(att[-1].quaternion)) - Q.yaw(_q(att[0].quaternion)), 2 * math.pi) \
                == pytest.approx(w[2] * (t[-1] - t[0]), rel=0.1)


def test_attitude_mode_arms_offboard_lifts_off_and_failsafe_lands(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True))
    mg = rig.plant.vehicle.mass_kg * 9.81
    rig.stream(lambda: rig.attitude(thrust_n=1.25 * mg))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    assert rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD"
    # the normalised thrust on the wire is our battery model's command for 1.25 m g
    sp = rig.emu.fcu.setpoint
    v = rig.node.voltage.get(time.monotonic())[0]
    c, _ = C.collective_thrust_command(1.25 * mg, v, rig.node.p.vehicle)
    # (to 2 %: the setpoint was normalised at the voltage of its moment, and the battery sags under the
    # climb's current meanwhile; 0.563 against 0.576 was seen on a loaded machine)
    assert sp.kind == "attitude" and sp.thrust == pytest.approx(c, abs=2e-2)
    assert ros.spin_until(lambda: rig.plant.state.r_WB[2] > 0.6, 10)      # it climbs
    assert ros.spin_until(lambda: rig.state[-1].armed and rig.state[-1].mode == "OFFBOARD", 5)
    rig.stop_stream()   # controllers stop: we stop streaming, the emulated PX4 failsafe lands
    assert ros.spin_until(lambda: rig.state[-1].mode == "AUTO.LAND", 10)
    assert rig.state[-1].output_mode == "none"


def test_motor_mode_commands_reach_the_mixer_including_a_reversed_motor(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True), {"output_mode": "motors"})
    f_fwd = [1.0, 0.8, 0.6, 1.0, 0.9, 0.7]            # light (5 N of 18 N weight): stays on the ground
    f = [1.0, 0.8, -0.6, 1.0, 0.9, 0.7]               # motor 3 reversed
    cmd = {"f": f_fwd}
    rig.stream(lambda: rig.motors(cmd["f"]))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    # all six spin up forward first (motor 3 too), so that the reversal below is a real one
    assert ros.spin_until(lambda: rig.history and np.all(rig.history[-1].truth.omega > 0)
                          and np.allclose(rig.history[-1].truth.f, f_fwd, rtol=0.05), 10), \
        (rig.history[-1].truth.omega, rig.history[-1].truth.f)
    cmd["f"] = f
    assert ros.spin_until(lambda: rig.emu.fcu.setpoint is not None and rig.emu.fcu.setpoint.kind == "actuator"
                          and rig.emu.fcu.setpoint.motors[2] < 0, 5)
    v = rig.node.voltage.get(time.monotonic())[0]
    expect = C.motor_controls(f, v, rig.node.p.vehicle.propulsion, rig.node.p.motor_to_output).controls[:6]
    assert np.allclose(rig.emu.fcu.setpoint.motors, expect, atol=2e-3)
    assert rig.emu.fcu.setpoint.motors[2] < 0
    # what the emulated ESCs do with them: the plant's motor commands are ours (pass-through)
    assert ros.spin_until(lambda: np.allclose(rig.emu.fcu.last_cmd, expect, atol=2e-3), 5)
    # ... and what the motors do: give the reversal (braking, tau_reverse 0.12 s, ESC restart 0.05 s,
    # spin-up) 1 s of sim time from the first tick that drove motor 3 backwards
    assert ros.spin_until(lambda: rig.history[-1].motor_cmd[2] < 0, 5)
    t_rev = next(i.t for i in list(rig.history) if i.motor_cmd[2] < 0)
    assert ros.spin_until(lambda: rig.history[-1].t >= t_rev + 1.0, 10)
    hist = [i for i in list(rig.history) if i.t >= t_rev - 0.05]
    st = hist[-1].truth
    print(f"plant after the reversal: omega {st.omega}, f {st.f}, on ground {st.on_ground}")
    assert st.on_ground and not st.crashed
    assert st.omega[2] < 0 and st.f[2] < 0, (st.omega, st.f)            # motor 3 spins reversed, pushes down
    assert np.all(np.delete(st.omega, 2) > 0) and np.all(np.delete(st.f, 2) > 0)
    # each motor's thrust is the commanded one: eq 2.8 with k_T of the rotation direction (k_T_neg for
    # motor 3) and eq 2.9 at the measured voltage, in the node, inverted by the plant at its own voltage
    assert np.allclose(st.f, f, rtol=0.01), (st.f, f)
    prop = rig.plant.vehicle.propulsion
    assert np.allclose(st.omega, prop.omega_from_thrust(np.array(f)), rtol=0.005), st.omega
    # it went through a real reversal: braked forward, stood still for the ESC restart, then spun backwards
    w3 = np.array([i.truth.omega[2] for i in hist])
    t3 = np.array([i.t for i in hist])
    i_zero = int(np.argmax(w3 == 0.0))
    i_neg = int(np.argmax(w3 < 0.0))
    assert w3[0] > 0 and w3[i_zero] == 0.0 and i_neg > i_zero, w3
    i_set = int(np.argmax(np.abs(np.array([i.truth.f[2] for i in hist]) - f[2]) < 0.05 * abs(f[2])))
    print(f"motor 3: reversed command at t={t_rev:.2f} s, stopped after {t3[i_zero] - t_rev:.3f} s, "
          f"turning backwards after {t3[i_neg] - t_rev:.3f} s, "
          f"within 5 % of -0.6 N after {t3[i_set] - t_rev:.3f} s")
    rig.stop_stream()
    assert ros.spin_until(lambda: rig.emu.fcu.mode_name != "OFFBOARD", 10)


def test_lockstep_each_fresh_setpoint_advances_exactly_one_tick(emu_rig, ros):
    # keep-alive cannot repeat (a setpoint is stale before the next keep-alive tick): only fresh
    # setpoints reach the emulator, and in lockstep each one advances the plant by one control tick
    rig = emu_rig(EmulatorParams(lockstep=True, realtime=False, lockstep_timeout_s=3.0, max_speed_factor=1.0),
                  # land_on_stale off: the stream stops on purpose here, the vehicle is to stay in OFFBOARD
                  {"output_mode": "motors", "stream_rate_hz": 20.0, "max_command_age_s": 0.045,
                   "land_on_stale": False})
    # 100 Hz before arming: a loaded machine's scheduling gaps must not age the stream past 45 ms (under
    # ci-under-load 50 Hz did once: "no fresh setpoint stream"); the keep-alive (20 Hz) still cannot repeat
    rig.stream(lambda: rig.motors([0.5] * 6), rate_hz=100.0)
    ros.spin_for(0.3)
    # this test is about the ticks after arming: an arm request that met a 45 ms gap of this process's own
    # stream (refused, as it must be: session 11, once on an idle host) is asked again, as a mission would
    for _ in range(3):
        res = rig.call_arm(True)
        if res.success or "no fresh setpoint" not in res.message:
            break
        ros.spin_for(0.2)
    assert res.success, res.message
    assert ros.spin_until(lambda: rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD", 5)
    rig.stop_stream()
    assert ros.spin_until(lambda: not rig.node.gate.streaming, 5)
    ros.spin_for(0.1)
    t0, n0 = rig.emu.t, rig.ticks
    for k in range(1, 11):
        rig.motors([0.5] * 6)
        assert ros.spin_until(lambda: rig.ticks >= n0 + k, 5)
        ros.spin_for(0.06)                          # no extra tick without a new setpoint
        assert rig.ticks == n0 + k
    assert rig.emu.t == pytest.approx(t0 + 10 * rig.emu.p.tick_s, abs=1e-9)


def test_node_switches_off_the_streams_it_does_not_read_and_reports_refusals(emu_rig, ros):
    """On connection the node asks PX4 (here the emulator) for its ``stream_requests`` one after the
    other: the unread onboard streams go off, the IMU stream stays at its rate, and a stream the
    autopilot does not know is reported as refused, not retried for ever."""
    rig = emu_rig(EmulatorParams(), {"stream_requests": "ODOMETRY:off GLOBAL_POSITION_INT:off "
                                                        "ATTITUDE:default VFR_HUD:off ALTITUDE:off"})
    assert rig.emu._rates["odom"] > 0 and rig.emu._rates["gpos"] > 0 and rig.emu._rates["alt"] > 0
    assert ros.spin_until(lambda: rig.node.streams.next() is None, 15), rig.node.streams.summary
    assert rig.node.streams.results == {"ODOMETRY": "ACCEPTED", "GLOBAL_POSITION_INT": "ACCEPTED",
                                        "ATTITUDE": "ACCEPTED", "VFR_HUD": "UNSUPPORTED", "ALTITUDE": "ACCEPTED"}
    assert rig.emu._rates["odom"] == 0 and rig.emu._rates["gpos"] == 0 and rig.emu._rates["alt"] == 0
    assert rig.emu._rates["att"] == EmulatorParams().attitude_rate_hz
    assert rig.emu._rates["imu"] == EmulatorParams().imu_rate_hz
    n = len(rig.imu)
    assert ros.spin_until(lambda: len(rig.imu) > n + 50, 5)         # the IMU stream goes on


def test_default_stream_requests_leave_only_what_the_node_reads(emu_rig, ros):
    rig = emu_rig(EmulatorParams())
    assert ros.spin_until(lambda: rig.node.streams.next() is None, 15), rig.node.streams.summary
    assert set(rig.node.streams.results.values()) == {"ACCEPTED"}
    on = {k for k, v in rig.emu._rates.items() if v > 0}
    # HIGHRES_IMU, ATTITUDE_QUATERNION, SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE, HEARTBEAT
    assert on == {"imu", "attq", "sys", "bat", "ext", "hb"}, on
