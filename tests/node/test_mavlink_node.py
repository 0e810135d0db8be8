"""MAVLink node against a PX4-like pymavlink peer over loopback UDP, in a real rclpy graph."""
import math
import os
import random
import socket
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import BatteryState, Imu
from std_srvs.srv import SetBool

from safemav.common import quat as Q
from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.common.vehicle import Vehicle
from safemav.mavlink import core as C
from safemav.mavlink.node import SRV_OFFBOARD, MavlinkNode
from safemav.mavlink.peer import Px4LikePeer, mavlink
from safemav_tools.scenario import free_port


class Rig:
    def __init__(self, ros):
        self.ros = ros
        self.peers = []
        self.probe = ros.node("probe")
        self.imu, self.bat, self.state, self.diag = [], [], [], []
        self.probe.create_subscription(Imu, topics.IMU, self.imu.append, QOS_STREAM)
        self.probe.create_subscription(BatteryState, topics.BATTERY, self.bat.append, 10)
        self.probe.create_subscription(FcuState, topics.FCU_STATE, self.state.append, QOS_LATCHED)
        self.probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diag.append, 100)
        self.pub_att = self.probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
        self.pub_mot = self.probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
        self.arm_client = self.probe.create_client(Arm, topics.SRV_ARM)
        self.offboard_client = self.probe.create_client(SetBool, SRV_OFFBOARD)
        self.stream_timer = None

    def start(self, overrides=None, node_udpout=False, **peer_kw):
        port = free_port()
        url = f"udpout:127.0.0.1:{port}" if node_udpout else f"udpin:127.0.0.1:{port}"
        ov = {"url": url, "heartbeat_timeout_s": 1.0, "reconnect_period_s": 0.5, "command_timeout_s": 0.3,
              "voltage_filter_tau_s": 0.0}
        ov.update(overrides or {})
        self.node = self.ros.add(MavlinkNode(overrides=ov, context=self.ros.context))
        peer_url = f"udpin:127.0.0.1:{port}" if node_udpout else f"udpout:127.0.0.1:{port}"
        self.peer = Px4LikePeer(peer_url, **peer_kw).start()
        self.peers.append(self.peer)
        assert self.ros.spin_until(lambda: self.node.monitor.connected, 15)
        return self.node, self.peer

    def close(self):
        for p in self.peers:
            p.close()

    # ----------------------------------------------------------------- helpers
    def now(self):
        return self.probe.get_clock().now()

    def attitude(self, q_wb=(0, 0, 0, 1), thrust_n=18.0, w_b=(0, 0, 0), use_rates=False, stamp=None):
        m = AttitudeThrust()
        m.header.stamp = (stamp or self.now()).to_msg()
        m.header.frame_id = "world"
        m.q_wb.x, m.q_wb.y, m.q_wb.z, m.q_wb.w = (float(v) for v in q_wb)
        m.w_b.x, m.w_b.y, m.w_b.z = (float(v) for v in w_b)
        m.thrust_n, m.use_rates = float(thrust_n), use_rates
        self.pub_att.publish(m)
        return m

    def motors(self, f, stamp=None):
        m = MotorCommands()
        m.header.stamp = (stamp or self.now()).to_msg()
        m.thrust_n = [float(x) for x in f]
        m.reversed = [bool(x < 0) for x in f]
        self.pub_mot.publish(m)
        return m

    def stream_attitude(self, rate_hz=50.0, **kw):
        self.stream_timer = self.probe.create_timer(1.0 / rate_hz, lambda: self.attitude(**kw))

    def stop_stream(self):
        self.probe.destroy_timer(self.stream_timer)
        self.stream_timer = None

    def call(self, client, req, timeout=10.0):
        return self.ros.call(client, req, timeout)

    def diag_texts(self):
        return [s.message for m in self.diag for s in m.status]

    def node_values(self):
        for m in reversed(self.diag):
            for s in m.status:
                if s.name == "mavlink":
                    return {kv.key: kv.value for kv in s.values}
        return {}


@pytest.fixture
def rig(ros):
    r = Rig(ros)
    try:
        yield r
    finally:
        r.close()


def close_q(a, b, tol=1e-5):
    return Q.angle_between(np.asarray(a, float), np.asarray(b, float)) < tol


