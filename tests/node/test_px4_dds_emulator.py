"""px4_dds node against the team's PixRacer emulator over real DDS (issue 21, item 4): the emulator's
uXRCE-DDS face (safemav.sim.px4_dds) publishes /fmu/out/* and takes /fmu/in/* as PX4 + the agent do.

The emulator is an independent implementation of PX4's side (its own frames, topic names, offboard
rules, allocation, mixer and plant), so agreement here checks the link's conventions against someone
else's, as tests/node/test_mavlink_emulator.py does for MAVLink. No mocks: both ends are real rclpy
nodes on a private ROS domain.
"""
import math
from collections import deque

import numpy as np
import pytest
from geometry_msgs.msg import QuaternionStamped, WrenchStamped
from px4_msgs.msg import ActuatorMotors, OffboardControlMode, VehicleCommand, VehicleCommandAck
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import Imu
from std_srvs.srv import SetBool

from safemav.common import quat as Q
from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.mavlink import core as MC
from safemav.px4_dds.node import FCU_ATTITUDE, QOS_PX4_IN, QOS_PX4_OUT, SRV_OFFBOARD, Px4DdsNode
from safemav.sim.core import Plant
from safemav.sim.emulator import EmulatorParams, Px4Emulator
from safemav.sim.px4_dds import DdsFaceParams, Px4DdsFace


class DdsRig:
    def __init__(self, ros, emu_params: EmulatorParams, overrides=None, face_params=None, plant=None):
        self.ros = ros
        ov = {"voltage_filter_tau_s": 0.0, "command_timeout_s": 0.5, "link_timeout_s": 1.0}
        ov.update(overrides or {})
        self.node = ros.add(Px4DdsNode(overrides=ov, context=ros.context))
        self.plant = plant or Plant()
        self.ticks = 0
        self.history = deque(maxlen=2000)     # TickInfo of the last 20 s
        self.px4 = ros.node("px4_emulator")   # the emulated PixRacer's DDS participant (the agent's side)
        self.face = Px4DdsFace(self.px4, face_params or DdsFaceParams())
        self.emu = Px4Emulator(self.plant, emu_params, udp=None, bind=None, on_tick=self._tick, face=self.face)
        self.emu.start()
        self.probe = ros.node("probe")
        self.imu, self.state, self.att = [], [], []
        self.probe.create_subscription(Imu, topics.IMU, self.imu.append, QOS_STREAM)
        self.probe.create_subscription(QuaternionStamped, FCU_ATTITUDE, self.att.append, QOS_STREAM)
        self.probe.create_subscription(FcuState, topics.FCU_STATE, self.state.append, QOS_LATCHED)
        self.pub_att = self.probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
        self.pub_mot = self.probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
        self.pub_wrench = self.probe.create_publisher(WrenchStamped, topics.WRENCH_CMD, QOS_STREAM)
        self.arm = self.probe.create_client(Arm, topics.SRV_ARM)
        self.offboard = self.probe.create_client(SetBool, SRV_OFFBOARD)
        self.timer = None
        assert ros.spin_until(lambda: self.node.monitor.connected and self.node.mode == "POSCTL", 15)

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

    def wrench(self, moment_flu, thrust_n):
        m = WrenchStamped()
        m.header.stamp = self.probe.get_clock().now().to_msg()
        m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z = (float(v) for v in moment_flu)
        m.wrench.force.z = float(thrust_n)
        self.pub_wrench.publish(m)

    def stream(self, fn, rate_hz=50.0):
        self.timer = self.probe.create_timer(1.0 / rate_hz, fn)

    def stop_stream(self):
        self.probe.destroy_timer(self.timer)

    def call(self, client, req, timeout=10):
        return self.ros.call(client, req, timeout)

    def call_arm(self, arm=True, force=False):
        return self.call(self.arm, Arm.Request(arm=arm, force=force))


