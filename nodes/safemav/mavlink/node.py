"""MAVLink node: the graph's link to the PixRacer (PX4) flight controller (issue 4).

In (from PX4, NED/FRD converted to ENU/FLU here and nowhere else):

* HIGHRES_IMU → ``/imu`` (sensor_msgs/Imu, stamped with the FCU's sample time mapped into the graph
  clock, ``imu_stamp``: see :mod:`safemav.mavlink.clock`; the orientation is the latest fresh
  ATTITUDE_QUATERNION, else ``orientation_covariance[0] = -1``)
* ATTITUDE_QUATERNION → ``/fcu/attitude`` (geometry_msgs/QuaternionStamped, q_WB ENU/FLU, stamped as /imu)
* BATTERY_STATUS (SYS_STATUS when no BATTERY_STATUS) → ``/battery`` (sensor_msgs/BatteryState);
  the filtered voltage feeds the thrust models
* HEARTBEAT → armed / flight mode / link state in ``/fcu/state`` (FcuState, latched, 2 Hz + on change)
* STATUSTEXT → log and ``/diagnostics`` events; malformed frames are counted (rx_errors)

Out (parameter ``output_mode``):

* ``attitude``: ``/attitude_setpoint`` (AttitudeThrust) → SET_ATTITUDE_TARGET, q in NED/FRD,
  thrust normalised through the battery-voltage thrust model (core.collective_thrust_command).
  ``use_rates`` sends the feed-forward body rates too (type_mask 0), else rates are ignored.
* ``motors``: ``/motor_commands`` (MotorCommands, N per motor) → eq 2.8 → eq 2.9 at the measured
  voltage → SET_ACTUATOR_CONTROL_TARGET group 0 controls 0..5 (negative = reversed rotation), in
  the PX4 output order given by ``motor_to_output``.  **Firmware**: stock PX4 ≥ 1.14 removed
  SET_ACTUATOR_CONTROL_TARGET (and group-0 pass-through mixers with it).  Motor mode needs PX4 ≤ 1.13
  with a pass-through mixer that maps actuator_controls_0[0..5] straight to the six ESC outputs
  (and bidirectional/3D ESCs, e.g. DShot 3D, for negative commands), or a thesis-like custom firmware
  with bidirectional ESC support.  Attitude mode works on every PX4.

Every fresh setpoint is forwarded immediately (lockstep simulators advance on it) and the last one
is repeated at ``stream_rate_hz`` (≥ 20 Hz; PX4 needs > 2 Hz to stay in OFFBOARD) while it is younger
than ``max_command_age_s``.  Older setpoints are never sent (counted as stale); when the controllers
stop, streaming stops and PX4's own offboard-loss failsafe (COM_OBL_ACT after COM_OF_LOSS_T) takes
over.  The time field of each setpoint carries its header stamp (graph clock, µs / ms), so a
simulator can tell a repeat from a new tick.

Services: ``/fcu/arm`` (Arm; with ``offboard_on_arm`` an arm request first enters OFFBOARD) and
``/fcu/offboard`` (std_srvs/SetBool: true = OFFBOARD, false = AUTO.LOITER), both with COMMAND_ACK,
retries and timeouts; they are coroutines on a small executor thread of their own, so the node's
executor keeps running while they wait.

Time: command, mode, battery and attitude timeouts count the graph clock (simulated time in a
simulation: a lockstep run gives the same timeline on a slow machine as on a fast one; wall time
on the vehicle); only the link's heartbeat watchdog counts wall time (a stalled simulator is a lost
link). Real time (issue 18): each IMU sample is handed over as it arrives (the fast path publishes it
from the receive thread; in a composed process the local delivery runs there too (under the bus lock),
which takes whatever queued up in one go when it was busy); ``imu_batch_hz`` > 0 hands the stream
over once per control tick instead (measured slower: the tick's sample waits behind the others).

Link health: no FCU heartbeat for ``heartbeat_timeout_s`` → link lost (FcuState.connected false,
/diagnostics ERROR); the link thread reopens the connection every ``reconnect_period_s`` until the FCU
is heard again.
"""
from __future__ import annotations

import math
import queue
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import QuaternionStamped
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.clock import Clock, ClockType
from rclpy.task import Future
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import BatteryState, Imu
from std_srvs.srv import SetBool

from safemav.common import topics, trace
from safemav.common.grid import StampGrid
from safemav.common.rosnode import (ERROR, OK, QOS_LATCHED, QOS_STREAM, WARN, SafemavNode, run_node,
                                    stamp_to_s, s_to_stamp)

from . import core as C
from .clock import FcuClock
from .link import MavLink, mavlink

