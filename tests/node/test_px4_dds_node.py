"""px4_dds node against a small PX4-like /fmu peer over real DDS (an rclpy node in the test plays the
uXRCE-DDS agent's side: VehicleStatus, SensorCombined, VehicleAttitude, BatteryStatus out; commands
answered with VehicleCommandAck, OFFBOARD only with a live OffboardControlMode heartbeat)."""
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from px4_msgs.msg import (ActuatorMotors, BatteryStatus, OffboardControlMode, SensorCombined, VehicleAttitude,
                          VehicleAttitudeSetpoint, VehicleCommand, VehicleCommandAck, VehicleStatus)
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import BatteryState, Imu

from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, s_to_stamp
from safemav.mavlink import core as MC
from safemav.px4_dds import core as C
from safemav.px4_dds.node import QOS_PX4_IN, QOS_PX4_OUT, Px4DdsNode


class Px4Peer:
    """PX4's side of the agent, as far as the link needs it (not a simulator)."""

    def __init__(self, ros, sensor_hz=100.0):
        self.n = ros.node("px4_peer")
        self.t_us = 5_000_000                     # PX4 boot clock
        self.nav_state, self.armed = 2, False     # POSCTL, disarmed
        self.motors, self.ocm, self.cmds, self.attsp = [], [], [], []
        self.refuse_arm = False
        self.gyro_frd, self.acc_frd = [0.1, 0.2, 0.3], [0.0, 0.0, -9.81]
        qo, qi = QOS_PX4_OUT, QOS_PX4_IN
        self.p_status = self.n.create_publisher(VehicleStatus, "/fmu/out/vehicle_status", qo)
        self.p_sensor = self.n.create_publisher(SensorCombined, "/fmu/out/sensor_combined", qo)
        self.p_att = self.n.create_publisher(VehicleAttitude, "/fmu/out/vehicle_attitude", qo)
        self.p_bat = self.n.create_publisher(BatteryStatus, "/fmu/out/battery_status", qo)
        self.p_ack = self.n.create_publisher(VehicleCommandAck, "/fmu/out/vehicle_command_ack", qo)
        self.n.create_subscription(ActuatorMotors, "/fmu/in/actuator_motors", self.motors.append, qi)
        self.n.create_subscription(OffboardControlMode, "/fmu/in/offboard_control_mode", self._on_ocm, qi)
        self.n.create_subscription(VehicleAttitudeSetpoint, "/fmu/in/vehicle_attitude_setpoint", self.attsp.append, qi)
        self.n.create_subscription(VehicleCommand, "/fmu/in/vehicle_command", self._on_cmd, qi)
        self.t_ocm = None
        self.n.create_timer(1.0 / sensor_hz, self._sensor)
        self.n.create_timer(0.2, self._status)

    def now_s(self):
        return self.n.get_clock().now().nanoseconds * 1e-9

    def _on_ocm(self, m):
        self.ocm.append(m)
        self.t_ocm = self.now_s()

    def sensor(self, gyro=None, acc=None, t_us=None):
        self.t_us = self.t_us + 10_000 if t_us is None else t_us
        m = SensorCombined(timestamp=self.t_us)
        m.gyro_rad = list(self.gyro_frd if gyro is None else gyro)
        m.accelerometer_m_s2 = list(self.acc_frd if acc is None else acc)
        self.p_sensor.publish(m)

    def _sensor(self):
        self.sensor()
        a = VehicleAttitude(timestamp=self.t_us, timestamp_sample=self.t_us)
        a.q = [1.0, 0.0, 0.0, 0.0]                 # level, nose north
        self.p_att.publish(a)

    def _status(self):
        s = VehicleStatus(timestamp=self.t_us, nav_state=self.nav_state, arming_state=2 if self.armed else 1)
        self.p_status.publish(s)
        b = BatteryStatus(timestamp=self.t_us, connected=True, voltage_v=15.0, current_a=10.0, remaining=0.7,
                          cell_count=4, temperature=math.nan)
        b.voltage_cell_v = [3.75] * 4 + [0.0] * 10
        self.p_bat.publish(b)

    def heartbeat_live(self):
        return self.t_ocm is not None and self.now_s() - self.t_ocm < 0.5

    def _on_cmd(self, m):
        self.cmds.append(m)
        res = 0
        if m.command == 176:
            if int(m.param2) == 6:
                if self.heartbeat_live():
                    self.nav_state = 14
                else:
                    res = 1                        # PX4: no offboard signal → temporarily rejected
            else:
                self.nav_state = 4
        elif m.command == 400:
            if self.refuse_arm and m.param2 != 21196.0:
                res = 1
            else:
                self.armed = m.param1 > 0.5
        ack = VehicleCommandAck(timestamp=self.t_us, command=m.command, result=res,
                                target_system=m.source_system, target_component=m.source_component)
        self.p_ack.publish(ack)
        self._status()