@pytest.fixture
def dds_rig(ros):
    rigs = []

    def make(emu_params, overrides=None, **kw):
        r = DdsRig(ros, emu_params, overrides, **kw)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def test_sensors_attitude_battery_and_state_agree_with_the_plant(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True), {"imu_stamp": "fcu"})
    yaw = 0.7
    rig.emu.call(lambda: rig.plant.set_state(q_WB=Q.from_yaw(yaw)))     # nose 0.7 rad left of east

    def q_of(m):
        return np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
    assert ros.spin_until(lambda: len(rig.imu) > 200 and rig.imu[-1].orientation_covariance[0] > 0
                          and abs(Q.yaw(q_of(rig.imu[-1])) - yaw) < 0.01, 10)
    assert Q.angle_between(q_of(rig.imu[-1]), rig.plant.state.q_WB) < 2e-3
    # at rest on the ground: the specific force points up in FLU
    acc = np.array([[x.linear_acceleration.x, x.linear_acceleration.y, x.linear_acceleration.z]
                    for x in rig.imu[-100:]]).mean(axis=0)
    assert acc[2] == pytest.approx(9.81, abs=0.3) and abs(acc[0]) < 0.3 and abs(acc[1]) < 0.3
    # SensorCombined at the emulator's IMU rate of sim time, /imu stamped with PX4's (= the sim's) sample
    # clock: every stamp on the 2.5 ms grid. (Not every sample reaches this test's probe: one Python executor
    # spins the link, the emulator's participant and the probe, and best effort drops what it cannot take.)
    n_sent, t_sim = rig.face.stats["sensor_combined"], rig.emu.t
    assert n_sent == pytest.approx(400.0 * t_sim, abs=6)          # read a tick apart at most
    stamps = np.array([x.header.stamp.sec + 1e-9 * x.header.stamp.nanosec for x in rig.imu[-100:]])
    dts = np.diff(stamps)
    print(f"sensor_combined: {n_sent} sent in {t_sim:.2f} s sim, /imu rate seen by the link "
          f"{rig.node.fcu_state().imu_rate_hz:.1f} Hz, {len(rig.imu)} /imu at the probe")
    # the samples are taken at the plant's 1 ms steps, 400 Hz on average: 2 or 3 ms apart (more if dropped)
    assert np.all(dts > 0) and np.allclose(np.round(stamps / 0.001) * 0.001, stamps, atol=2e-6)
    assert (stamps[-1] - stamps[0]) / (len(stamps) - 1) == pytest.approx(0.0025, rel=0.25)
    assert rig.att and Q.angle_between(np.array([rig.att[-1].quaternion.x, rig.att[-1].quaternion.y,
                                                 rig.att[-1].quaternion.z, rig.att[-1].quaternion.w]),
                                       rig.plant.state.q_WB) < 2e-3
    assert ros.spin_until(lambda: rig.state and rig.state[-1].connected and rig.state[-1].mode == "POSCTL"
                          and not rig.state[-1].armed, 5)
    v_plant = rig.plant.battery().voltage_v
    assert ros.spin_until(lambda: rig.node.voltage.get(rig.node.now_s())[1], 5)
    assert rig.node.voltage.get(rig.node.now_s())[0] == pytest.approx(v_plant, abs=0.05)


def test_body_rates_arrive_in_flu_with_the_right_signs(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True), {"imu_stamp": "fcu"})
    mg = rig.plant.mass_kg * 9.81
    for w in [(0.8, 0.0, 0.0), (0.0, -0.5, 0.0), (0.0, 0.0, 0.6)]:
        w = np.array(w)
        done = []

        def spin_in_the_air(w=w):
            rig.plant.set_state(r_WB=(0.0, 0.0, 20.0), q_WB=Q.from_yaw(0.7), v_WB=(0.0, 0.0, 0.0), w_B=w,
                                on_ground=False)
            rig.plant.set_external_wrench(F_W=(0.0, 0.0, mg))
            done.append(True)
        rig.emu.call(spin_in_the_air)
        assert ros.spin_until(lambda: done, 5)
        n = len(rig.imu)
        assert ros.spin_until(lambda: len(rig.imu) >= n + 220, 5)
        g = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                      for m in rig.imu[-200:]]).mean(axis=0)
        assert np.allclose(g - rig.plant.imu_biases[0], w, atol=0.01), (w, g)