# Not (yet) in safemav.common.topics: owned by this node.
FCU_ATTITUDE = "/fcu/attitude"        # geometry_msgs/QuaternionStamped, q_WB (ENU/FLU), ~50 Hz
SRV_OFFBOARD = "/fcu/offboard"        # std_srvs/SetBool: true → OFFBOARD, false → AUTO.LOITER

# Messages handled per wake-up of the node thread; the rest after the other ready callbacks (a
# batch is the IMU samples of one control tick plus an attitude: about 5).
_MAX_DRAIN = 32
# Sensor streams published straight from the receive thread (rcl publishers are thread-safe), so the
# 400 Hz IMU path does not wait for an executor cycle.  Their counters are registered up front and
# written only by the receive thread.
_FAST_TYPES = ("HIGHRES_IMU", "ATTITUDE_QUATERNION")
_FAST_COUNTERS = ("imu_published", "rejected_imu", "rejected_attitude", "fast_path_errors")
_EVENTS_PER_S = 10         # STATUSTEXT / error events published per second at most


class MavlinkNode(SafemavNode):
    schema = C.MavlinkParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("mavlink", overrides=overrides, **kwargs)
        p: C.MavlinkParams = self.p
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.monitor = C.LinkMonitor(p.heartbeat_timeout_s)
        self.tracker = C.CommandTracker(p.command_timeout_s, p.command_retries)
        self.streams = C.StreamRequests(C.parse_stream_requests(p.stream_requests))
        self.gate = C.SetpointGate(p.max_command_age_s, p.max_future_stamp_s)
        self.voltage = C.VoltageFilter(p.voltage_filter_tau_s, p.voltage_min_v, p.voltage_max_v,
                                       p.battery_timeout_s, p.nominal_voltage_v)
        self.imu_rate = C.RateEstimator()
        self._fcu_clock = FcuClock(p.imu_stamp)
        self._futures: dict[int, Future] = {}
        self._mode_waiters: list = []     # (mode name, future, deadline on the graph clock)
        # command state is shared by the service coroutines (own callback group) and the node thread:
        # one lock, so a MultiThreadedExecutor is safe too (run_node uses a single thread)
        self._cmd_lock = threading.RLock()
        self.armed = False
        self.custom_mode = 0
        self.mode = "UNKNOWN"
        self._attitude = None            # (q_WB, its stamp on the graph clock)
        self._t_battery_status = -math.inf
        self._t_last_setpoint_tx = -math.inf
        self._stale = 0
        self._last_state_key = None
        self._event_budget = (0.0, 0)
        self._t0 = time.monotonic()

        self.pub_imu = self.create_publisher(Imu, topics.IMU, QOS_STREAM)
        self.pub_att = self.create_publisher(QuaternionStamped, FCU_ATTITUDE, QOS_STREAM)
        self.pub_bat = self.create_publisher(BatteryState, topics.BATTERY, 10)
        self.pub_state = self.create_publisher(FcuState, topics.FCU_STATE, QOS_LATCHED)
        self.create_subscription(AttitudeThrust, topics.ATTITUDE_SETPOINT, self._on_attitude_setpoint, QOS_STREAM)
        self.create_subscription(MotorCommands, topics.MOTOR_COMMANDS, self._on_motor_commands, QOS_STREAM)
        # Services wait for ACKs as coroutines, on a small executor of their own (a thread that wakes
        # only for a request or an ACK): rclpy 7.1.6's EventsExecutor, which spins this node, runs no
        # coroutine callbacks, and a service that blocked the node's executor would block the ACK too.
        self._srv_node = rclpy.create_node(f"{self.get_name()}_services", context=self.context,
                                           start_parameter_services=False)
        self._srv_ex = SingleThreadedExecutor(context=self.context)
        self._srv_ex.add_node(self._srv_node)
        self._srv_node.create_service(Arm, topics.SRV_ARM, self._srv_arm)
        self._srv_node.create_service(SetBool, SRV_OFFBOARD, self._srv_offboard)
        self._srv_stop = threading.Event()
        self._srv_thread = threading.Thread(target=self._spin_services, name="mavlink-services", daemon=True)
        self._srv_thread.start()
        self._wake_pending = threading.Event()
        self._drain_lock = threading.Lock()
        self._t_imu_newest = -math.inf     # graph time of the newest /imu published [s]
        self._batch = StampGrid(1.0 / p.imu_batch_hz) if p.imu_batch_hz > 0 else None
        self._batch_t0 = None
        self._queue_lag_max = 0.0

        for k in _FAST_COUNTERS:
            self.diag.count(k, 0)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / p.stream_rate_hz, self._keepalive)          # graph clock (sim time aware)
        self.create_timer(0.05, self._poll, clock=steady)                     # link health, command retries
        self.create_timer(1.0 / p.fcu_state_rate_hz, self._publish_state, clock=steady)

        self.link = MavLink(p.url, p.source_system, p.source_component, p.target_system,
                            on_message=self._rx_message, on_error=self._rx_error,
                            heartbeat_period_s=1.0 / p.heartbeat_rate_hz,
                            reconnect_period_s=p.reconnect_period_s, link_timeout_s=p.heartbeat_timeout_s)
        self.link.start()
        if not self.link.is_open:
            self._event(ERROR, f"cannot open {p.url}: {self.link.last_open_error}; retrying")
        self.diag.set("url", p.url)
        self.diag.set("output_mode", p.output_mode)
        self.diag.status(WARN, "waiting for FCU heartbeat")
        self.get_logger().info(f"MAVLink on {p.url}, output mode {p.output_mode}")

    # ================================================================== receive side (link thread)
    def _rx_message(self, msg, t_mono: float) -> None:
        rx_time = self.get_clock().now()
        if self._batch is not None:
            self._q.put(("msg", msg, t_mono, rx_time))
            if self._batch_flush(msg, t_mono, rx_time):
                self._wake()
            return
        if self.p.imu_fast_path:
            try:
                mtype = msg.get_type()
                if mtype in _FAST_TYPES and msg.get_srcSystem() == self.p.target_system:
                    self._handlers[mtype](self, msg, t_mono, rx_time)
                    return
            except Exception:
                self.diag.count("fast_path_errors")
                return
        self._q.put(("msg", msg, t_mono, rx_time))
        self._wake()

    def _rx_error(self, kind: str, detail: str) -> None:
        self._q.put(("err", kind, detail, None))
        self._wake()

    def _batch_flush(self, msg, t_mono: float, rx_time) -> bool:
        """Receive thread, imu_batch_hz > 0: stamp the streamed messages here (in arrival order) and
        say whether the node thread must run now: an IMU sample on the control grid, a message that
        is not part of the sensor streams, or a batch older than one period."""
        if self._batch_t0 is None:
            self._batch_t0 = t_mono
        try:
            mtype = msg.get_type()
            if msg.get_srcSystem() == self.p.target_system and mtype in _FAST_TYPES:
                t_fcu = msg.time_usec * 1e-6 if mtype == "HIGHRES_IMU" else msg.time_boot_ms * 1e-3
                msg._safemav_stamp = self._fcu_clock.stamp(t_fcu, rx_time.nanoseconds * 1e-9, mtype)
                due = mtype == "HIGHRES_IMU" and self._batch.due(msg._safemav_stamp)
                if not due and t_mono - self._batch_t0 < self._batch.period:
                    return False
        except Exception:   # noqa: BLE001 - a malformed message is the node thread's to reject
            pass
        self._batch_t0 = None
        return True

    def _wake(self) -> None:
        if not self._wake_pending.is_set():          # one executor task per batch of datagrams
            self._wake_pending.set()
            if not self.wake_later(self._drain):     # not spinning yet (datagrams before add_node):
                self._wake_pending.clear()           # the poll timer wakes it

    def _spin_services(self) -> None:
        while not self._srv_stop.is_set():
            try:
                self._srv_ex.spin_once(timeout_sec=0.1)
            except Exception as e:  # noqa: BLE001 - a bad request must not end the service thread
                if self._srv_stop.is_set() or not self.context.ok():
                    return
                self.diag.count("handler_errors")
                self.get_logger().warning(f"service thread: {type(e).__name__}: {e}")

    # ================================================================== node thread
    def _drain(self) -> None:
        # executor tasks are not bound to the node's callback group: on a multi-threaded executor two
        # could run at once and hand messages over out of order; one drains, the other leaves it
        if not self._drain_lock.acquire(blocking=False):
            return
        try:
            self._wake_pending.clear()
            self.diag.count("wakeups")
            self._drain_some()
        finally:
            self._drain_lock.release()
        if not self._q.empty():      # more left (or arrived meanwhile): come back after the other callbacks
            self._wake_pending.clear()
            self._wake()

    def _drain_some(self) -> None:
        for _ in range(_MAX_DRAIN):
            try:
                kind, a, b, c = self._q.get_nowait()
            except queue.Empty:
                return
            try:
                if kind == "msg":
                    lag = time.monotonic() - b
                    if lag > self._queue_lag_max:
                        self._queue_lag_max = lag
                        self.diag.set("rx_queue_lag_max_ms", f"{lag * 1e3:.1f}")
                    self._dispatch(a, b, c)
                else:
                    self.diag.count(f"rx_{a}_errors")
                    self._throttled_event(WARN, f"MAVLink {a} error: {b}", log_only=True)
            except Exception as e:   # no input may kill the node
                self.diag.count("handler_errors")
                self._throttled_event(WARN, f"error handling {getattr(a, 'get_type', lambda: '?')()}: "
                                      f"{type(e).__name__}: {e}", log_only=True)

    def _dispatch(self, msg, t_mono: float, rx_time) -> None:
        mtype = msg.get_type()
        if msg.get_srcSystem() != self.p.target_system:
            self.diag.count("foreign_messages")
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            self.diag.count("unhandled_messages")
            return
        handler(self, msg, t_mono, rx_time)

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, msg, t_mono, rx_time) -> None:
        if msg.get_srcComponent() != self.p.target_component or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            self.diag.count("foreign_heartbeats")
            return
        tr = self.monitor.on_heartbeat(t_mono)
        armed, cm = C.is_armed(msg.base_mode), int(msg.custom_mode)
        mode = C.px4_mode_name(cm)
        changed = armed != self.armed or cm != self.custom_mode
        if changed and tr is None:
            self._event(OK, f"FCU {'armed' if armed else 'disarmed'}, mode {mode}")
        self.armed, self.custom_mode, self.mode = armed, cm, mode
        with self._cmd_lock:
            keep = []
            for name, fut, deadline in self._mode_waiters:
                if name == mode and not fut.done():
                    fut.set_result(True)
                elif not fut.done():
                    keep.append((name, fut, deadline))
            self._mode_waiters = keep
        if tr is not None:
            self._event(OK, f"FCU link {tr} (mode {mode}, {'armed' if armed else 'disarmed'})")
            with self._cmd_lock:
                self.streams.reset()            # a (re)connected PX4 may have rebooted: ask again
        if tr is not None or changed:
            self._update_status()
            self._publish_state()

    def _on_highres_imu(self, msg, t_mono, rx_time) -> None:
        try:
            acc, gyro = C.imu_from_highres([msg.xacc, msg.yacc, msg.zacc], [msg.xgyro, msg.ygyro, msg.zgyro])
        except ValueError:
            self.diag.count("rejected_imu")
            return
        self.imu_rate.update(msg.time_usec * 1e-6)
        m = Imu()
        stamp = getattr(msg, "_safemav_stamp", None)          # batched: stamped by the receive thread
        if stamp is None:
            stamp = self._fcu_clock.stamp(msg.time_usec * 1e-6, rx_time.nanoseconds * 1e-9, "HIGHRES_IMU")
        m.header.stamp = s_to_stamp(stamp)
        m.header.frame_id = self.p.imu_frame_id
        n = self.p.imu_noise
        att = self._attitude
        if att is not None and abs(stamp - att[1]) <= self.p.attitude_timeout_s:   # FCU time: load-free
            q = att[0]
            m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(v) for v in q)
            m.orientation_covariance = [n.orientation_variance, 0.0, 0.0, 0.0, n.orientation_variance, 0.0,
                                        0.0, 0.0, n.orientation_variance]
        else:
            m.orientation.w = 1.0
            m.orientation_covariance = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in gyro)
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in acc)
        g, a = n.gyro_variance, n.accel_variance
        m.angular_velocity_covariance = [g, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, g]
        m.linear_acceleration_covariance = [a, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, a]
        self.pub_imu.publish(m)
        # (a clock that went back by over a second, replay or FCU reboot, starts it again)
        self._t_imu_newest = stamp if stamp < self._t_imu_newest - 1.0 else max(self._t_imu_newest, stamp)
        self.diag.count("imu_published")

    def _on_attitude_quaternion(self, msg, t_mono, rx_time) -> None:
        try:
            q = C.q_enu_flu_from_px4([msg.q1, msg.q2, msg.q3, msg.q4])
        except ValueError:
            self.diag.count("rejected_attitude")
            return
        m = QuaternionStamped()
        # stamped like /imu: the FCU's sample time (time_boot_ms, same boot clock as HIGHRES_IMU's
        # time_usec) mapped into the graph clock, not the time it happened to arrive
        stamp = getattr(msg, "_safemav_stamp", None)
        if stamp is None:
            stamp = self._fcu_clock.stamp(msg.time_boot_ms * 1e-3, rx_time.nanoseconds * 1e-9, "ATTITUDE_QUATERNION")
        self._attitude = (q, stamp)
        m.header.stamp = s_to_stamp(stamp)
        m.header.frame_id = topics.WORLD_FRAME
        m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w = (float(v) for v in q)
        self.pub_att.publish(m)

    def _on_battery_status(self, msg, t_mono, rx_time) -> None:
        v = C.battery_voltage(msg.voltages, getattr(msg, "voltages_ext", ()))
        self._t_battery_status = self.now_s()
        cells = [x / 1000.0 for x in msg.voltages if 0 < x < C.UINT16_MAX]
        self._battery(v, msg.current_battery, msg.battery_remaining, msg.temperature, cells, t_mono, rx_time)

    def _on_sys_status(self, msg, t_mono, rx_time) -> None:
        if self.now_s() - self._t_battery_status <= self.p.battery_timeout_s:
            return   # BATTERY_STATUS is the better source
        mv = int(msg.voltage_battery)
        v = mv / 1000.0 if 0 < mv < C.UINT16_MAX else None
        self._battery(v, msg.current_battery, msg.battery_remaining, C.INT16_MAX, [], t_mono, rx_time)

    def _battery(self, v, current_ca, remaining, temp_cdeg, cells, t_mono, rx_time) -> None:
        if not self.voltage.update(v, self.now_s()):
            self.diag.count("rejected_battery")
            return
        m = BatteryState()
        m.header.stamp = rx_time.to_msg()
        m.voltage = float(v)
        m.current = -current_ca / 100.0 if current_ca != -1 else math.nan   # ROS: negative = discharging
        m.percentage = remaining / 100.0 if 0 <= remaining <= 100 else math.nan
        m.temperature = temp_cdeg / 100.0 if temp_cdeg != C.INT16_MAX else math.nan
        m.charge = m.capacity = m.design_capacity = math.nan
        m.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        m.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN
        m.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        m.present = True
        m.cell_voltage = [float(c) for c in cells]
        m.location = "fcu"
        self.pub_bat.publish(m)
        vf, _ = self.voltage.get(self.now_s())
        self.diag.set("voltage_v", f"{vf:.3f}")

    def _on_statustext(self, msg, t_mono, rx_time) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        sev = int(msg.severity)
        level = ERROR if sev <= mavlink.MAV_SEVERITY_ERROR else WARN if sev == mavlink.MAV_SEVERITY_WARNING else OK
        self.diag.count("statustext")
        self._throttled_event(level, f"FCU: {text}")

    def _on_command_ack(self, msg, t_mono, rx_time) -> None:
        res = int(msg.result)
        with self._cmd_lock:
            pc, done, accepted = self.tracker.on_ack(int(msg.command), res, self.now_s())
            if pc is None:
                self.diag.count("unexpected_acks")
                return
            if done:
                self._finish(pc.command, accepted, C.MAV_RESULT.get(res, str(res)))

    _handlers = {
        "HEARTBEAT": _on_heartbeat,
        "HIGHRES_IMU": _on_highres_imu,
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "BATTERY_STATUS": _on_battery_status,
        "SYS_STATUS": _on_sys_status,
        "STATUSTEXT": _on_statustext,
        "COMMAND_ACK": _on_command_ack,
    }

    # ================================================================== setpoints out
    def _stamp_of(self, header, now_s: float) -> tuple[float, int]:
        """(stamp in s, stamp in integer µs); an unset stamp means now."""
        st = header.stamp
        if st.sec == 0 and st.nanosec == 0:
            return now_s, int(now_s * 1e6)
        return stamp_to_s(st), int(st.sec) * 1_000_000 + int(st.nanosec) // 1000

    def _on_attitude_setpoint(self, msg: AttitudeThrust) -> None:
        try:
            if self.p.output_mode != "attitude":
                self.diag.count("ignored_attitude_setpoints")
                return
            q = np.array([msg.q_wb.x, msg.q_wb.y, msg.q_wb.z, msg.q_wb.w], dtype=float)
            w = np.array([msg.w_b.x, msg.w_b.y, msg.w_b.z], dtype=float)
            n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
            if not (math.isfinite(n) and 0.5 < n < 1.5 and np.all(np.isfinite(w)) and math.isfinite(msg.thrust_n)):
                self.diag.count("rejected_setpoints")
                return
            now = self.now_s()
            stamp, stamp_us = self._stamp_of(msg.header, now)
            payload = ("attitude", stamp_us, C.px4_q_from_enu_flu(q), C.flu_to_frd(w), float(msg.thrust_n),
                       bool(msg.use_rates))
            self._offer(payload, stamp, now)
        except Exception as e:
            self.diag.count("handler_errors")
            self._throttled_event(WARN, f"attitude setpoint: {type(e).__name__}: {e}", log_only=True)

    def _on_motor_commands(self, msg: MotorCommands) -> None:
        try:
            if self.p.output_mode != "motors":
                self.diag.count("ignored_motor_commands")
                return
            f = np.asarray(msg.thrust_n, dtype=float)
            if f.shape != (6,) or not np.all(np.isfinite(f)):
                self.diag.count("rejected_setpoints")
                return
            now = self.now_s()
            stamp, stamp_us = self._stamp_of(msg.header, now)
            self._offer(("motors", stamp_us, f), stamp, now)
        except Exception as e:
            self.diag.count("handler_errors")
            self._throttled_event(WARN, f"motor commands: {type(e).__name__}: {e}", log_only=True)

    def _offer(self, payload, stamp: float, now: float) -> None:
        # "from the future" is judged against the newest IMU sample handed over as well as the graph
        # clock: a setpoint computed from that sample is not from the future even when /clock (another
        # process's DDS stream) arrives after it, as it may under load (lockstep stalled on it: issue 18)
        verdict = self.gate.offer(payload, stamp, max(now, self._t_imu_newest))
        if verdict != "send":
            self._stale += 1
            self.diag.count(f"setpoints_{verdict}")
            return
        self._send_setpoint(payload, now)

    def _keepalive(self) -> None:
        try:
            now = self.now_s()
            payload, tr = self.gate.keepalive(now)
            if tr == "stopped":
                self._stale += 1
                self.diag.count("streaming_stops")
                if self.mode == "OFFBOARD" and self.armed and self.p.land_on_stale:
                    # the controllers went silent: PX4 lands now rather than after COM_OF_LOSS_T of open loop
                    self._command(C.MAV_CMD_DO_SET_MODE, [C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, C.PX4_MAIN_AUTO,
                                                          C.PX4_SUB_AUTO_LAND])
                    self._event(WARN, f"no fresh setpoint for {self.p.max_command_age_s} s: streaming stopped, "
                                      "AUTO.LAND requested (failsafe)")
                elif self.mode == "OFFBOARD":   # it matters: PX4's offboard-loss failsafe will act
                    self._event(WARN, f"no fresh setpoint for {self.p.max_command_age_s} s: streaming stopped, "
                                      "PX4 offboard-loss failsafe takes over")
                else:
                    self._throttled_event(OK, f"no fresh setpoint for {self.p.max_command_age_s} s: "
                                              f"streaming stopped (FCU in {self.mode})", log_only=True)
                self._update_status()
                self._publish_state()
            if payload is None:
                return
            if now - self._t_last_setpoint_tx < 0.9 / self.p.stream_rate_hz:
                return   # a fresh one just went out
            self._send_setpoint(payload, now)
            self.diag.count("setpoints_repeated")
        except Exception as e:
            self.diag.count("handler_errors")
            self._throttled_event(WARN, f"keepalive: {type(e).__name__}: {e}", log_only=True)

    def _send_setpoint(self, payload, now: float) -> None:
        p = self.p
        v, measured = self.voltage.get(self.now_s())
        t_us = payload[1] & 0xFFFFFFFFFFFFFFFF
        if payload[0] == "attitude":
            _, _, q_px4, w_frd, thrust_n, use_rates = payload
            c, sat = C.collective_thrust_command(thrust_n, v, p.vehicle, p.thrust)
            if sat:
                self.diag.count("thrust_saturated")
            mask = 0 if use_rates else (C.ATT_IGNORE_ROLL_RATE | C.ATT_IGNORE_PITCH_RATE | C.ATT_IGNORE_YAW_RATE)
            ok = self.link.send("set_attitude_target", (t_us // 1000) & 0xFFFFFFFF, p.target_system,
                                p.target_component, mask, q_px4, float(w_frd[0]), float(w_frd[1]),
                                float(w_frd[2]), c)
            self.diag.set("thrust_normalized", f"{c:.4f}")
        else:
            out = C.motor_controls(payload[2], v, p.vehicle.propulsion, p.motor_to_output)
            if out.saturated.any():
                self.diag.count("motor_saturated")
            if out.reverse_blocked.any():
                self.diag.count("reverse_blocked")
            ok = self.link.send("set_actuator_control_target", t_us, 0, p.target_system, p.target_component,
                                out.controls)
        if ok:
            self._t_last_setpoint_tx = now
            self.diag.count("setpoints_sent")
            if t_us > 0:                     # the command leaves the onboard computer (bench graph's chain end)
                trace.record("mavlink/setpoint_sent", t_us * 1000)
        else:
            self.diag.count("setpoints_not_sent")
        self.diag.set("voltage_source", "measured" if measured else "nominal")

    # ================================================================== commands
    def _command(self, command: int, params) -> Future:
        fut = Future()
        params = list(params) + [0.0] * (7 - len(params))
        with self._cmd_lock:
            pc = self.tracker.start(command, params, self.now_s())
            if pc is None:
                fut.set_result((False, "busy: the same command is still waiting for its ACK"))
                return fut
            if not self.monitor.connected:
                self.tracker.cancel(command)
                fut.set_result((False, f"FCU link {self.monitor.state}"))
                return fut
            self._futures[command] = fut
        self._send_command(pc)
        return fut

    def _send_command(self, pc: C.PendingCommand) -> None:
        self.link.send("command_long", self.p.target_system, self.p.target_component, pc.command,
                       pc.confirmation, *pc.params)
        self.diag.count("commands_sent")

    def _finish(self, command: int, ok: bool, text: str) -> None:
        with self._cmd_lock:
            fut = self._futures.pop(command, None)
            if fut is not None and not fut.done():
                fut.set_result((ok, text))

    async def _set_mode(self, main: int, sub: int = 0):
        return await self._command(C.MAV_CMD_DO_SET_MODE, [C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub])

    def _wait_mode(self, name: str | None, timeout_s: float) -> Future:
        """A future that becomes True when an FCU heartbeat reports mode ``name`` (False on timeout;
        ``name=None``: a pause of ``timeout_s`` on the graph clock)."""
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
            return False, "no fresh setpoint stream (PX4 refuses OFFBOARD without one)"
        ok, text = await self._set_mode(C.PX4_MAIN_OFFBOARD)
        if not ok:
            return ok, text
        # the ACK may overtake the heartbeat that shows the new mode: wait for it
        if not await self._wait_mode("OFFBOARD", self.p.command_timeout_s):
            return False, f"ACK {text} but the FCU reports mode {self.mode}"
        return True, text

    async def _srv_arm(self, req, resp):
        try:
            if req.arm and self.p.offboard_on_arm:
                ok, entered = await self._enter_offboard()
                if not ok:
                    resp.success, resp.message = False, f"OFFBOARD: {entered}"
                    return resp
                if self.p.offboard_settle_s > 0 and not entered.startswith("already"):
                    await self._wait_mode(None, self.p.offboard_settle_s)   # a pause: no mode is called None
                if self.mode != "OFFBOARD":     # PX4 left OFFBOARD again (setpoint stream broke)
                    resp.success, resp.message = False, f"not arming: FCU left OFFBOARD for {self.mode}"
                    return resp
            ok, text = await self._command(C.MAV_CMD_COMPONENT_ARM_DISARM,
                                           [1.0 if req.arm else 0.0, C.ARM_FORCE_MAGIC if req.force else 0.0])
            resp.success, resp.message = bool(ok), f"{'arm' if req.arm else 'disarm'}: {text} (mode {self.mode})"
            if ok and req.arm and self.p.offboard_on_arm and self.mode != "OFFBOARD":
                resp.success = False
                resp.message += ": armed, but PX4 is no longer in OFFBOARD"
        except Exception as e:
            resp.success, resp.message = False, f"{type(e).__name__}: {e}"
        self._event(OK if resp.success else WARN, f"arm request ({req.arm}): {resp.message}")
        return resp

    async def _srv_offboard(self, req, resp):
        try:
            if req.data:
                ok, text = await self._enter_offboard()
            else:
                ok, text = await self._set_mode(C.PX4_MAIN_AUTO, C.PX4_AUTO_LOITER)
            resp.success, resp.message = bool(ok), text
        except Exception as e:
            resp.success, resp.message = False, f"{type(e).__name__}: {e}"
        self._event(OK if resp.success else WARN, f"offboard request ({req.data}): {resp.message}")
        return resp

    # ================================================================== periodic
    def _poll(self) -> None:
        if not self._q.empty():
            self._wake()
        try:
            t = self.now_s()                 # command and mode timeouts: graph clock (simulated in a simulation)
            with self._cmd_lock:
                actions = self.tracker.poll(t)
                for action, pc in actions:
                    if action == "timeout":
                        self.diag.count("command_timeouts")
                        self._finish(pc.command, False, f"no COMMAND_ACK after {pc.attempts} attempts")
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
            self._request_streams()
            tr = self.monitor.poll(time.monotonic())
            if tr is not None:
                self._event(ERROR, f"FCU link lost: no heartbeat for {self.p.heartbeat_timeout_s} s; "
                                       "reconnecting")
                self.link.request_reconnect()
                with self._cmd_lock:
                    for cmd in list(self._futures):
                        self.tracker.cancel(cmd)
                        self._finish(cmd, False, "FCU link lost")
                self._update_status()
                self._publish_state()
        except Exception as e:
            self.diag.count("handler_errors")
            self._throttled_event(WARN, f"poll: {type(e).__name__}: {e}", log_only=True)

    def _request_streams(self) -> None:
        """The next message interval of ``stream_requests``, once the previous one is answered."""
        with self._cmd_lock:
            req = self.streams.next()
            if req is None or not self.monitor.connected or C.MAV_CMD_SET_MESSAGE_INTERVAL in self.tracker.pending:
                return
            name, msg_id, interval_us = req

            def answered(fut, name=name):
                ok, text = fut.result()
                with self._cmd_lock:
                    if self.streams.next() is not None and self.streams.next()[0] == name:
                        self.streams.done(ok, text)
                    self.diag.set("stream_requests", self.streams.summary)
                if not ok:
                    self._event(WARN, f"PX4 refused the message interval of {name}: {text}")
        self._command(C.MAV_CMD_SET_MESSAGE_INTERVAL, [float(msg_id), interval_us]).add_done_callback(answered)

    def _output_state(self, now: float) -> str:
        return self.p.output_mode if self.gate.fresh(now) else "none"

    def _update_status(self) -> None:
        if not self.monitor.connected:
            self.diag.status(ERROR if self.monitor.state == "lost" else WARN,
                             "FCU link lost" if self.monitor.state == "lost" else "waiting for FCU heartbeat",
                             publish_now=True)
        elif self.p.output_mode != "none" and self.mode == "OFFBOARD" and not self.gate.streaming:
            self.diag.status(WARN, "OFFBOARD without fresh setpoints: streaming stopped", publish_now=True)
        else:
            self.diag.status(OK, f"{self.mode}, {'armed' if self.armed else 'disarmed'}", publish_now=True)

    def fcu_state(self) -> FcuState:
        t = time.monotonic()
        s = FcuState()
        s.header.stamp = self.get_clock().now().to_msg()
        s.connected = self.monitor.connected
        s.armed = self.armed
        s.mode = self.mode
        s.custom_mode = self.custom_mode
        s.output_mode = self._output_state(self.now_s())
        age = self.monitor.age(t)
        s.heartbeat_age_s = age if math.isfinite(age) else -1.0
        s.imu_rate_hz = float(self.imu_rate.rate_hz)
        s.rx_messages = self.link.rx
        s.rx_errors = self.link.rx_errors
        s.tx_messages = self.link.tx
        s.stale_commands_dropped = self._stale
        return s

    def _publish_state(self) -> None:
        try:
            s = self.fcu_state()
            self.pub_state.publish(s)
            self.diag.set("link", self.monitor.state)
            self.diag.set("mode", s.mode)
            self.diag.set("armed", s.armed)
            self.diag.set("streaming", s.output_mode)
            self.diag.set("imu_rate_hz", f"{s.imu_rate_hz:.1f}")
            self.diag.set("rx_messages", s.rx_messages)
            self.diag.set("rx_errors", s.rx_errors)
            self.diag.set("tx_messages", s.tx_messages)
            self.diag.set("reconnects", self.link.reconnects)
            self.diag.set("stale_commands_dropped", s.stale_commands_dropped)
            key = (s.connected, s.armed, s.mode, s.output_mode)
            if key != self._last_state_key:
                self._last_state_key = key
                self._update_status()
        except Exception as e:
            self.diag.count("handler_errors")
            self._throttled_event(WARN, f"state: {type(e).__name__}: {e}", log_only=True)

    def _event(self, level, text: str) -> None:
        """Like ``Diagnostics.event``, with one logger call site per severity: rclpy 7.1.6 raises
        "Logger severity cannot be changed between calls" when one call site logs at two levels."""
        li = level[0] if isinstance(level, (bytes, bytearray)) else int(level)   # byte or int levels
        if li == 0:
            self.get_logger().info(text)
        elif li == 1:
            self.get_logger().warning(text)
        else:
            self.get_logger().error(text)
        self.diag.count("events")
        st = DiagnosticStatus(level=bytes([li]), name=f"{self.get_name()}/event", message=text, hardware_id="safemav")
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag.pub.publish(arr)

    def _throttled_event(self, level, text: str, log_only: bool = False) -> None:
        t = time.monotonic()
        t0, n = self._event_budget
        if t - t0 >= 1.0:
            t0, n = t, 0
        if n >= _EVENTS_PER_S:
            self._event_budget = (t0, n)
            self.diag.count("events_suppressed")
            return
        self._event_budget = (t0, n + 1)
        if log_only:
            self.get_logger().warning(text)
        else:
            self._event(level, text)

    def close_inputs(self) -> None:
        """Stop the receive thread first (a composed process calls this on every node before closing any:
        the thread runs the in-process 400 Hz chain, safemav.common.localbus)."""
        link = getattr(self, "link", None)
        if link is not None:
            link.close()

    def close(self) -> None:
        self.close_inputs()
        stop = getattr(self, "_srv_stop", None)
        if stop is not None and not stop.is_set():
            stop.set()
            self._srv_thread.join(timeout=2.0)
            self._srv_ex.shutdown(timeout_sec=1.0)
            self._srv_node.destroy_node()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(argv=None):
    return run_node(MavlinkNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