class Rig:
    def __init__(self, ros, overrides=None):
        self.ros = ros
        self.peer = Px4Peer(ros)
        ov = {"link_timeout_s": 1.0, "command_timeout_s": 0.5, "voltage_filter_tau_s": 0.0}
        ov.update(overrides or {})
        self.node = ros.add(Px4DdsNode(overrides=ov, context=ros.context))
        self.probe = ros.node("probe")
        self.imu, self.bat, self.state, self.diag = [], [], [], []
        self.probe.create_subscription(Imu, topics.IMU, self.imu.append, QOS_STREAM)
        self.probe.create_subscription(BatteryState, topics.BATTERY, self.bat.append, 10)
        self.probe.create_subscription(FcuState, topics.FCU_STATE, self.state.append, QOS_LATCHED)
        self.probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diag.append, 100)
        self.pub_mot = self.probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
        self.pub_att = self.probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
        self.arm = self.probe.create_client(Arm, topics.SRV_ARM)
        self.thrust = np.array([3.0, -1.5, 3.0, 3.0, 2.0, 3.0])
        self.streaming = False
        self.probe.create_timer(0.01, self._stream)
        assert ros.spin_until(lambda: self.node.monitor.connected and self.node.mode == "POSCTL", 15)

    def motor_msg(self, thrust, stamp_s=None):
        m = MotorCommands()
        m.header.stamp = s_to_stamp(self.node.now_s() if stamp_s is None else stamp_s)
        m.thrust_n = [float(x) for x in thrust]
        return m

    def _stream(self):
        if self.streaming:
            self.pub_mot.publish(self.motor_msg(self.thrust))

    def call(self, req, timeout=10.0):
        return self.ros.call(self.arm, req, timeout)


def test_sensors_battery_and_state_over_dds(ros):
    rig = Rig(ros)
    assert ros.spin_until(lambda: len(rig.imu) >= 20 and rig.bat and rig.state and rig.state[-1].connected, 15)
    m = rig.imu[-1]
    # FRD gyro (0.1, 0.2, 0.3) → FLU (0.1, -0.2, -0.3); specific force up in FLU
    assert (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) == pytest.approx((0.1, -0.2, -0.3))
    assert m.linear_acceleration.z == pytest.approx(9.81, abs=1e-5)
    # PX4's identity attitude (level, nose north) is yaw +90 deg in ENU
    assert m.orientation_covariance[0] > 0
    assert (m.orientation.z, m.orientation.w) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)), abs=1e-6)
    # stamps follow PX4's sample clock: 10 ms apart however the transport delayed them
    dts = np.diff([x.header.stamp.sec + 1e-9 * x.header.stamp.nanosec for x in rig.imu[-10:]])
    assert np.all(dts > 0) and np.median(dts) == pytest.approx(0.01, abs=1e-6)
    b = rig.bat[-1]
    assert b.voltage == pytest.approx(15.0) and b.current == pytest.approx(-10.0) and len(b.cell_voltage) == 4
    assert rig.state[-1].mode == "POSCTL" and not rig.state[-1].armed