def test_offboard_is_refused_without_the_offboard_control_mode_stream(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True))
    # a) no setpoint at all: the link does not even ask
    r = rig.call_arm(True)
    assert not r.success and "no fresh setpoint" in r.message and not rig.emu.fcu.armed
    r = rig.call(rig.offboard, SetBool.Request(data=True))
    assert not r.success and rig.emu.fcu.mode_name == "POSCTL"
    # b) a peer that sends setpoints but no OffboardControlMode (not the heartbeat): PX4 refuses OFFBOARD
    peer = ros.node("bad_peer")
    pub_m = peer.create_publisher(ActuatorMotors, "/fmu/in/actuator_motors", QOS_PX4_IN)
    pub_c = peer.create_publisher(VehicleCommand, "/fmu/in/vehicle_command", QOS_PX4_IN)
    acks = []
    peer.create_subscription(VehicleCommandAck, "/fmu/out/vehicle_command_ack", acks.append, QOS_PX4_OUT)

    def motors():
        m = ActuatorMotors(timestamp=1, timestamp_sample=1, reversible_flags=63)
        m.control = [0.1] * 6 + [math.nan] * 6
        pub_m.publish(m)
    peer.create_timer(0.02, motors)
    ros.spin_for(0.5)

    def cmd(command, p1=0.0, p2=0.0, p3=0.0):
        pub_c.publish(VehicleCommand(timestamp=1, command=command, param1=p1, param2=p2, param3=p3,
                                     target_system=1, target_component=1, source_system=7, source_component=42,
                                     from_external=True))
    cmd(176, 1.0, 6.0)                               # DO_SET_MODE custom OFFBOARD
    assert ros.spin_until(lambda: any(a.command == 176 for a in acks), 5)
    a = next(a for a in acks if a.command == 176)
    assert a.result == VehicleCommandAck.VEHICLE_CMD_RESULT_DENIED
    assert (a.target_system, a.target_component) == (7, 42)          # the ack goes to the command's source
    assert rig.emu.fcu.mode_name == "POSCTL"
    assert rig.emu.stats.get("dds_ignored_motors", 0) > 0             # no OffboardControlMode: not followed
    # c) the heartbeat from the same peer makes OFFBOARD available (one with no control flag does not)
    pub_o = peer.create_publisher(OffboardControlMode, "/fmu/in/offboard_control_mode", QOS_PX4_IN)
    pub_o.publish(OffboardControlMode(timestamp=1))
    ros.spin_for(0.2)
    acks.clear()
    cmd(176, 1.0, 6.0)
    assert ros.spin_until(lambda: acks, 5) and acks[-1].result == VehicleCommandAck.VEHICLE_CMD_RESULT_DENIED
    peer.create_timer(0.1, lambda: pub_o.publish(OffboardControlMode(timestamp=1, direct_actuator=True)))
    ros.spin_for(0.3)
    acks.clear()
    cmd(176, 1.0, 6.0)
    assert ros.spin_until(lambda: acks, 5) and acks[-1].result == VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED
    assert ros.spin_until(lambda: rig.node.mode == "OFFBOARD", 5)      # the link sees it in vehicle_status
    # a command addressed to another system: PX4's commander ignores it, no ack at all
    acks.clear()
    pub_c.publish(VehicleCommand(timestamp=1, command=400, param1=1.0, target_system=9, target_component=1,
                                 source_system=7, source_component=42, from_external=True))
    ros.spin_for(0.5)
    assert not acks and not rig.emu.fcu.armed and rig.emu.stats.get("dds_commands_not_for_us", 0) == 1