# ------------------------------------------------------------------------------------------ inputs

@pytest.mark.parametrize("fast_path", [True, False], ids=["rx-thread", "node-thread"])
def test_imu_400hz_in_enu_flu_with_fcu_attitude(rig, ros, fast_path):
    q_nf = Q.from_euler(0.3, 0.2, 0.5)       # PX4: roll right-down, nose up, yaw 0.5 rad east of north
    node, peer = rig.start({"imu_fast_path": fast_path}, q_ned_frd=[q_nf[3], q_nf[0], q_nf[1], q_nf[2]], gyro_frd=[0.1, 0.2, 0.3],
                           acc_frd=[0.5, -0.4, -9.7])
    assert ros.spin_until(lambda: len(rig.imu) > 20, 15)
    n0, s0 = len(rig.imu), peer.imu_sent
    ros.spin_for(1.0)
    s1 = peer.imu_sent
    assert s1 - s0 > 100
    # every sample sent in the window is published (some may still be in flight at its end)
    assert ros.spin_until(lambda: len(rig.imu) - n0 >= s1 - s0, 3), (len(rig.imu) - n0, s1 - s0)
    # the FCU attitude rides on a sample only while it is fresh (attitude_timeout_s, FCU time): the receive thread
    # publishes IMU at once while the attitude is taken on the node thread, so a stall of the node thread (the full
    # suite, once in four CI runs of session 13) leaves some samples without it (covariance -1, REP 145). Most must
    # carry it; the newest that does is checked
    window = rig.imu[n0:]
    with_att = [x for x in window if x.orientation_covariance[0] > 0]
    assert len(with_att) >= 0.5 * len(window), (len(with_att), len(window))
    m = with_att[-1]
    assert m.header.frame_id == "imu"
    expect_q = C.q_enu_flu_from_px4([q_nf[3], q_nf[0], q_nf[1], q_nf[2]])
    got_q = [m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w]
    assert close_q(got_q, expect_q) and m.orientation_covariance[0] > 0
    r, p, y = Q.to_euler(np.array(got_q))
    assert (r, p, y) == pytest.approx((0.3, -0.2, math.pi / 2 - 0.5), abs=1e-5)
    assert (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
    assert (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z) == pytest.approx(
        (0.5, 0.4, 9.7), abs=1e-5)
    assert m.angular_velocity_covariance[0] == pytest.approx(node.p.imu_noise.gyro_variance)
    stamps = [x.header.stamp.sec + 1e-9 * x.header.stamp.nanosec for x in rig.imu]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), [(i, a, b) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b < a][:5]
    assert abs(stamps[-1] - node.now_s()) < 1.0       # graph clock, not the FCU's boot clock
    # the rate comes from the FCU's sample stamps (exactly 2.5 ms apart), not from arrival times; a
    # sample lost on a loaded machine (a 5 ms step between stamps) lowers it, and the check then
    # follows the node's own filter over the stamps that arrived (ci-under-load once saw 390 Hz)
    rate = node.fcu_state().imu_rate_hz
    d = np.diff(stamps[-400:])
    if np.all(np.abs(d - 0.0025) < 2e-4):
        assert rate == pytest.approx(400.0, rel=1e-3)
    else:
        est = C.RateEstimator()
        for t in stamps[-400:]:
            est.update(t)
        assert rate == pytest.approx(est.rate_hz, rel=0.02) and abs(rate - 400.0) < 40.0, (rate, est.rate_hz)


def test_no_imu_sample_lost_after_an_executor_stall(rig, ros):
    # a slow callback elsewhere in the process stalls the executor; the backlog must reach a
    # subscriber on the same executor (QOS_STREAM keeps 20) without overflowing its history
    node, peer = rig.start()
    assert ros.spin_until(lambda: len(rig.imu) > 20, 15)
    ros.spin_for(0.1)
    n0, s0 = len(rig.imu), peer.imu_sent
    time.sleep(0.3)
    s1 = peer.imu_sent
    assert s1 - s0 > 60
    assert ros.spin_until(lambda: len(rig.imu) - n0 >= s1 - s0, 3), (len(rig.imu) - n0, s1 - s0)