def test_motors_reach_px4_with_order_signs_and_heartbeat(ros):
    order = list(MC.PX4_HEXA_X_ORDER)
    rig = Rig(ros, {"motor_to_output": order, "ca_r_rev": 0b111111})
    rig.streaming = True
    assert ros.spin_until(lambda: len(rig.peer.motors) >= 20 and len(rig.peer.ocm) >= 3, 15)
    ocm = rig.peer.ocm[-1]
    assert ocm.direct_actuator and not (ocm.attitude or ocm.thrust_and_torque or ocm.position)
    a = rig.peer.motors[-1]
    assert a.reversible_flags == 0b111111
    f_back = C.motor_thrusts_from_actuator(list(a.control), rig.node.voltage.get(rig.node.now_s())[0],
                                           rig.node.p.vehicle.propulsion, order)
    assert f_back == pytest.approx(rig.thrust, rel=1e-5, abs=1e-5)
    assert a.control[order[1]] < 0                 # safemav motor 2 reversed → its PX4 motor negative
    assert all(math.isnan(c) for c in a.control[6:])
    # arm: OFFBOARD first (accepted: the heartbeat is live), then arming, both by acks
    r = rig.call(Arm.Request(arm=True, force=False))
    assert r.success, r.message
    assert ros.spin_until(lambda: rig.node.mode == "OFFBOARD" and rig.node.armed, 5)
    cmds = [c.command for c in rig.peer.cmds]
    assert cmds[:2] == [176, 400] and all(c.from_external and c.source_component == 191 for c in rig.peer.cmds)
    # loss of the stream: heartbeat and motors stop within max_command_age_s (+ a margin)
    rig.streaming = False
    ros.spin_for(0.6)
    n_ocm, n_mot = len(rig.peer.ocm), len(rig.peer.motors)
    ros.spin_for(0.6)
    assert len(rig.peer.ocm) == n_ocm and len(rig.peer.motors) == n_mot
    assert rig.node.diag.counters.get("streaming_stops", 0) >= 1


def test_arm_refused_without_stream(ros):
    rig = Rig(ros)
    r = rig.call(Arm.Request(arm=True, force=False))
    assert not r.success and "no fresh setpoint" in r.message and not rig.peer.cmds


def test_arm_refusal_by_px4_comes_back_in_the_ack(ros):
    rig = Rig(ros, {"offboard_on_arm": False})
    rig.peer.refuse_arm = True
    r = rig.call(Arm.Request(arm=True, force=False))
    assert not r.success and "TEMPORARILY_REJECTED" in r.message and not rig.peer.armed
    assert [c.command for c in rig.peer.cmds] == [400]
    r = rig.call(Arm.Request(arm=True, force=True))            # PX4's force magic goes through
    assert r.success and rig.peer.armed and rig.peer.cmds[-1].param2 == 21196.0


def test_bad_input_is_rejected_and_counted(ros):
    rig = Rig(ros)
    n = rig.node
    rig.pub_mot.publish(rig.motor_msg([1.0, 1.0, math.nan, 1.0, 1.0, 1.0]))
    rig.pub_mot.publish(rig.motor_msg([1.0] * 6, stamp_s=n.now_s() - 5.0))          # stale
    rig.pub_mot.publish(rig.motor_msg([1.0] * 6, stamp_s=n.now_s() + 5.0))          # from the future
    bad = AttitudeThrust()
    bad.q_wb.w = math.nan
    rig.pub_att.publish(bad)                                                        # wrong mode and NaN
    assert ros.spin_until(lambda: n.diag.counters.get("rejected_setpoints", 0) >= 1
                          and n.diag.counters.get("setpoints_stale", 0) >= 1
                          and n.diag.counters.get("setpoints_future", 0) >= 1, 10)
    assert not rig.peer.motors                       # none of them reached PX4
    n_imu = n.diag.counters.get("imu_published", 0)
    rig.peer.sensor(gyro=[math.nan, 0.0, 0.0])
    rig.peer.sensor(t_us=rig.peer.t_us - 5_000)      # out of order
    assert ros.spin_until(lambda: n.diag.counters.get("rejected_imu", 0) >= 1
                          and n.diag.counters.get("rejected_imu_out_of_order", 0) >= 1, 10)
    assert n.diag.counters.get("imu_published", 0) >= n_imu    # the node kept running
    assert ros.spin_until(lambda: any(kv.key == "rejected_setpoints" for a in rig.diag for s in a.status
                                      for kv in s.values), 5)


def test_attitude_mode_sends_px4_attitude_setpoint(ros):
    rig = Rig(ros, {"output_mode": "attitude"})
    m = AttitudeThrust()
    m.header.stamp = s_to_stamp(rig.node.now_s())
    m.q_wb.z, m.q_wb.w = math.sqrt(0.5), math.sqrt(0.5)       # level, nose north
    m.thrust_n = 18.0
    rig.pub_att.publish(m)
    assert ros.spin_until(lambda: rig.peer.attsp and rig.peer.ocm, 10)
    sp = rig.peer.attsp[0]
    assert list(sp.q_d) == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)
    c, _ = MC.collective_thrust_command(18.0, 15.0, rig.node.p.vehicle)
    assert sp.thrust_body[2] == pytest.approx(-c, rel=1e-5) and sp.thrust_body[0] == 0.0
    assert rig.peer.ocm[-1].attitude and not rig.peer.ocm[-1].direct_actuator