def test_arming_is_refused_by_the_pre_arm_checks_and_the_refusal_comes_back(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "motors"})
    rig.stream(lambda: rig.motors([0.5] * 6))
    ros.spin_for(0.3)
    rig.emu.call(lambda: rig.emu.fcu.sensor_failures.__setitem__("gyro", "off"))   # failure injection
    # (emu.call runs at the emulator's next tick: wait for it, a loaded machine may take a while)
    assert ros.spin_until(lambda: "gyro" in rig.emu.fcu.sensor_failures, 5)
    r = rig.call_arm(True)
    assert not r.success and "DENIED" in r.message and not rig.emu.fcu.armed, r.message
    assert rig.node.mode == "OFFBOARD"               # the mode switch before it was accepted
    rig.emu.call(lambda: rig.emu.fcu.sensor_failures.pop("gyro"))
    assert ros.spin_until(lambda: "gyro" not in rig.emu.fcu.sensor_failures, 5)
    # healthy again: arming goes through. An operator's retry is allowed for: in a fresh-clone CI run
    # the first try after the repair was DENIED once (the test's 50 Hz motor stream, a timer of this
    # process, had lapsed under load, and with it the link's OffboardControlMode heartbeat)
    for _ in range(5):
        r = rig.call_arm(True)
        if r.success:
            break
        ros.spin_for(0.5)
    assert r.success, (r.message, rig.emu.fcu.prearm_failures(rig.emu.plant.t))
    assert ros.spin_until(lambda: rig.node.armed and rig.state and rig.state[-1].armed, 5)


def test_motor_mode_commands_reach_the_mixer_including_a_reversed_motor(dds_rig, ros):
    order = list(MC.PX4_HEXA_X_ORDER)                # wired as PX4's Hexa-X on both sides
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "motors", "motor_to_output": order},
                  face_params=DdsFaceParams(motor_to_output=tuple(order)))
    f_fwd = [1.0, 0.8, 0.6, 1.0, 0.9, 0.7]            # light (5 N of 18 N weight): stays on the ground
    f = [1.0, 0.8, -0.6, 1.0, 0.9, 0.7]               # motor 3 reversed
    cmd = {"f": f_fwd}
    rig.stream(lambda: rig.motors(cmd["f"]))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    assert rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD"
    assert ros.spin_until(lambda: rig.history and np.all(rig.history[-1].truth.omega > 0)
                          and np.allclose(rig.history[-1].truth.f, f_fwd, rtol=0.05), 10), \
        (rig.history[-1].truth.omega, rig.history[-1].truth.f)
    cmd["f"] = f
    assert ros.spin_until(lambda: rig.emu.fcu.setpoint.motors[2] < 0, 5)
    v = rig.node.voltage.get(rig.node.now_s())[0]
    expect = MC.motor_controls(f, v, rig.node.p.vehicle.propulsion, list(range(6))).controls[:6]
    assert np.allclose(rig.emu.fcu.setpoint.motors, expect, atol=2e-3)     # plant motor i gets safemav motor i
    assert ros.spin_until(lambda: rig.history[-1].motor_cmd[2] < 0, 5)
    t_rev = next(i.t for i in list(rig.history) if i.motor_cmd[2] < 0)
    assert ros.spin_until(lambda: rig.history[-1].t >= t_rev + 1.0, 10)
    st = rig.history[-1].truth
    assert st.on_ground and not st.crashed
    assert st.omega[2] < 0 and st.f[2] < 0, (st.omega, st.f)            # motor 3 spins reversed, pushes down
    assert np.all(np.delete(st.omega, 2) > 0) and np.all(np.delete(st.f, 2) > 0)
    assert np.allclose(st.f, f, rtol=0.01), (st.f, f)
    assert rig.emu.stats.get("dds_reverse_blocked", 0) == 0