def test_sim_time_stamps_and_freshness_follow_clock(rig, ros):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    node, peer = rig.start({"use_sim_time": True, "output_mode": "motors"})
    pub = rig.probe.create_publisher(Clock, "/clock", 10)
    t_sim = 1000.0
    for _ in range(30):
        pub.publish(Clock(clock=Time(sec=int(t_sim))))
        ros.spin_for(0.02)
    n = len(rig.imu)
    assert ros.spin_until(lambda: len(rig.imu) > n + 20, 15)
    assert rig.imu[-1].header.stamp.sec == 1000          # graph (sim) time, not wall time
    # a setpoint stamped in sim time is fresh; one stamped in wall time is "from the future"
    m = MotorCommands()
    m.header.stamp = Time(sec=1000, nanosec=0)
    m.thrust_n = [1.0] * 6
    rig.pub_mot.publish(m)
    assert ros.spin_until(lambda: peer.snapshot("actuator_targets"), 15)
    assert peer.snapshot("actuator_targets")[0].msg.time_usec == 1_000_000_000
    m.header.stamp = rig.now().to_msg()      # the probe has no sim time: a wall-clock stamp
    rig.pub_mot.publish(m)
    assert ros.spin_until(lambda: node.diag.counters.get("setpoints_future", 0) == 1, 15)


def test_battery_and_fcu_state(rig, ros):
    node, peer = rig.start(voltage_v=15.6)
    assert ros.spin_until(lambda: rig.bat and any(s.mode == "POSCTL" for s in rig.state), 15)
    b = rig.bat[-1]
    assert b.voltage == pytest.approx(15.6, abs=0.01) and len(b.cell_voltage) == 4
    assert b.current == pytest.approx(-12.3) and b.percentage == pytest.approx(0.73)
    assert b.temperature == pytest.approx(25.0)
    s = rig.state[-1]
    assert s.connected and not s.armed and s.output_mode == "none" and s.rx_messages > 0
    assert node.voltage.get(time.monotonic()) == (pytest.approx(15.6, abs=0.01), True)


def test_sys_status_used_when_no_battery_status(rig, ros):
    node, peer = rig.start(voltage_v=14.8, send_battery=False)
    assert ros.spin_until(lambda: rig.bat, 15)
    assert rig.bat[-1].voltage == pytest.approx(14.8) and list(rig.bat[-1].cell_voltage) == []


# ------------------------------------------------------------------------------------------ arming

def test_arm_enters_offboard_then_controllers_stop_and_px4_failsafe_takes_over(rig, ros):
    node, peer = rig.start()                              # PX4's own failsafe (land_on_stale: below)
    rig.stream_attitude()
    ros.spin_for(0.2)
    res = rig.call(rig.arm_client, Arm.Request(arm=True))
    assert res.success, res.message
    assert peer.state.armed and peer.mode == "OFFBOARD"
    assert ros.spin_until(lambda: rig.state and rig.state[-1].armed and rig.state[-1].mode == "OFFBOARD"
                          and rig.state[-1].output_mode == "attitude", 5)
    # the controllers stop: the node stops streaming, the FCU's own offboard-loss failsafe switches to hold
    rig.stop_stream()
    assert ros.spin_until(lambda: peer.mode == "AUTO.LOITER", 15)
    n = len(peer.snapshot("attitude_targets"))
    ros.spin_for(0.3)
    assert len(peer.snapshot("attitude_targets")) == n            # nothing more is sent
    assert ros.spin_until(lambda: rig.state[-1].mode == "AUTO.LOITER" and rig.state[-1].output_mode == "none", 15)
    assert ros.spin_until(lambda: any("streaming stopped" in t for t in rig.diag_texts()), 15)
    assert ros.spin_until(lambda: any("FCU: Offboard lost" in t for t in rig.diag_texts()), 15)
    res = rig.call(rig.arm_client, Arm.Request(arm=False))
    assert res.success and not peer.state.armed


def test_controllers_that_stop_make_the_link_ask_px4_to_land(rig, ros):
    """land_on_stale: when the setpoints stop in OFFBOARD while armed, the node asks for AUTO.LAND at once
    instead of holding the last setpoint until PX4's COM_OF_LOSS_T (graph faults, issue 19)."""
    node, peer = rig.start({"land_on_stale": True})
    rig.stream_attitude()
    ros.spin_for(0.2)
    assert rig.call(rig.arm_client, Arm.Request(arm=True)).success and peer.mode == "OFFBOARD"
    rig.stop_stream()
    assert ros.spin_until(lambda: peer.mode == "AUTO.LAND", 15), peer.mode
    assert ros.spin_until(lambda: any("AUTO.LAND requested" in t for t in rig.diag_texts()), 15)
    assert not any("FCU: Offboard lost" in t for t in rig.diag_texts())   # before PX4's own timeout


