"""px4_dds node: the graph's link to PX4 over uXRCE-DDS (px4_msgs), beside the MAVLink node (issue 21).

``python -m safemav.px4_dds.node`` (node name ``px4_dds``). It gives the graph what the MAVLink node
gives — ``/imu``, ``/fcu/attitude``, ``/battery``, ``/fcu/state``, ``/diagnostics``, the ``/fcu/arm``
and ``/fcu/offboard`` services, and takes ``/motor_commands``, ``/attitude_setpoint`` and (wrench mode)
``/control/wrench`` — with the same QoS, and speaks PX4's topics (``core.px4_topic``):

* out of PX4: ``sensor_combined`` → /imu (FLU; the orientation from ``vehicle_attitude``),
  ``vehicle_attitude`` (else ``vehicle_odometry``'s q) → /fcu/attitude, ``battery_status`` → /battery
  and the thrust models' voltage, ``vehicle_status`` → armed / mode / link, ``vehicle_command_ack``;
* into PX4: ``offboard_control_mode`` (heartbeat at ``offboard_rate_hz`` while a fresh setpoint
  exists), ``actuator_motors`` | ``vehicle_thrust_setpoint`` + ``vehicle_torque_setpoint`` |
  ``vehicle_attitude_setpoint``, ``vehicle_command``.

Everything that decides is in :mod:`safemav.px4_dds.core` (and the MAVLink link's pure parts it
reuses: frames, thrust models, setpoint gate, command tracker, voltage filter, FCU clock). Like the
MAVLink node it never invents commands: without fresh setpoints the heartbeat and the stream stop
and PX4's offboard-loss failsafe acts. Bad input (NaN, wrong sizes, stale, future or out-of-order
stamps) is rejected and counted on /diagnostics.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import rclpy
from geometry_msgs.msg import QuaternionStamped, WrenchStamped
from px4_msgs.msg import (ActuatorMotors, BatteryStatus, OffboardControlMode, SensorCombined, VehicleAttitude,
                          VehicleAttitudeSetpoint, VehicleCommand, VehicleCommandAck, VehicleOdometry,
                          VehicleStatus, VehicleThrustSetpoint, VehicleTorqueSetpoint)
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import BatteryState, Imu
from std_srvs.srv import SetBool

from safemav.common import topics
from safemav.common.rosnode import (ERROR, OK, QOS_LATCHED, QOS_STREAM, WARN, SafemavNode, run_node, s_to_stamp,
                                    stamp_to_s)
from safemav.mavlink import core as MC

from . import core as C
from .params import Px4DdsParams

FCU_ATTITUDE = "/fcu/attitude"        # as the MAVLink node (safemav.mavlink.node.FCU_ATTITUDE)
SRV_OFFBOARD = "/fcu/offboard"
# What PX4's uXRCE-DDS client offers: best effort (its writers are TRANSIENT_LOCAL, its readers VOLATILE).
QOS_PX4_OUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
QOS_PX4_IN = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


def topic_of(msg_type, direction: str, name: str, namespace: str = "") -> str:
    return C.px4_topic(direction, name, getattr(msg_type, "MESSAGE_VERSION", 0), namespace)


class Px4DdsNode(SafemavNode):
    schema = Px4DdsParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("px4_dds", overrides=overrides, **kwargs)
        p: Px4DdsParams = self.p
        ns = p.namespace
        self.monitor = MC.LinkMonitor(p.link_timeout_s)
        self.acks = C.CommandAcks(p.command_timeout_s, p.command_retries, p.source_system, p.source_component)
        self.gate = MC.SetpointGate(p.max_command_age_s, p.max_future_stamp_s)
        self.voltage = MC.VoltageFilter(p.voltage_filter_tau_s, p.voltage_min_v, p.voltage_max_v,
                                        p.battery_timeout_s, p.nominal_voltage_v)
        self.imu_rate = MC.RateEstimator()
        self.time = C.Px4Time(p.imu_stamp, p.px4_timestamps)
        self.imu_order = C.MonotonicStream()
        self._cmd_lock = threading.RLock()
        self._futures: dict[int, Future] = {}
        self._mode_waiters: list = []
        self.armed, self.nav_state, self.mode = False, -1, "UNKNOWN"
        self._attitude = None             # (q_WB, stamp, source)
        self._t_vehicle_attitude = -math.inf
        self._t_last_setpoint_tx = -math.inf
        self._stale = 0
        self.rx = self.tx = self.rx_rejected = 0
        self._last_state_key = None

        self.pub_imu = self.create_publisher(Imu, topics.IMU, QOS_STREAM)
        self.pub_att = self.create_publisher(QuaternionStamped, FCU_ATTITUDE, QOS_STREAM)
        self.pub_bat = self.create_publisher(BatteryState, topics.BATTERY, 10)
        self.pub_state = self.create_publisher(FcuState, topics.FCU_STATE, QOS_LATCHED)
        self.create_subscription(AttitudeThrust, topics.ATTITUDE_SETPOINT, self._on_attitude_setpoint, QOS_STREAM)
        self.create_subscription(MotorCommands, topics.MOTOR_COMMANDS, self._on_motor_commands, QOS_STREAM)
        self.create_subscription(WrenchStamped, topics.WRENCH_CMD, self._on_wrench, QOS_STREAM)

        out = {t: topic_of(t, "out", n, ns) for t, n in (
            (SensorCombined, "sensor_combined"), (VehicleAttitude, "vehicle_attitude"),
            (VehicleOdometry, "vehicle_odometry"), (BatteryStatus, "battery_status"),
            (VehicleStatus, "vehicle_status"), (VehicleCommandAck, "vehicle_command_ack"))}
        self.topics_out = out
        self.create_subscription(SensorCombined, out[SensorCombined], self._rx(self._on_sensor_combined), QOS_PX4_OUT)
        self.create_subscription(VehicleAttitude, out[VehicleAttitude], self._rx(self._on_vehicle_attitude), QOS_PX4_OUT)
        self.create_subscription(VehicleOdometry, out[VehicleOdometry], self._rx(self._on_odometry), QOS_PX4_OUT)
        self.create_subscription(BatteryStatus, out[BatteryStatus], self._rx(self._on_battery), QOS_PX4_OUT)
        self.create_subscription(VehicleStatus, out[VehicleStatus], self._rx(self._on_status), QOS_PX4_OUT)
        self.create_subscription(VehicleCommandAck, out[VehicleCommandAck], self._rx(self._on_ack), QOS_PX4_OUT)
        inn = {t: topic_of(t, "in", n, ns) for t, n in (
            (OffboardControlMode, "offboard_control_mode"), (ActuatorMotors, "actuator_motors"),
            (VehicleThrustSetpoint, "vehicle_thrust_setpoint"), (VehicleTorqueSetpoint, "vehicle_torque_setpoint"),
            (VehicleAttitudeSetpoint, "vehicle_attitude_setpoint"), (VehicleCommand, "vehicle_command"))}
        self.topics_in = inn
        self.pub_ocm = self.create_publisher(OffboardControlMode, inn[OffboardControlMode], QOS_PX4_IN)
        self.pub_motors = self.create_publisher(ActuatorMotors, inn[ActuatorMotors], QOS_PX4_IN)
        self.pub_thrust = self.create_publisher(VehicleThrustSetpoint, inn[VehicleThrustSetpoint], QOS_PX4_IN)
        self.pub_torque = self.create_publisher(VehicleTorqueSetpoint, inn[VehicleTorqueSetpoint], QOS_PX4_IN)
        self.pub_attsp = self.create_publisher(VehicleAttitudeSetpoint, inn[VehicleAttitudeSetpoint], QOS_PX4_IN)
        self.pub_cmd = self.create_publisher(VehicleCommand, inn[VehicleCommand], QOS_PX4_IN)

        # services wait for acks as coroutines on an executor thread of their own (as the MAVLink node)
        self._srv_node = rclpy.create_node(f"{self.get_name()}_services", context=self.context,
                                           start_parameter_services=False)
        self._srv_ex = SingleThreadedExecutor(context=self.context)
        self._srv_ex.add_node(self._srv_node)
        self._srv_node.create_service(Arm, topics.SRV_ARM, self._srv_arm)
        self._srv_node.create_service(SetBool, SRV_OFFBOARD, self._srv_offboard)
        self._srv_stop = threading.Event()
        self._srv_thread = threading.Thread(target=self._spin_services, name="px4dds-services", daemon=True)
        self._srv_thread.start()

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / p.stream_rate_hz, self._keepalive)              # graph clock
        self.create_timer(1.0 / p.offboard_rate_hz, self._heartbeat)            # graph clock
        self.create_timer(0.05, self._poll, clock=steady)
        self.create_timer(1.0 / p.fcu_state_rate_hz, self._publish_state, clock=steady)
        self.diag.set("output_mode", p.output_mode)
        self.diag.set("px4_topics", f"{out[SensorCombined]} ... {inn[VehicleCommand]}")
        self.diag.status(WARN, "waiting for PX4 (/fmu/out)")
        self.get_logger().info(f"PX4 uXRCE-DDS link, output mode {p.output_mode}, {out[VehicleStatus]}")

    # ================================================================== PX4 → graph
    def _rx(self, handler):
        def cb(msg):
            self.rx += 1
            tr = self.monitor.on_heartbeat(time.monotonic())
            if tr is not None:
                self._event(OK, f"PX4 link {tr}")
                self._update_status()
            try:
                handler(msg)
            except Exception as e:        # no input may kill the node
                self.diag.count("handler_errors")
                self.get_logger().warning(f"{type(msg).__name__}: {type(e).__name__}: {e}")
        return cb

    def _reject(self, key: str) -> None:
        self.rx_rejected += 1
        self.diag.count(key)

    def _on_sensor_combined(self, m: SensorCombined) -> None:
        verdict = self.imu_order.offer(m.timestamp)
        if verdict != "ok":
            self._reject(f"rejected_imu_{verdict}")
            return
        try:
            acc, gyro = C.imu_from_sensor_combined(m.gyro_rad, m.accelerometer_m_s2)
        except ValueError:
            self._reject("rejected_imu")
            return
        t_px4 = C.us_to_s(m.timestamp)
        self.imu_rate.update(t_px4)
        stamp = self.time.stamp(t_px4, self.now_s(), "imu")
        out = Imu()
        out.header.stamp = s_to_stamp(stamp)
        out.header.frame_id = self.p.imu_frame_id
        n = self.p.imu_noise
        att = self._attitude
        if att is not None and abs(stamp - att[1]) <= self.p.attitude_timeout_s:
            out.orientation.x, out.orientation.y, out.orientation.z, out.orientation.w = (float(v) for v in att[0])
            ov = n.orientation_variance
            out.orientation_covariance = [ov, 0.0, 0.0, 0.0, ov, 0.0, 0.0, 0.0, ov]
        else:
            out.orientation.w = 1.0
            out.orientation_covariance = [-1.0] + [0.0] * 8
        out.angular_velocity.x, out.angular_velocity.y, out.angular_velocity.z = (float(v) for v in gyro)
        out.linear_acceleration.x, out.linear_acceleration.y, out.linear_acceleration.z = (float(v) for v in acc)
        g, a = n.gyro_variance, n.accel_variance
        out.angular_velocity_covariance = [g, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, g]
        out.linear_acceleration_covariance = [a, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, a]
        self.pub_imu.publish(out)
        self.diag.count("imu_published")

    def _attitude_in(self, q_wxyz, t_us: int, source: str) -> None:
        try:
            q = C.attitude_from_px4(q_wxyz)
        except ValueError:
            self._reject(f"rejected_{source}")
            return
        if int(t_us) <= 0:
            self._reject(f"rejected_{source}_no_timestamp")
            return
        stamp = self.time.stamp(C.us_to_s(t_us), self.now_s(), source)
        self._attitude = (q, stamp, source)
        m = QuaternionStamped()
        m.header.stamp = s_to_stamp(stamp)
        m.header.frame_id = topics.WORLD_FRAME
        m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w = (float(v) for v in q)
        self.pub_att.publish(m)

    def _on_vehicle_attitude(self, m: VehicleAttitude) -> None:
        self._t_vehicle_attitude = time.monotonic()
        self._attitude_in(m.q, m.timestamp_sample or m.timestamp, "attitude")

    def _on_odometry(self, m: VehicleOdometry) -> None:
        self.diag.count("odometry_received")
        # the attitude source only while PX4 sends no vehicle_attitude (its q is the same estimate)
        if time.monotonic() - self._t_vehicle_attitude > 1.0:
            self._attitude_in(m.q, m.timestamp_sample or m.timestamp, "odometry")

    def _on_battery(self, m: BatteryStatus) -> None:
        b = C.battery_from_px4(m.voltage_v, m.current_a, m.remaining, m.temperature, m.voltage_cell_v,
                               m.cell_count, m.connected)
        if b is None or not self.voltage.update(b.voltage_v, self.now_s()):
            self._reject("rejected_battery")
            return
        out = BatteryState()
        out.header.stamp = self.get_clock().now().to_msg()
        out.voltage, out.current, out.percentage, out.temperature = b.voltage_v, b.current_a, b.percentage, b.temperature_c
        out.charge = out.capacity = out.design_capacity = math.nan
        out.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        out.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN
        out.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        out.present = True
        out.cell_voltage = b.cells_v
        out.location = "fcu"
        self.pub_bat.publish(out)
        self.diag.set("voltage_v", f"{self.voltage.get(self.now_s())[0]:.3f}")

    def _on_status(self, m: VehicleStatus) -> None:
        armed = int(m.arming_state) == C.ARMING_STATE_ARMED
        nav = int(m.nav_state)
        changed = armed != self.armed or nav != self.nav_state
        self.armed, self.nav_state, self.mode = armed, nav, C.nav_state_name(nav)
        with self._cmd_lock:
            keep = []
            for name, fut, deadline in self._mode_waiters:
                if name == self.mode and not fut.done():
                    fut.set_result(True)
                elif not fut.done():
                    keep.append((name, fut, deadline))
            self._mode_waiters = keep
        if changed:
            self._event(OK, f"PX4 {'armed' if armed else 'disarmed'}, mode {self.mode}")
            self._update_status()
            self._publish_state()

    def _on_ack(self, m: VehicleCommandAck) -> None:
        with self._cmd_lock:
            kind, pc, accepted = self.acks.on_ack(m.command, m.result, m.target_system, m.target_component,
                                                  self.now_s())
            if kind in ("foreign", "unexpected"):
                self.diag.count(f"acks_{kind}")
                return
            if kind == "done":
                self._finish(pc.command, accepted, C.RESULT_NAMES.get(int(m.result), str(int(m.result))))

    # ================================================================== graph → PX4
    def _stamp_of(self, header, now_s: float) -> float:
        st = header.stamp
        return now_s if (st.sec == 0 and st.nanosec == 0) else stamp_to_s(st)

    def _take(self, kind: str, payload, header) -> None:
        if self.p.output_mode != kind:
            self.diag.count(f"ignored_{kind}_setpoints")
            return
        now = self.now_s()
        stamp = self._stamp_of(header, now)
        verdict = self.gate.offer((kind, stamp, payload), stamp, now)
        if verdict != "send":
            self._stale += 1
            self.diag.count(f"setpoints_{verdict}")
            return
        self._send_setpoint(self.gate.payload, now)

    def _on_motor_commands(self, msg: MotorCommands) -> None:
        f = np.asarray(msg.thrust_n, dtype=float)
        if f.shape != (6,) or not np.all(np.isfinite(f)):
            self.diag.count("rejected_setpoints")
            return
        self._take("motors", f, msg.header)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        m = np.array([msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z], dtype=float)
        t = float(msg.wrench.force.z)
        if not (np.all(np.isfinite(m)) and math.isfinite(t)):
            self.diag.count("rejected_setpoints")
            return
        self._take("wrench", (m, t), msg.header)

    def _on_attitude_setpoint(self, msg: AttitudeThrust) -> None:
        q = np.array([msg.q_wb.x, msg.q_wb.y, msg.q_wb.z, msg.q_wb.w], dtype=float)
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        if not (math.isfinite(n) and 0.5 < n < 1.5 and math.isfinite(msg.thrust_n)):
            self.diag.count("rejected_setpoints")
            return
        self._take("attitude", (q, float(msg.thrust_n)), msg.header)

    def _px4_now_us(self, t_graph: float) -> int | None:
        t = self.time.px4_us(t_graph)
        if t is None:
            self.diag.count("not_sent_no_px4_time")
        return t

    def _send_setpoint(self, payload, now: float) -> None:
        try:
            kind, stamp, data = payload
            ts = self._px4_now_us(now)
            ts_sample = self.time.px4_us(stamp)
            if ts is None:
                return
            ts_sample = ts if ts_sample is None else ts_sample
            v, measured = self.voltage.get(now)
            p = self.p
            if kind == "motors":
                out = C.actuator_motors(data, v, p.vehicle.propulsion, p.motor_to_output, p.ca_r_rev)
                if out.saturated.any():
                    self.diag.count("motor_saturated")
                if out.reverse_blocked.any():
                    self.diag.count("reverse_blocked")
                m = ActuatorMotors(timestamp=ts, timestamp_sample=ts_sample, reversible_flags=out.reversible_flags)
                m.control = out.control
                self.pub_motors.publish(m)
            elif kind == "wrench":
                scale = p.thrust_scale_n if p.thrust_scale_n > 0 else C.full_thrust_n(v, p.vehicle)
                out = C.wrench_setpoint(data[0], data[1], scale, p.torque_scale_nm)
                if out.saturated:
                    self.diag.count("wrench_saturated")
                self.pub_thrust.publish(VehicleThrustSetpoint(timestamp=ts, timestamp_sample=ts_sample,
                                                              xyz=out.thrust_xyz))
                self.pub_torque.publish(VehicleTorqueSetpoint(timestamp=ts, timestamp_sample=ts_sample,
                                                              xyz=out.torque_xyz))
            else:
                out = C.attitude_setpoint(data[0], data[1], v, p.vehicle, p.thrust)
                if out.saturated:
                    self.diag.count("thrust_saturated")
                m = VehicleAttitudeSetpoint(timestamp=ts, yaw_sp_move_rate=0.0, q_d=out.q_d,
                                            thrust_body=out.thrust_body)
                self.pub_attsp.publish(m)
                self.diag.set("thrust_normalized", f"{-out.thrust_body[2]:.4f}")
            self.tx += 1
            self._t_last_setpoint_tx = now
            self.diag.count("setpoints_sent")
            self.diag.set("voltage_source", "measured" if measured else "nominal")
        except Exception as e:
            self.diag.count("handler_errors")
            self.get_logger().warning(f"setpoint: {type(e).__name__}: {e}")

    def _keepalive(self) -> None:
        now = self.now_s()
        payload, tr = self.gate.keepalive(now)
        if tr == "stopped":
            self._stale += 1
            self.diag.count("streaming_stops")
            self._event(WARN if self.mode == "OFFBOARD" else OK,
                        f"no fresh setpoint for {self.p.max_command_age_s} s: heartbeat and stream stopped"
                        + (", PX4 offboard-loss failsafe takes over" if self.mode == "OFFBOARD" else ""))
            self._update_status()
        if payload is None or now - self._t_last_setpoint_tx < 0.9 / self.p.stream_rate_hz:
            return
        self._send_setpoint(payload, now)
        self.diag.count("setpoints_repeated")

    def _heartbeat(self) -> None:
        """OffboardControlMode while a fresh setpoint exists (before and during OFFBOARD)."""
        try:
            now = self.now_s()
            if self.p.output_mode == "none" or not self.gate.fresh(now):
                return
            ts = self._px4_now_us(now)
            if ts is None:
                return
            self.pub_ocm.publish(OffboardControlMode(timestamp=ts, **C.offboard_flags(self.p.output_mode)))
            self.tx += 1
            self.diag.count("offboard_heartbeats")
        except Exception as e:
            self.diag.count("handler_errors")
            self.get_logger().warning(f"heartbeat: {type(e).__name__}: {e}")

    # ================================================================== commands
    def _spin_services(self) -> None:
        while not self._srv_stop.is_set():
            try:
                self._srv_ex.spin_once(timeout_sec=0.1)
            except Exception as e:  # noqa: BLE001
                if self._srv_stop.is_set() or not self.context.ok():
                    return
                self.diag.count("handler_errors")
                self.get_logger().warning(f"service thread: {type(e).__name__}: {e}")

    def _command(self, command: int, params) -> Future:
        fut = Future()
        with self._cmd_lock:
            pc = self.acks.start(command, list(params) + [0.0] * (7 - len(params)), self.now_s())
            if pc is None:
                fut.set_result((False, "busy: the same command is still waiting for its ack"))
                return fut
            if not self.monitor.connected:
                self.acks.cancel(command)
                fut.set_result((False, f"PX4 link {self.monitor.state}"))
                return fut
            self._futures[command] = fut
        self._send_command(pc)
        return fut

    def _send_command(self, pc) -> None:
        p = self.p
        ts = self._px4_now_us(self.now_s()) or 0
        f = C.vehicle_command_fields(pc.command, pc.params, pc.confirmation, p.target_system, p.target_component,
                                     p.source_system, p.source_component)
        self.pub_cmd.publish(VehicleCommand(timestamp=ts, **f))
        self.tx += 1
        self.diag.count("commands_sent")

    def _finish(self, command: int, ok: bool, text: str) -> None:
        with self._cmd_lock:
            fut = self._futures.pop(command, None)
            if fut is not None and not fut.done():
                fut.set_result((ok, text))

    def _wait_mode(self, name: str, timeout_s: float) -> Future:
        fut = Future()
        with self._cmd_lock:
            if self.mode == name:
                fut.set_result(True)
            else:
                self._mode_waiters.append((name, fut, self.now_s() + timeout_s))
        return fut

    async def _enter_offboard(self):
        if self.mode == "OFFBOARD":
            return True, "already OFFBOARD"
        if not self.gate.fresh(self.now_s()):
            return False, "no fresh setpoint stream (PX4 refuses OFFBOARD without the heartbeat)"
        ok, text = await self._command(C.VEHICLE_CMD_DO_SET_MODE, C.set_offboard_params())
        if not ok:
            return ok, text
        if not await self._wait_mode("OFFBOARD", self.p.command_timeout_s):
            return False, f"ack {text} but PX4 reports mode {self.mode}"
        return True, text

    async def _srv_arm(self, req, resp):
        try:
            if req.arm and self.p.offboard_on_arm:
                ok, text = await self._enter_offboard()
                if not ok:
                    resp.success, resp.message = False, f"OFFBOARD: {text}"
                    self._event(WARN, f"arm request ({req.arm}): {resp.message}")
                    return resp
            ok, text = await self._command(C.VEHICLE_CMD_COMPONENT_ARM_DISARM, C.arm_params(req.arm, req.force))
            resp.success, resp.message = bool(ok), f"{'arm' if req.arm else 'disarm'}: {text} (mode {self.mode})"
        except Exception as e:
            resp.success, resp.message = False, f"{type(e).__name__}: {e}"
        self._event(OK if resp.success else WARN, f"arm request ({req.arm}): {resp.message}")
        return resp

    async def _srv_offboard(self, req, resp):
        try:
            if req.data:
                ok, text = await self._enter_offboard()
            else:
                ok, text = await self._command(C.VEHICLE_CMD_DO_SET_MODE, C.set_loiter_params())
            resp.success, resp.message = bool(ok), text
        except Exception as e:
            resp.success, resp.message = False, f"{type(e).__name__}: {e}"
        self._event(OK if resp.success else WARN, f"offboard request ({req.data}): {resp.message}")
        return resp

    # ================================================================== periodic
    def _poll(self) -> None:
        try:
            t = self.now_s()
            with self._cmd_lock:
                actions = self.acks.poll(t)
                for action, pc in actions:
                    if action == "timeout":
                        self.diag.count("command_timeouts")
                        self._finish(pc.command, False, f"no VehicleCommandAck after {pc.attempts} attempts")
                keep = []
                for name, fut, deadline in self._mode_waiters:
                    if t >= deadline:
                        if not fut.done():
                            fut.set_result(False)
                    else:
                        keep.append((name, fut, deadline))
                self._mode_waiters = keep
            for action, pc in actions:
                if action == "resend":
                    self.diag.count("command_retries")
                    self._send_command(pc)
            if self.monitor.poll(time.monotonic()) is not None:
                self._event(ERROR, f"PX4 link lost: nothing on /fmu/out for {self.p.link_timeout_s} s")
                with self._cmd_lock:
                    for cmd in list(self._futures):
                        self.acks.cancel(cmd)
                        self._finish(cmd, False, "PX4 link lost")
                self._update_status()
                self._publish_state()
        except Exception as e:
            self.diag.count("handler_errors")
            self.get_logger().warning(f"poll: {type(e).__name__}: {e}")

    def _update_status(self) -> None:
        if not self.monitor.connected:
            lost = self.monitor.state == "lost"
            self.diag.status(ERROR if lost else WARN, "PX4 link lost" if lost else "waiting for PX4 (/fmu/out)",
                             publish_now=True)
        elif self.p.output_mode != "none" and self.mode == "OFFBOARD" and not self.gate.streaming:
            self.diag.status(WARN, "OFFBOARD without fresh setpoints: heartbeat stopped", publish_now=True)
        else:
            self.diag.status(OK, f"{self.mode}, {'armed' if self.armed else 'disarmed'}", publish_now=True)

    def fcu_state(self) -> FcuState:
        s = FcuState()
        s.header.stamp = self.get_clock().now().to_msg()
        s.connected = self.monitor.connected
        s.armed = self.armed
        s.mode = self.mode
        s.custom_mode = max(self.nav_state, 0)        # PX4 nav_state (no MAVLink custom_mode over DDS)
        s.output_mode = self.p.output_mode if self.gate.fresh(self.now_s()) else "none"
        age = self.monitor.age(time.monotonic())
        s.heartbeat_age_s = age if math.isfinite(age) else -1.0
        s.imu_rate_hz = float(self.imu_rate.rate_hz)
        s.rx_messages = self.rx
        s.rx_errors = self.rx_rejected
        s.tx_messages = self.tx
        s.stale_commands_dropped = self._stale
        return s

    def _publish_state(self) -> None:
        try:
            s = self.fcu_state()
            self.pub_state.publish(s)
            for k, v in (("link", self.monitor.state), ("mode", s.mode), ("armed", s.armed),
                         ("streaming", s.output_mode), ("imu_rate_hz", f"{s.imu_rate_hz:.1f}"),
                         ("rx_messages", s.rx_messages), ("tx_messages", s.tx_messages),
                         ("stale_commands_dropped", s.stale_commands_dropped)):
                self.diag.set(k, v)
            key = (s.connected, s.armed, s.mode, s.output_mode)
            if key != self._last_state_key:
                self._last_state_key = key
                self._update_status()
        except Exception as e:
            self.diag.count("handler_errors")
            self.get_logger().warning(f"state: {type(e).__name__}: {e}")

    def _event(self, level, text: str) -> None:
        self.diag.event(level, text)

    def close(self) -> None:
        self._srv_stop.set()
        if self._srv_thread.is_alive():
            self._srv_thread.join(timeout=1.0)
        try:
            self._srv_ex.shutdown(timeout_sec=0.5)
            self._srv_node.destroy_node()
        except Exception:  # noqa: BLE001 - closing must not raise
            pass


def main(argv=None) -> int:
    return run_node(Px4DdsNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