def test_a_motor_outside_ca_r_rev_is_not_reversed(dds_rig, ros):
    # the link believes all six are reversible (its ca_r_rev 63), the vehicle's PX4 has motor 3 (PX4 motor 3,
    # bit 2) forward only: PX4 clips the negative command to 0, the motor does not reverse
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "motors"},
                  face_params=DdsFaceParams(ca_r_rev=0b111011))
    f = [1.0, 0.8, -0.6, 1.0, 0.9, 0.7]
    rig.stream(lambda: rig.motors(f))
    ros.spin_for(0.3)
    assert rig.call_arm(True).success
    assert ros.spin_until(lambda: rig.emu.stats.get("dds_reverse_blocked", 0) > 5
                          and rig.emu.stats.get("dds_reversible_flags_mismatch", 0) > 5, 5)
    assert rig.emu.fcu.setpoint.motors[2] == 0.0 and rig.emu.fcu.setpoint.motors[0] > 0
    ros.spin_for(0.5)
    assert rig.history[-1].truth.omega[2] >= 0.0


def test_attitude_mode_arms_offboard_lifts_off_and_failsafe_lands(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "attitude"})
    mg = rig.plant.vehicle.mass_kg * 9.81
    rig.stream(lambda: rig.attitude(thrust_n=1.25 * mg))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    assert rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD"
    sp = rig.emu.fcu.setpoint
    c, _ = MC.collective_thrust_command(1.25 * mg, rig.node.voltage.get(rig.node.now_s())[0], rig.node.p.vehicle)
    assert sp.kind == "attitude" and sp.thrust == pytest.approx(c, abs=2e-2)
    assert Q.angle_between(sp.q_WB, np.array([0.0, 0.0, 0.0, 1.0])) < 1e-5       # level, nose east
    assert ros.spin_until(lambda: rig.plant.state.r_WB[2] > 0.6, 10)      # it climbs
    assert ros.spin_until(lambda: rig.state[-1].armed and rig.state[-1].mode == "OFFBOARD", 5)
    losses = rig.emu.fcu.n_offboard_losses
    rig.stop_stream()   # controllers stop: the link stops the heartbeat, the emulated PX4's failsafe lands
    assert ros.spin_until(lambda: rig.state[-1].mode == "AUTO.LAND", 10)
    assert rig.emu.fcu.n_offboard_losses == losses + 1 and rig.state[-1].output_mode == "none"
    assert rig.emu.fcu.armed                          # landing, not dropped