def test_offboard_refused_without_setpoint_stream(rig, ros):
    node, peer = rig.start()
    res = rig.call(rig.arm_client, Arm.Request(arm=True))
    assert not res.success and "setpoint" in res.message and not peer.state.armed
    res = rig.call(rig.offboard_client, SetBool.Request(data=True))
    assert not res.success and peer.mode == "POSCTL"
    # with a stream, the mode service works; false goes to hold
    rig.stream_attitude()
    ros.spin_for(0.2)
    assert rig.call(rig.offboard_client, SetBool.Request(data=True)).success and peer.mode == "OFFBOARD"
    assert rig.call(rig.offboard_client, SetBool.Request(data=False)).success and peer.mode == "AUTO.LOITER"


def test_no_arming_when_px4_drops_out_of_offboard_during_the_request(rig, ros):
    node, peer = rig.start()
    peer.drop_offboard_after_accept = True
    rig.stream_attitude()
    ros.spin_for(0.2)
    res = rig.call(rig.arm_client, Arm.Request(arm=True))
    assert not res.success and "AUTO.LOITER" in res.message, res.message
    assert not peer.state.armed
    arms = [r for r in peer.snapshot("commands") if r.msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms == []


def test_arm_retries_lost_commands_then_times_out(rig, ros):
    node, peer = rig.start({"offboard_on_arm": False, "command_retries": 3})
    peer.drop_commands[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = 2
    res = rig.call(rig.arm_client, Arm.Request(arm=True))
    assert res.success and peer.state.armed
    arms = [r for r in peer.snapshot("commands") if r.msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arms) == 3 and [r.msg.confirmation for r in arms] == [0, 1, 2]
    assert node.diag.counters["command_retries"] == 2
    peer.drop_commands[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = 100
    res = rig.call(rig.arm_client, Arm.Request(arm=False))
    assert not res.success and "no COMMAND_ACK after 4 attempts" in res.message and peer.state.armed
    assert node.diag.counters["command_timeouts"] == 1
    # the IMU kept flowing while the service waited (the executor was never blocked)
    n = len(rig.imu)
    ros.spin_for(0.2)
    assert len(rig.imu) > n


def test_arm_denied_is_reported_with_the_fcu_statustext(rig, ros):
    node, peer = rig.start({"offboard_on_arm": False})
    peer.deny_arm = True
    res = rig.call(rig.arm_client, Arm.Request(arm=True))
    assert not res.success and "DENIED" in res.message
    assert ros.spin_until(lambda: any("FCU: Arming denied" in t for t in rig.diag_texts()), 15)
    res = rig.call(rig.arm_client, Arm.Request(arm=True, force=True))   # force = PX4's 21196 magic
    assert res.success and peer.state.armed


# ------------------------------------------------------------------------------------------ outputs

def test_attitude_mode_sends_px4_attitude_and_voltage_compensated_thrust(rig, ros):
    node, peer = rig.start(voltage_v=15.2)
    assert ros.spin_until(lambda: node.voltage.get(time.monotonic())[1], 15)
    q_wb = Q.from_euler(0.1, -0.2, 1.0)
    m = rig.attitude(q_wb=q_wb, thrust_n=20.0, w_b=(0.1, 0.2, 0.3))
    assert ros.spin_until(lambda: peer.snapshot("attitude_targets"), 15)
    a = peer.snapshot("attitude_targets")[0].msg
    assert a.type_mask == 7 and a.target_system == 1 and a.target_component == 1
    assert np.allclose(a.q, C.px4_q_from_enu_flu(q_wb), atol=1e-6)
    c152, _ = C.collective_thrust_command(20.0, 15.2, Vehicle())
    assert a.thrust == pytest.approx(c152, abs=1e-6)
    assert a.time_boot_ms == (m.header.stamp.sec * 1000 + m.header.stamp.nanosec // 1_000_000) & 0xFFFFFFFF
    # PX4 angles: roll same, pitch and yaw as NED/FRD
    r, p, y = Q.to_euler(np.array([a.q[1], a.q[2], a.q[3], a.q[0]]))
    assert (r, p, y) == pytest.approx((0.1, 0.2, math.pi / 2 - 1.0), abs=1e-5)
    # feed-forward rates in FRD
    rig.attitude(q_wb=q_wb, thrust_n=20.0, w_b=(0.1, 0.2, 0.3), use_rates=True)
    assert ros.spin_until(lambda: peer.snapshot("attitude_targets")[-1].msg.type_mask == 0, 15)
    a = peer.snapshot("attitude_targets")[-1].msg
    assert (a.body_roll_rate, a.body_pitch_rate, a.body_yaw_rate) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
    # a fuller battery needs a smaller command for the same thrust (Fig 3.4)
    peer.voltage_v = 16.4
    assert ros.spin_until(lambda: abs(node.voltage.get(time.monotonic())[0] - 16.4) < 0.01, 15)
    rig.attitude(q_wb=q_wb, thrust_n=20.0)
    c164, _ = C.collective_thrust_command(20.0, 16.4, Vehicle())
    assert c164 < c152 - 0.01
    assert ros.spin_until(lambda: abs(peer.snapshot("attitude_targets")[-1].msg.thrust - c164) < 1e-6, 15)
    # a NaN thrust (a controller bug) is rejected, never sent as some default thrust
    n = len(peer.snapshot("attitude_targets"))
    rig.attitude(q_wb=q_wb, thrust_n=math.nan)
    assert ros.spin_until(lambda: node.diag.counters.get("rejected_setpoints", 0) == 1, 15)
    assert all(r.msg.thrust == pytest.approx(c164, abs=1e-6) for r in peer.snapshot("attitude_targets")[n:])


def test_motor_mode_sends_mapped_commands_with_a_reversed_motor(rig, ros):
    node, peer = rig.start({"output_mode": "motors"}, voltage_v=15.2)
    assert ros.spin_until(lambda: node.voltage.get(time.monotonic())[1], 15)
    f = [3.0, 2.5, -2.0, 3.0, 3.2, 2.8]
    m = rig.motors(f)
    rig.attitude()                                   # wrong mode: ignored, counted
    assert ros.spin_until(lambda: peer.snapshot("actuator_targets"), 15)
    a = peer.snapshot("actuator_targets")[0].msg
    assert a.group_mlx == 0 and a.target_system == 1
    assert a.time_usec == m.header.stamp.sec * 1_000_000 + m.header.stamp.nanosec // 1000
    expect = C.motor_controls(f, 15.2, Vehicle().propulsion, node.p.motor_to_output)
    assert np.allclose(a.controls, expect.controls, atol=1e-6)
    mapping = node.p.motor_to_output
    assert a.controls[mapping[2]] < 0 and sum(1 for c in a.controls[:6] if c < 0) == 1
    assert a.controls[6] == a.controls[7] == 0.0
    # what PX4 would produce from these commands is the requested thrust, per motor (eq 2.8/2.9)
    prop = Vehicle().propulsion
    assert np.allclose([prop.thrust_from_command(a.controls[mapping[i]], 15.2) for i in range(6)], f, atol=1e-4)
    assert ros.spin_until(lambda: node.diag.counters.get("ignored_attitude_setpoints", 0) >= 1, 2)
    assert not peer.snapshot("attitude_targets")


def test_each_fresh_setpoint_is_forwarded_then_repeated_then_stopped(rig, ros):
    node, peer = rig.start({"output_mode": "motors", "max_command_age_s": 0.4})
    stamps = []
    for k in range(15):
        m = rig.motors([1.0 + 0.1 * k] * 6)
        stamps.append(m.header.stamp.sec * 1_000_000 + m.header.stamp.nanosec // 1000)
        ros.spin_for(0.005)
    assert ros.spin_until(lambda: {r.msg.time_usec for r in peer.snapshot("actuator_targets")} >= set(stamps), 15)
    # keep-alive: the last fresh setpoint is repeated while it is young enough ...
    assert ros.spin_until(lambda: sum(r.msg.time_usec == stamps[-1] for r in peer.snapshot("actuator_targets")) >= 3, 15)
    # ... and never once it is older than max_command_age_s
    assert ros.spin_until(lambda: not node.gate.streaming, 15)
    n = len(peer.snapshot("actuator_targets"))
    ros.spin_for(0.3)
    assert len(peer.snapshot("actuator_targets")) == n
    assert node.fcu_state().output_mode == "none" and node.fcu_state().stale_commands_dropped >= 1


def test_stale_and_future_setpoints_are_never_sent(rig, ros):
    node, peer = rig.start({"output_mode": "motors"})
    from rclpy.duration import Duration
    rig.motors([2.0] * 6, stamp=rig.now() - Duration(seconds=1.0))
    rig.motors([2.0] * 6, stamp=rig.now() + Duration(seconds=1.0))
    assert ros.spin_until(lambda: node.diag.counters.get("setpoints_stale", 0) == 1
                          and node.diag.counters.get("setpoints_future", 0) == 1, 5)
    ros.spin_for(0.2)
    assert not peer.snapshot("actuator_targets")
    assert node.fcu_state().stale_commands_dropped == 2


# ------------------------------------------------------------------------------------------ link

def test_link_loss_is_reported_and_the_link_recovers(rig, ros):
    node, peer = rig.start({"heartbeat_timeout_s": 0.5, "reconnect_period_s": 0.3})
    assert ros.spin_until(lambda: rig.state and rig.state[-1].connected, 15)
    peer.silent = True
    assert ros.spin_until(lambda: rig.state and not rig.state[-1].connected, 15)
    assert ros.spin_until(lambda: any("FCU link lost" in t for t in rig.diag_texts()), 15)
    assert ros.spin_until(lambda: node.link.reconnects >= 1, 15)
    assert rig.call(rig.arm_client, Arm.Request(arm=True)).success is False
    peer.silent = False
    assert ros.spin_until(lambda: rig.state[-1].connected, 15)
    n = len(rig.imu)
    assert ros.spin_until(lambda: len(rig.imu) > n + 50, 15)


def test_node_as_udpout_client(rig, ros):
    node, peer = rig.start(node_udpout=True)
    assert ros.spin_until(lambda: len(rig.imu) > 50, 15)
    assert ros.spin_until(lambda: peer.snapshot("heartbeats"), 15)
    hb = peer.snapshot("heartbeats")[-1].msg
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and hb.get_srcComponent() == 191


def test_malformed_input_never_stops_the_node(rig, ros):
    node, peer = rig.start({"output_mode": "motors"})
    assert ros.spin_until(lambda: len(rig.imu) > 10, 15)
    rnd = random.Random(7)
    good = [peer.conn.mav.highres_imu_encode(k, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(peer.conn.mav)
            for k in range(20)]
    good += [peer.conn.mav.heartbeat_encode(2, 12, 129, 6 << 16, 4).pack(peer.conn.mav)]
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = int(node.p.url.rsplit(":", 1)[1])
    try:
        for i in range(300):
            kind = i % 4
            if kind == 0:                                      # garbage bytes
                data = os.urandom(rnd.randint(1, 400))
            elif kind == 1:                                    # bit-flipped valid frame
                b = bytearray(rnd.choice(good))
                for _ in range(rnd.randint(1, 3)):
                    b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
                data = bytes(b)
            elif kind == 2:                                    # random frames with a MAVLink 2 start byte
                data = bytes([0xFD, rnd.randint(0, 255), 0, 0, rnd.randint(0, 255), 1, 1]) + os.urandom(rnd.randint(0, 260))
            else:                                              # truncated frames
                g = rnd.choice(good)
                data = g[:rnd.randint(1, len(g) - 1)]
            peer.send_raw(data)
            intruder.sendto(data, ("127.0.0.1", port))
            if i % 25 == 0:
                ros.spin_for(0.01)     # a flood, but not one that overflows the socket buffer
        ros.spin_for(0.1)
        # well-formed but semantically bad frames: NaN IMU, zero quaternion, absurd battery
        peer.send("highres_imu", 1, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        peer.send("attitude_quaternion", 1, 0, 0, 0, 0, 0, 0, 0)
        peer.send("battery_status", 0, 0, 0, 0, [60000] * 10, 0, 0, 0, 0)
        peer.send("command_ack", 999, 0, 0, 0, 1, 191)
        # and from the ROS side: NaN thrust, wrong sizes cannot be published, so NaN and inf
        rig.motors([math.nan, 1, 1, 1, 1, 1])
        rig.motors([math.inf] * 6)
        ros.spin_for(0.5)
    finally:
        intruder.close()
    assert node.link.thread.is_alive()
    n = len(rig.imu)
    assert ros.spin_until(lambda: len(rig.imu) > n + 50, 15)             # still publishing
    assert all(math.isfinite(m.linear_acceleration.x) for m in rig.imu)
    c = node.diag.counters
    assert node.link.rx_errors > 50 and c.get("rejected_imu") == 1 and c.get("rejected_attitude") == 1
    assert c.get("rejected_battery") == 1 and c.get("rejected_setpoints") == 2
    assert c.get("unexpected_acks") == 1
    assert not peer.snapshot("actuator_targets")
    assert ros.spin_until(lambda: rig.node_values().get("rx_errors", "0") != "0", 15)   # reported
    assert ros.spin_until(lambda: rig.state[-1].rx_errors > 50 and rig.state[-1].connected, 15)
    # the node still talks to the real FCU, not to the intruder
    h = len(peer.snapshot("heartbeats"))
    assert ros.spin_until(lambda: len(peer.snapshot("heartbeats")) > h, 15)


def test_arm_and_offboard_on_a_multithreaded_executor(ros):
    # the services are coroutines in their own callback group: with several executor threads the
    # ACK handling and the service run concurrently (state under one lock)
    import threading as th

    from rclpy.executors import MultiThreadedExecutor
    port = free_port()
    # land_on_stale off: this is about the services; a probe's stream that stalls under load must not land it.
    # max_command_age_s 1 s: the probe's setpoints come through a MultiThreadedExecutor that also runs the
    # node's callbacks, and it delayed them past the default 0.25 s in 1 of 4 runs on an idle host (the
    # stream then stopped and the peer left OFFBOARD, as PX4 would): staleness has its own tests above
    node = MavlinkNode(overrides={"url": f"udpin:127.0.0.1:{port}", "command_timeout_s": 0.3, "land_on_stale": False,
                                  "max_command_age_s": 1.0}, context=ros.context)
    probe = __import__("rclpy").create_node("mt_probe", context=ros.context)
    ex = MultiThreadedExecutor(num_threads=3, context=ros.context)
    ex.add_node(node)
    ex.add_node(probe)
    stop = th.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)
    spinner = th.Thread(target=spin, daemon=True)
    # an offboard-loss time of 2 s (PX4's COM_OF_LOSS_T, 1 s by default, is a parameter) rather than the peer's
    # stricter 0.5 s: this test is about the services on several executor threads; a stall of the test
    # process's stream left OFFBOARD for AUTO.LOITER (session 11; session 13: 1 s, with the 0.25 s command
    # age), which is PX4's rule working, not the handshake failing
    peer = Px4LikePeer(f"udpout:127.0.0.1:{port}", offboard_loss_s=2.0).start()
    pub = probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)

    def send():
        m = AttitudeThrust()
        m.header.stamp = probe.get_clock().now().to_msg()
        m.q_wb.w, m.thrust_n = 1.0, 10.0
        pub.publish(m)
    probe.create_timer(0.02, send)
    cli = probe.create_client(Arm, topics.SRV_ARM)
    spinner.start()
    try:
        assert cli.wait_for_service(timeout_sec=5)
        end = time.monotonic() + 5
        # PX4 (the peer) refuses OFFBOARD until setpoints reach it: wait for them there, not only at the node
        while not (node.monitor.connected and node.gate.fresh(node.now_s()) and len(peer.state.attitude_targets) >= 5) \
                and time.monotonic() < end:
            time.sleep(0.02)
        peer.drop_commands[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = 1     # one retry on the way
        fut = cli.call_async(Arm.Request(arm=True))
        end = time.monotonic() + 10
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.02)
        assert fut.done() and fut.result().success, fut.result() if fut.done() else "no answer"
        assert peer.state.armed and peer.mode == "OFFBOARD"
    finally:
        stop.set()
        spinner.join(3)
        peer.close()
        node.close()
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        probe.destroy_node()
