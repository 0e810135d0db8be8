"""A small PX4-like MAVLink 2 autopilot peer over pymavlink (for tests and benchmarks, not a simulator).

It streams HEARTBEAT (1 Hz), HIGHRES_IMU (default 400 Hz, NED/FRD, constant attitude and rates given
by the caller), ATTITUDE_QUATERNION (50 Hz), BATTERY_STATUS (2 Hz) and SYS_STATUS (1 Hz); answers
COMMAND_LONG ARM_DISARM and DO_SET_MODE with COMMAND_ACK following PX4's offboard rules (OFFBOARD is
accepted only while setpoints arrive, and is left for AUTO.LOITER when they stop for
``offboard_loss_s``); records every SET_ATTITUDE_TARGET / SET_ACTUATOR_CONTROL_TARGET it receives.

``tag_imu=True`` writes a sequence number into HIGHRES_IMU.xacc (k * 1e-3, k < 65536) and remembers
the send time of each, so a benchmark can measure wire → ROS latency.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from . import core as C  # noqa: E402

mavlink = mavutil.mavlink


@dataclass
class Received:
    t_mono: float
    t_wall: float
    msg: object


@dataclass
class PeerState:
    armed: bool = False
    custom_mode: int = C.px4_custom_mode(C.PX4_MAIN_POSCTL)
    last_setpoint_mono: float = -math.inf
    attitude_targets: list = field(default_factory=list)
    actuator_targets: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    heartbeats: list = field(default_factory=list)
    others: list = field(default_factory=list)


class Px4LikePeer:
    def __init__(self, url: str, system: int = 1, component: int = 1, imu_rate_hz: float = 400.0,
                 q_ned_frd=(1.0, 0.0, 0.0, 0.0), gyro_frd=(0.0, 0.0, 0.0), acc_frd=(0.0, 0.0, -9.81),
                 voltage_v: float = 15.2, cells: int = 4, offboard_loss_s: float = 0.5,
                 attitude_rate_hz: float = 50.0, tag_imu: bool = False, send_battery: bool = True,
                 send_sys_status: bool = True):
        self.url = url
        self.conn = mavutil.mavlink_connection(url, source_system=system, source_component=component)
        self.conn.mav.robust_parsing = True
        self.system, self.component = system, component
        self.imu_rate_hz = imu_rate_hz
        self.q_ned_frd = list(q_ned_frd)
        self.gyro_frd = list(gyro_frd)
        self.acc_frd = list(acc_frd)
        self.voltage_v, self.cells = voltage_v, cells
        self.offboard_loss_s = offboard_loss_s
        self.attitude_rate_hz = attitude_rate_hz
        self.tag_imu = tag_imu
        self.send_battery, self.send_sys_status = send_battery, send_sys_status
        self.state = PeerState()
        self.lock = threading.Lock()        # state
        self.send_lock = threading.Lock()   # pymavlink sends
        self.stop_event = threading.Event()
        self.heartbeat_enabled = True
        self.silent = False                  # send nothing at all (link loss)
        self.drop_commands: dict[int, int] = {}   # command id -> how many to ignore (no ACK)
        self.deny_arm = False
        self.drop_offboard_after_accept = False   # accept OFFBOARD, then fall back to hold at once
        self.imu_sent = 0
        self.imu_send_times: dict[int, float] = {}
        self.rx_bad = 0
        self.t0 = time.monotonic()
        self.threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Px4LikePeer":
        for fn, name in ((self._tx_loop, "peer-tx"), (self._rx_loop, "peer-rx")):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self.threads.append(t)
        return self

    def close(self) -> None:
        self.stop_event.set()
        for t in self.threads:
            t.join(timeout=2.0)
        try:
            self.conn.close()
        except Exception:
            pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ helpers
    def boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def send(self, name: str, *args) -> None:
        if self.silent:
            return
        with self.send_lock:
            getattr(self.conn.mav, name + "_send")(*args)

    def send_raw(self, data: bytes) -> None:
        with self.send_lock:
            self.conn.write(data)

    def statustext(self, severity: int, text: str) -> None:
        self.send("statustext", severity, text.encode()[:50])

    @property
    def mode(self) -> str:
        return C.px4_mode_name(self.state.custom_mode)

    def snapshot(self, kind: str) -> list:
        with self.lock:
            return list(getattr(self.state, kind))

    # ------------------------------------------------------------------ transmit
    def _tx_loop(self) -> None:
        period = 1.0 / self.imu_rate_hz
        t_next = time.monotonic()
        t_hb = t_att = t_bat = t_sys = -math.inf
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now < t_next:
                time.sleep(min(t_next - now, 0.01))
                continue
            t_next += period
            if now - t_next > 0.1:        # fell far behind (machine busy): skip, do not burst
                t_next = now + period
            try:
                self._send_imu(now)
                if self.heartbeat_enabled and now - t_hb >= 1.0:
                    t_hb = now
                    self._send_heartbeat()
                if now - t_att >= 1.0 / self.attitude_rate_hz:
                    t_att = now
                    q = self.q_ned_frd
                    self.send("attitude_quaternion", self.boot_ms(), q[0], q[1], q[2], q[3],
                              self.gyro_frd[0], self.gyro_frd[1], self.gyro_frd[2])
                if self.send_battery and now - t_bat >= 0.5:
                    t_bat = now
                    cell_mv = int(round(self.voltage_v * 1000 / self.cells))
                    volts = [cell_mv] * self.cells + [C.UINT16_MAX] * (10 - self.cells)
                    self.send("battery_status", 0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                              mavlink.MAV_BATTERY_TYPE_LIPO, 2500, volts, 1230, 400, -1, 73)
                if self.send_sys_status and now - t_sys >= 1.0:
                    t_sys = now
                    self.send("sys_status", 0, 0, 0, 250, int(round(self.voltage_v * 1000)), 1230, 73,
                              0, 0, 0, 0, 0, 0)
                self._offboard_rules(now)
            except OSError:
                pass

    def _send_imu(self, now: float) -> None:
        acc = list(self.acc_frd)
        k = self.imu_sent
        if self.tag_imu:
            acc[0] = (k % 65536) * 1e-3
        t_us = int(round(k * 1e6 / self.imu_rate_hz))   # FCU clock: exact rate, independent of jitter
        g = self.gyro_frd
        if self.tag_imu:   # stamped just before sending: latencies err on the long side
            self.imu_send_times[k % 65536] = time.monotonic()
        self.send("highres_imu", t_us, acc[0], acc[1], acc[2], g[0], g[1], g[2], 0.2, 0.0, 0.4,
                  1013.0, 0.0, 10.0, 35.0, 0x1FFF)
        self.imu_sent += 1

    def _send_heartbeat(self) -> None:
        with self.lock:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (C.MAV_MODE_FLAG_SAFETY_ARMED if self.state.armed else 0)
            cm = self.state.custom_mode
        self.send("heartbeat", mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, base, cm,
                  mavlink.MAV_STATE_ACTIVE if self.state.armed else mavlink.MAV_STATE_STANDBY)

    def _offboard_rules(self, now: float) -> None:
        with self.lock:
            lost = (self.state.custom_mode == C.px4_custom_mode(C.PX4_MAIN_OFFBOARD)
                    and now - self.state.last_setpoint_mono > self.offboard_loss_s)
            if lost:
                self.state.custom_mode = C.px4_custom_mode(C.PX4_MAIN_AUTO, C.PX4_AUTO_LOITER)
        if lost:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Offboard lost: switching to hold")
            self._send_heartbeat()

    # ------------------------------------------------------------------ receive
    def _rx_loop(self) -> None:
        while not self.stop_event.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except OSError:
                time.sleep(0.01)
                continue
            if msg is None:
                continue
            t, tw = time.monotonic(), time.time()
            mt = msg.get_type()
            if mt == "BAD_DATA":
                self.rx_bad += 1
                continue
            rec = Received(t, tw, msg)
            if mt in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"):
                if msg.target_system not in (0, self.system):
                    continue
                with self.lock:
                    self.state.last_setpoint_mono = t
                    (self.state.attitude_targets if mt == "SET_ATTITUDE_TARGET"
                     else self.state.actuator_targets).append(rec)
            elif mt == "COMMAND_LONG":
                with self.lock:
                    self.state.commands.append(rec)
                self._command(msg, t)
            elif mt == "HEARTBEAT":
                with self.lock:
                    self.state.heartbeats.append(rec)
            else:
                with self.lock:
                    self.state.others.append(rec)

    def _command(self, msg, t: float) -> None:
        if msg.target_system not in (0, self.system):
            return
        n = self.drop_commands.get(msg.command, 0)
        if n > 0:
            self.drop_commands[msg.command] = n - 1
            return
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = msg.param1 > 0.5
            force = abs(msg.param2 - C.ARM_FORCE_MAGIC) < 0.5
            if arm and self.deny_arm and not force:
                result = mavlink.MAV_RESULT_DENIED
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: preflight checks")
            else:
                with self.lock:
                    self.state.armed = arm
                result = mavlink.MAV_RESULT_ACCEPTED
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            with self.lock:
                fresh = t - self.state.last_setpoint_mono <= self.offboard_loss_s
                if main == C.PX4_MAIN_OFFBOARD and not fresh:
                    result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                elif main in C.PX4_MAIN_MODES:
                    self.state.custom_mode = C.px4_custom_mode(main, sub)
                    result = mavlink.MAV_RESULT_ACCEPTED
                else:
                    result = mavlink.MAV_RESULT_DENIED
        self.send("command_ack", msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._send_heartbeat()
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE and self.drop_offboard_after_accept \
                    and self.state.custom_mode == C.px4_custom_mode(C.PX4_MAIN_OFFBOARD):
                with self.lock:
                    self.state.custom_mode = C.px4_custom_mode(C.PX4_MAIN_AUTO, C.PX4_AUTO_LOITER)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Offboard lost: switching to hold")
                self._send_heartbeat()