def test_wrench_mode_per_axis_signs_through_px4s_allocation(dds_rig, ros):
    # thrust_and_torque: the emulated PX4 allocates; check each FLU axis's moment reaches the motors with
    # the right sign (roll: +Mx raises the motors on +y, pitch: +My the motors on -x, yaw: +Mz the odd ones)
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "wrench"})
    from safemav.common.vehicle import motor_positions, spin_signs
    r = motor_positions(rig.plant.vehicle.arm_length_m)
    cmd = {"M": (0.0, 0.0, 0.0)}
    T = 6.0                                            # 6 N of 18 N weight: on the ground
    rig.stream(lambda: rig.wrench(cmd["M"], T))
    ros.spin_for(0.3)
    assert rig.call_arm(True).success
    assert ros.spin_until(lambda: rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD", 5)
    assert ros.spin_until(lambda: rig.emu.fcu.setpoint is not None and np.ptp(rig.emu.fcu.setpoint.motors) < 1e-3, 5)
    c0 = rig.emu.fcu.setpoint.motors.copy()
    f0 = rig.plant.vehicle.propulsion.thrust_from_command(c0, rig.emu.fcu.voltage)
    assert f0.sum() == pytest.approx(T, rel=0.03)                   # thrust scale: six motors at full = -1
    for axis, key in ((0, r[:, 1]), (1, -r[:, 0]), (2, spin_signs().astype(float))):
        M = [0.0, 0.0, 0.0]
        M[axis] = 0.05
        cmd["M"] = tuple(M)
        assert ros.spin_until(lambda: np.ptp(rig.emu.fcu.setpoint.motors) > 1e-3, 5)
        ros.spin_for(0.1)
        d = rig.emu.fcu.setpoint.motors - c0
        corr = float(np.corrcoef(d, key)[0, 1])
        print(f"axis {axis}: command deltas {np.round(d, 4)}, correlation with the lever {corr:.3f}")
        assert corr > 0.99, (axis, d)
        cmd["M"] = (0.0, 0.0, 0.0)
        assert ros.spin_until(lambda: np.ptp(rig.emu.fcu.setpoint.motors) < 1e-3, 5)


def test_loss_of_the_offboard_stream_on_the_ground_switches_to_position(dds_rig, ros):
    rig = dds_rig(EmulatorParams(realtime=True), {"output_mode": "motors"})
    rig.stream(lambda: rig.motors([0.5] * 6))
    ros.spin_for(0.3)
    assert rig.call_arm(True).success
    assert ros.spin_until(lambda: rig.emu.fcu.mode_name == "OFFBOARD", 5)
    n_hb = rig.node.diag.counters.get("offboard_heartbeats", 0)
    rig.stop_stream()
    # PX4's rule: lost COM_OF_LOSS_T (0.5 s here) after the last heartbeat, and the link sends heartbeats for
    # max_command_age_s (0.25 s) after the last setpoint (10 Hz): not before 0.65 s
    ros.spin_for(0.45)
    assert rig.emu.fcu.mode_name == "OFFBOARD" and rig.node.mode == "OFFBOARD"
    assert ros.spin_until(lambda: rig.node.mode == "POSCTL", 5)
    assert rig.node.diag.counters.get("offboard_heartbeats", 0) <= n_hb + 3
    assert rig.emu.fcu.n_offboard_losses == 1


def test_lockstep_a_fresh_timestamp_sample_advances_exactly_one_tick(dds_rig, ros):
    """Lockstep over DDS: ActuatorMotors.timestamp_sample is the state time the command was computed from
    (as MAVLink's time_usec); a new one releases one tick, a repeat (same sample) does not."""
    rig = dds_rig(EmulatorParams(lockstep=True, realtime=False, lockstep_timeout_s=3.0, max_speed_factor=1.0),
                  {"output_mode": "motors"})
    peer = ros.node("controller")
    pub_m = peer.create_publisher(ActuatorMotors, "/fmu/in/actuator_motors", QOS_PX4_IN)
    pub_o = peer.create_publisher(OffboardControlMode, "/fmu/in/offboard_control_mode", QOS_PX4_IN)

    def send(t_sample_s):
        m = ActuatorMotors(timestamp=int(rig.emu.t * 1e6), timestamp_sample=int(round(t_sample_s * 1e6)),
                           reversible_flags=63)
        m.control = [0.3] * 6 + [math.nan] * 6
        pub_m.publish(m)
    pub_o.publish(OffboardControlMode(timestamp=1, direct_actuator=True))
    ros.spin_for(0.2)
    send(rig.emu._t_tick_end)                     # the first stamped setpoint: lockstep from here on
    assert ros.spin_until(lambda: rig.emu._stamped_stream, 5)
    ros.spin_for(0.2)
    for k in range(10):
        n0 = rig.ticks
        t_end = rig.emu._t_tick_end
        send(t_end - 0.01)                         # a repeat of the previous tick's command: not fresh
        ros.spin_for(0.08)
        assert rig.ticks == n0, k
        send(t_end)                                 # computed from this tick's data: one tick
        assert ros.spin_until(lambda: rig.ticks >= n0 + 1, 5)
        ros.spin_for(0.06)
        assert rig.ticks == n0 + 1
        pub_o.publish(OffboardControlMode(timestamp=1, direct_actuator=True))
    assert rig.emu.stats["stale_setpoints"] >= 10 and rig.emu.stats["lockstep_timeouts"] == 0
