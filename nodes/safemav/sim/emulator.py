"""PixRacer emulator: a :class:`~safemav.sim.core.Plant` behind a PX4-like MAVLink 2 endpoint.

It speaks MAVLink 2 over UDP like PX4 on a hexarotor (autopilot MAV_AUTOPILOT_PX4, type
MAV_TYPE_HEXAROTOR, PX4 custom modes) and converts between the plant's ENU/FLU and PX4's NED/FRD.
Toward third-party ground software (MAVSDK, QGroundControl, MAVProxy) it follows PX4's rules on
an onboard (companion) link; each rule's PX4 source is listed in this package's README.md.

Sent (PX4's onboard-link stream set, src/modules/mavlink/mavlink_main.cpp; rates in EmulatorParams):
HEARTBEAT 1 Hz, HIGHRES_IMU 400 Hz, ATTITUDE_QUATERNION + ATTITUDE 50 Hz, LOCAL_POSITION_NED 30 Hz,
ODOMETRY 30 Hz, GLOBAL_POSITION_INT 50 Hz (flat-earth about the EKF origin home_*), ALTITUDE 10 Hz,
EXTENDED_SYS_STATE 5 Hz, SYS_STATUS 5 Hz (sensor and pre-arm health bits), BATTERY_STATUS 2 Hz,
HOME_POSITION 0.5 Hz; SCALED_IMU, RAW_IMU, SCALED_PRESSURE on request (SET_MESSAGE_INTERVAL);
COMMAND_ACK, STATUSTEXT on events, PARAM_VALUE (PX4's bytewise integer encoding), AUTOPILOT_VERSION,
MESSAGE_INTERVAL, TIMESYNC, MISSION_COUNT.
Accepted: COMMAND_LONG and COMMAND_INT (every one ACKed; NaN parameters are PX4's "not set"; ARM_DISARM, DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH,
SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES,
INJECT_FAILURE of gyro/accel/mag/baro with SYS_FAILURE_EN = 1), SET_MODE,
SET_ATTITUDE_TARGET (PX4 attitude → rate control + mixer at 250 Hz), SET_ACTUATOR_CONTROL_TARGET
(group 0, controls[0..5] = pass-through motor commands in [-1, 1]), SET_POSITION_TARGET_LOCAL_NED,
MANUAL_CONTROL, PARAM_*, TIMESYNC, MISSION_REQUEST_LIST.  Garbage datagrams are counted, ignored.

Time: lockstep (default) advances the plant in control ticks (10 ms) and, while armed in
OFFBOARD, only starts the next tick once a new setpoint message arrived since the last tick or
``lockstep_timeout_s`` of wall time passed (counted in ``stats['lockstep_timeouts']``); otherwise
it free-runs, at most ``max_speed_factor`` x real time.  ``realtime`` follows the wall clock.
A setpoint stamp counts as a sim-clock stamp only within ``sim_stamp_window_s`` of the sim clock:
other peers stamp with their own clocks (MAVSDK: the host's steady clock, in ms even in
SET_ACTUATOR_CONTROL_TARGET.time_usec) and are treated as unstamped.
``on_tick(TickInfo)`` is called after every tick (the sim node publishes /clock, mocap, truth).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import os
import queue
import select
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from safemav.common import quat, trace  # noqa: E402
from safemav.common.frames import FLU_FRD as _FRD  # noqa: E402  (ENU/FLU <-> NED/FRD: the one frames layer)
from safemav.common.frames import enu_to_ned, ned_to_enu, q_enu_flu_to_ned_frd, q_ned_frd_to_enu_flu  # noqa: E402
from safemav.common.params import param, section  # noqa: E402

from .core import BatteryState, MocapSample, Periodic, Plant, PlantState  # noqa: E402
from .px4_attitude import Px4Attitude  # noqa: E402
from .px4 import (FORCE_MAGIC, MAIN_AUTO, MAIN_OFFBOARD, MODES, SUB_LAND, FlightStack,  # noqa: E402
                  Px4Params, Setpoint)


@dataclass(frozen=True)
class EmulatorParams:
    tick_s: float = param(0.01, gt=0.001, hi=0.1, unit="s", doc="lockstep control tick")
    plant_dt_s: float = param(0.001, gt=1e-4, hi=0.005, unit="s", doc="plant step (1 kHz)")
    rate_loop_divisor: int = param(4, gt=0, hi=10, doc="attitude/rate loop every N plant steps (250 Hz)")
    lockstep: bool = param(True)
    realtime: bool = param(False, doc="follow the wall clock instead of lockstep")
    lockstep_timeout_s: float = param(0.05, gt=0, hi=5, unit="s", doc="wall time to wait for a setpoint")
    lockstep_release_after: int = param(
        3, gt=0, hi=1000, doc="consecutive lockstep timeouts after which the setpoint stream counts as gone: "
                              "the clock runs free until a stamped setpoint arrives again (a killed onboard "
                              "process must not hold the vehicle's clock; PX4's offboard-loss failsafe then acts "
                              "in simulated time, as on the vehicle)")
    max_speed_factor: float = param(10.0, lo=0, hi=1000, doc="free-run speed limit x real time (0 = none)")
    sysid: int = param(1, gt=0, hi=255)
    compid: int = param(1, gt=0, hi=255)
    imu_rate_hz: float = param(400.0, gt=0, hi=1000, unit="Hz")
    attitude_rate_hz: float = param(50.0, gt=0, hi=400, unit="Hz")
    position_rate_hz: float = param(30.0, gt=0, hi=400, unit="Hz", doc="LOCAL_POSITION_NED (PX4 onboard: 30)")
    odometry_rate_hz: float = param(30.0, lo=0, hi=400, unit="Hz", doc="ODOMETRY (PX4 onboard: 30; 0 = off)")
    global_position_rate_hz: float = param(50.0, lo=0, hi=400, unit="Hz",
                                           doc="GLOBAL_POSITION_INT (PX4 onboard: 50; 0 = off)")
    altitude_rate_hz: float = param(10.0, lo=0, hi=100, unit="Hz", doc="ALTITUDE (PX4 onboard: 10; 0 = off)")
    battery_rate_hz: float = param(2.0, gt=0, hi=50, unit="Hz",
                                   doc="BATTERY_STATUS (PX4 onboard: 0.5; 2 for the MAVLink node's voltage filter)")
    sys_status_rate_hz: float = param(5.0, gt=0, hi=50, unit="Hz", doc="SYS_STATUS (PX4 onboard: 5)")
    ext_state_rate_hz: float = param(5.0, gt=0, hi=50, unit="Hz", doc="EXTENDED_SYS_STATE (PX4 onboard: 5)")
    home_rate_hz: float = param(0.5, lo=0, hi=10, unit="Hz", doc="HOME_POSITION (PX4 onboard: 0.5; 0 = off)")
    heartbeat_rate_hz: float = param(1.0, gt=0, hi=10, unit="Hz")
    home_lat_deg: float = param(47.397742, lo=-90, hi=90, unit="deg",
                                doc="EKF origin = home at the plant's origin (PX4 SITL's default home)")
    home_lon_deg: float = param(8.545594, lo=-180, hi=180, unit="deg")
    home_alt_m: float = param(488.0, lo=-500, hi=9000, unit="m", doc="AMSL")
    sim_stamp_window_s: float = param(1.0, gt=0, hi=60, unit="s",
                                      doc="setpoint stamps further than this from the sim clock are a peer's own clock")
    max_peers: int = param(8, gt=0, hi=64)
    px4: Px4Params = section(Px4Params)

    def validate(self):
        n = self.tick_s / self.plant_dt_s
        if abs(n - round(n)) > 1e-6:
            raise ValueError("tick_s must be a whole number of plant_dt_s")


@dataclass
class TickInfo:
    t: float                          # sim time (s) after the tick
    truth: PlantState
    mocap: MocapSample | None         # a sample that became available during this tick, else None
    battery: BatteryState
    armed: bool
    mode: str
    motor_cmd: np.ndarray             # last normalised motor commands (6,)
    mocaps: tuple = ()                # every sample that became available during this tick, oldest first


_SETPOINT_IDS = {mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
                 mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED}

# SYS_STATUS onboard_control_sensors_*: what a PixRacer with motion capture has (no GPS, no RC; the
# mocap pose as VISION_POSITION, the local position estimate as PX4's XY_POSITION_CONTROL), and PX4's
# pre-arm summary bit MAV_SYS_STATUS_PREARM_CHECK, set in health only, when arming would be accepted
# (PX4 src/modules/mavlink/streams/SYS_STATUS.hpp from the commander's health report)
_SENSOR_BITS = {"gyro": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, "accel": mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                "attitude": mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION,
                "ahrs": mavlink.MAV_SYS_STATUS_AHRS, "vision": mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL,
                "motors": mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, "battery": mavlink.MAV_SYS_STATUS_SENSOR_BATTERY,
                "mode": 0}
_SENSORS = 0
for _bit in _SENSOR_BITS.values():
    _SENSORS |= _bit
_FAILURE_UNITS = {mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
                  mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_BARO: "baro"}
_FAILURE_TYPES = {mavlink.FAILURE_TYPE_OFF: "off", mavlink.FAILURE_TYPE_STUCK: "stuck",
                  mavlink.FAILURE_TYPE_GARBAGE: "garbage", mavlink.FAILURE_TYPE_WRONG: "wrong",
                  mavlink.FAILURE_TYPE_SLOW: "slow", mavlink.FAILURE_TYPE_DELAYED: "delayed",
                  mavlink.FAILURE_TYPE_INTERMITTENT: "intermittent"}
_STREAM_KEYS = {mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "imu", mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attq",
                mavlink.MAVLINK_MSG_ID_ATTITUDE: "att", mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "pos",
                mavlink.MAVLINK_MSG_ID_ODOMETRY: "odom", mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "gpos",
                mavlink.MAVLINK_MSG_ID_ALTITUDE: "alt", mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "ext",
                mavlink.MAVLINK_MSG_ID_SYS_STATUS: "sys", mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: "bat",
                mavlink.MAVLINK_MSG_ID_HOME_POSITION: "home", mavlink.MAVLINK_MSG_ID_HEARTBEAT: "hb",
                mavlink.MAVLINK_MSG_ID_SCALED_IMU: "simu", mavlink.MAVLINK_MSG_ID_RAW_IMU: "rimu",
                mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: "press"}
_CAP_SET_ACTUATOR_TARGET = 256   # MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET (gone from pymavlink's common.xml)
_EARTH_R = 6371000.0   # m, spherical earth for the flat-earth geodetic conversion (PX4 map_projection)


class _Writer:
    """File-like sink for pymavlink: every packet goes to every peer."""

    def __init__(self, emu: "Px4Emulator"):
        self.emu = emu

    def write(self, buf: bytes) -> None:
        self.emu._send_raw(buf)


class Px4Emulator:
    """PX4-on-PixRacer stand-in.  ``udp``: (host, port) to send to (where the GCS / MAVLink node
    listens, PX4 SITL style 14540) or None; ``bind``: local (host, port) to receive on, or None
    for no socket at all (batch runs).  Peers that send to us are answered too."""

    def __init__(self, plant: Plant, params: EmulatorParams | None = None,
                 udp: tuple[str, int] | None = ("127.0.0.1", 14540),
                 bind: tuple[str, int] | None = ("127.0.0.1", 0),
                 on_tick: Callable[[TickInfo], None] | None = None, face=None):
        self.plant = plant
        self.p = params or EmulatorParams()
        self.fcu = FlightStack(plant.vehicle, self.p.px4)
        # the flight controller's loops run on its own attitude estimate from its own IMU draws (issue 19)
        self._att = Px4Attitude(self.p.px4.attitude) if self.p.px4.attitude.enabled else None
        self._att_rng = np.random.default_rng([int(plant.seed), 0x5A]) if self._att is not None else None
        self._att_ready = False
        self._att_epoch = 0
        self.on_tick = on_tick
        # the link face: None = MAVLink over UDP (udp/bind); else an object that offers the vehicle over
        # another link (sim.link = dds: safemav.sim.px4_dds.Px4DdsFace, PX4's uXRCE-DDS topics). It replaces
        # poll(), the IMU and periodic streams and COMMAND_ACK (the hooks below); the flight stack, the
        # commands (_command_acked) and the lockstep gate (setpoint_arrived) are this emulator's
        self.face = face
        self.stats = {"rx_msgs": 0, "rx_bytes": 0, "tx_msgs": 0, "garbage": 0, "rejected": 0,
                      "setpoints": 0, "lockstep_timeouts": 0, "ticks": 0, "send_errors": 0}
        self._sock: socket.socket | None = None
        self._peers: list[tuple[str, int]] = []
        if bind is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(bind)
            s.setblocking(False)
            self._sock = s
        if udp is not None:
            self._peers.append((udp[0], int(udp[1])))
        self._tx = mavlink.MAVLink(_Writer(self), srcSystem=self.p.sysid, srcComponent=self.p.compid)
        self._rx = mavlink.MAVLink(None, srcSystem=self.p.sysid, srcComponent=self.p.compid)
        self._rx.robust_parsing = True
        self._new_setpoint = False
        self._t_tick_end = plant.t        # sim time at the end of the last tick (lockstep stamp gate)
        self._stamped_stream = False      # a peer streams setpoints stamped on the sim clock
        self._lockstep_misses = 0         # consecutive lockstep timeouts (lockstep_release_after)
        self._link_delay = None           # set_link_delay: per-setpoint delay sampler [s]
        self._delayed: collections.deque = collections.deque()   # (sim time due, setpoint)
        self._rt_ref: tuple[float, float] | None = None   # (wall, sim) origin while following the wall clock
        self._cmd = np.zeros(6)
        self._steps_per_tick = int(round(self.p.tick_s / self.p.plant_dt_s))
        self._step_i = 0
        t = plant.t
        p = self.p
        self._default_rates = {"imu": p.imu_rate_hz, "attq": p.attitude_rate_hz, "att": p.attitude_rate_hz,
                               "pos": p.position_rate_hz, "odom": p.odometry_rate_hz,
                               "gpos": p.global_position_rate_hz, "alt": p.altitude_rate_hz,
                               "ext": p.ext_state_rate_hz, "sys": p.sys_status_rate_hz, "bat": p.battery_rate_hz,
                               "home": p.home_rate_hz, "hb": p.heartbeat_rate_hz,
                               "simu": 0.0, "rimu": 0.0, "press": 0.0}   # off on PX4's onboard link
        self._rates = dict(self._default_rates)
        self._next = {k: t for k in self._rates}
        self._senders = {"attq": self._send_attitude_quaternion, "att": self._send_attitude,
                         "pos": self._send_position, "odom": self._send_odometry, "gpos": self._send_global_position,
                         "alt": self._send_altitude, "ext": self._send_ext_state, "sys": self._send_sys_status,
                         "bat": self._send_battery, "home": self._send_home, "hb": self._send_heartbeat,
                         "simu": self._send_scaled_imu, "rimu": self._send_raw_imu, "press": self._send_pressure}
        self._imu_clock = Periodic(self._rates["imu"], t)
        self._imu_last = None             # (t, ImuSample) of the last HIGHRES_IMU: SCALED/RAW_IMU repeat it
        self._home_r = np.array(plant.state.r_WB, dtype=float)    # ENU, set again at arming (PX4 does)
        self._last_hb_wall = 0.0
        self._mocap_seq = 0
        I32, F32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
        px = p.px4
        # PX4 parameters ground software reads (README.md, "Parameters"); values are what this vehicle does
        self._params = {"MAV_TYPE": (13.0, I32), "MAV_SYS_ID": (float(p.sysid), I32),
                        "SYS_AUTOSTART": (6001.0, I32), "SYS_FAILURE_EN": (0.0, I32),
                        "COM_RC_IN_MODE": (1.0, I32),            # joystick (MANUAL_CONTROL) only: no RC receiver
                        "COM_OF_LOSS_T": (px.offboard_loss_s, F32),
                        "COM_OBL_ACT": (0.0, I32),               # offboard loss in the air: Land
                        "COM_OBL_RC_ACT": (0.0, I32),
                        "COM_DISARM_LAND": (px.disarm_land_s, F32), "COM_DISARM_PRFLT": (px.disarm_preflight_s, F32),
                        "COM_ARM_WO_GPS": (1.0, I32), "COM_LOW_BAT_ACT": (0.0, I32),
                        "NAV_DLL_ACT": (0.0, I32), "NAV_RCL_ACT": (0.0, I32),
                        "BAT1_N_CELLS": (float(getattr(plant.battery(), "cells", 4)), I32),
                        "BAT1_V_CHARGED": (4.2, F32), "BAT1_V_EMPTY": (3.5, F32),
                        "CAL_ACC0_ID": (1.0, I32), "CAL_GYRO0_ID": (1.0, I32), "CAL_MAG0_ID": (1.0, I32),
                        "SENS_BOARD_ROT": (0.0, I32),
                        "RC_MAP_ROLL": (0.0, I32), "RC_MAP_PITCH": (0.0, I32), "RC_MAP_YAW": (0.0, I32),
                        "RC_MAP_THROTTLE": (0.0, I32), "RC_MAP_FLTMODE": (0.0, I32),
                        "MIS_TAKEOFF_ALT": (px.takeoff_alt_m, F32), "RTL_RETURN_ALT": (px.takeoff_alt_m, F32),
                        "RTL_DESCEND_ALT": (px.takeoff_alt_m, F32), "GF_ACTION": (0.0, I32),
                        "MPC_XY_CRUISE": (px.vel_max_xy, F32), "MPC_XY_VEL_MAX": (px.vel_max_xy, F32),
                        "MPC_Z_VEL_MAX_UP": (px.vel_max_up, F32), "MPC_Z_VEL_MAX_DN": (px.vel_max_down, F32),
                        "MPC_TKO_SPEED": (px.takeoff_speed, F32), "MPC_LAND_SPEED": (px.land_speed, F32),
                        "MPC_TILTMAX_AIR": (math.degrees(px.tilt_max_rad), F32),
                        "MPC_XY_P": (px.pos_p[0], F32), "MPC_Z_P": (px.pos_p[2], F32),
                        "MC_ROLL_P": (px.att_p[0], F32), "MC_PITCH_P": (px.att_p[1], F32),
                        "MC_YAW_P": (px.att_p[2], F32)}
        self._ops: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._closed = False
        if face is not None:
            face.attach(self)

    # ------------------------------------------------------------------ public API
    @property
    def port(self) -> int | None:
        return self._sock.getsockname()[1] if self._sock else None

    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def running(self) -> bool:
        return self._thread is not None

    def inject_fault(self, motor_index: int, efficiency: float, at_time: float | None = None) -> None:
        """Thread-safe: applied at the start of the next tick."""
        self._ops.put(lambda: self.plant.inject_fault(motor_index, efficiency, at_time))

    def call(self, fn: Callable[[], None]) -> None:
        """Run fn in the emulator thread before the next tick (thread-safe)."""
        self._ops.put(fn)

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="px4-emulator", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            if self._thread is threading.current_thread():   # called from on_tick: just flag it
                return
            self._thread.join(timeout)
            self._thread = None
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._sock is not None:
                self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

    def run(self, until_t: float | None = None) -> None:
        """Loop until stop() (or sim time until_t): poll, gate, tick."""
        wall0, sim0 = time.monotonic(), self.plant.t
        gated_prev = None
        errors = 0
        while not self._stop.is_set() and (until_t is None or self.plant.t < until_t - 1e-9):
            self.poll()
            # lockstep while armed in OFFBOARD, and from the first stamped setpoint on (a graph that
            # streams commands computed from this tick's data is kept in step before arming too)
            gated = self.p.lockstep and not self.p.realtime and self._lockstep_misses < self.p.lockstep_release_after \
                and (self._stamped_stream or (self.fcu.armed and self.fcu.main_mode == MAIN_OFFBOARD))
            if gated != gated_prev:
                wall0, sim0 = time.monotonic(), self.plant.t
                gated_prev = gated
            # real time: the samples of a tick leave at their own times, as a flight controller's do
            self._rt_ref = (wall0, sim0) if self.p.realtime and not gated else None
            if gated:
                if not self._new_setpoint:
                    deadline = time.monotonic() + self.p.lockstep_timeout_s
                    while not self._new_setpoint and not self._stop.is_set():
                        rem = deadline - time.monotonic()
                        if rem <= 0:
                            self.stats["lockstep_timeouts"] += 1
                            self._lockstep_misses += 1
                            if self._lockstep_misses >= self.p.lockstep_release_after:
                                self._release_lockstep()
                            break
                        self.poll(timeout=rem)
                        self._heartbeat_wall()
            else:
                factor = 1.0 if self.p.realtime else self.p.max_speed_factor
                if factor > 0:
                    ahead = (self.plant.t - sim0) / factor - (time.monotonic() - wall0)
                    if ahead < -0.1:      # fell behind (slow host): do not burst to catch up
                        wall0, sim0 = time.monotonic(), self.plant.t
                        self.stats["realtime_resets"] = self.stats.get("realtime_resets", 0) + 1
                    elif ahead > 0:
                        self.poll(timeout=min(ahead, 0.1))
                        self._heartbeat_wall()
                        continue
            try:
                self.tick()
                errors = 0
            except Exception as e:   # keep the vehicle's link alive; give up only if it persists
                errors += 1
                self.stats["tick_errors"] = self.stats.get("tick_errors", 0) + 1
                self.statustext(mavlink.MAV_SEVERITY_ERROR, f"sim tick error: {type(e).__name__}")
                if errors > 100:
                    raise

    # ------------------------------------------------------------------ the tick
    def tick(self) -> TickInfo:
        """Advance one control tick (10 ms): controllers, plant, telemetry, callback."""
        while True:
            try:
                op = self._ops.get_nowait()
            except queue.Empty:
                break
            try:
                op()
            except Exception as e:  # a bad request must not kill the loop
                self.statustext(4, f"op failed: {e}"[:50])
        self._new_setpoint = False
        P, fcu, dt = self.plant, self.fcu, self.p.plant_dt_s
        st = P.state
        b = P.battery()
        fcu.supervise(P.t, st, st.on_ground, st.crashed, b.remaining, b.voltage_v)
        self._flush_events()
        mocap_new = []
        for _ in range(self._steps_per_tick):
            while self._delayed and self._delayed[0][0] <= P.t + 1e-9:
                fcu.on_setpoint(self._delayed.popleft()[1])
            if self._step_i % self.p.rate_loop_divisor == 0:
                st = P.state
                self._cmd = fcu.update(P.t, dt * self.p.rate_loop_divisor,
                                       self._fcu_view(st, dt * self.p.rate_loop_divisor))
            P.step(dt, self._cmd)
            self._step_i += 1
            t = P.t
            if self._imu_clock.due(t):          # the phase of the IMU samples in a tick must not drift:
                if self._rt_ref is not None:        # the controllers tick on the sample at the tick's end
                    self._pace(t)
                self._send_imu(t)
            m = P.mocap()
            if m is not None and m.seq != self._mocap_seq:
                self._mocap_seq = m.seq
                mocap_new.append(m)          # with latency jitter two can arrive in one tick: keep both
        self._periodic(P.t)
        self._t_tick_end = P.t
        self.stats["ticks"] += 1
        info = TickInfo(P.t, P.state, mocap_new[-1] if mocap_new else None, P.battery(), fcu.armed, fcu.mode_name,
                        self._cmd.copy(), tuple(mocap_new))
        if self.on_tick is not None:
            try:
                self.on_tick(info)
            except Exception as e:   # a failing subscriber must not stop the vehicle
                self.stats["on_tick_errors"] = self.stats.get("on_tick_errors", 0) + 1
                if self.stats["on_tick_errors"] == 1:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, f"sim hook error: {type(e).__name__}")
        return info

    def _fcu_view(self, st: PlantState, dt: float) -> PlantState:
        """The state the flight controller's loops see: the plant's position and velocity (EKF2 with the
        vision pose is not modelled), PX4's own attitude and filtered rates from an IMU draw of its own
        (``Px4Attitude``: the plant's biases, white noise of the plant's densities at the loop's rate)."""
        a = self._att
        if a is None:
            return st
        imu = self.plant.params.imu
        bg, ba = self.plant.imu_biases
        if not self._att_ready or self._att_epoch != self.plant.teleports:
            # PX4 boots at rest: its attitude from the sensors, and the gyro offsets of its calibration
            # (the bias's walk after that is the estimator's to learn). A vehicle set somewhere else by
            # hand (Plant.set_state: tests, a start in the air) is a new boot: no real one is teleported
            a.reset(st.q_WB, st.w_B)
            a.bias_B = -bg
            self._att_ready = True
            self._att_epoch = self.plant.teleports
        gyro, acc = st.w_B + bg, st.specific_force_B + ba
        if imu.enabled:
            n = self._att_rng.standard_normal(6) * math.sqrt(1.0 / dt)
            gyro = gyro + imu.gyro_noise_density * n[:3]
            acc = acc + imu.acc_noise_density * n[3:]
        a.update(dt, gyro, acc, st.a_WB, quat.yaw(st.q_WB))
        return dataclasses.replace(st, q_WB=a.q_WB.copy(), w_B=a.w_B.copy())

    def fcu_attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_WB, w_B) as the flight controller reports them (its estimate; the plant's when it has none)."""
        if self._att is not None and self._att_ready:
            return self._att.q_WB, self._att.w_B
        st = self.plant.state
        return st.q_WB, st.w_B

    def set_link_delay(self, sampler) -> None:
        """Lockstep: each MAVLink setpoint reaches the flight controller ``sampler()`` s (sim time) after it
        arrived, in order, as over a real link with its jitter (sim.lockstep_link_delay_p99_s); None: at once."""
        self._link_delay = sampler
        self._delayed.clear()

    def _release_lockstep(self) -> None:
        self.stats["lockstep_releases"] = self.stats.get("lockstep_releases", 0) + 1
        self.statustext(mavlink.MAV_SEVERITY_WARNING,
                        f"lockstep: no setpoint for {self._lockstep_misses} ticks, clock runs free")

    def _pace(self, t: float) -> None:
        """Real time: wait (serving the link) until the wall clock reaches sim time t."""
        wall0, sim0 = self._rt_ref
        while not self._stop.is_set():
            ahead = (t - sim0) - (time.monotonic() - wall0)
            if ahead <= 0:
                return
            self.poll(timeout=ahead)        # returns early on a datagram (handled): wait the rest

    def _flush_events(self):
        ev, self.fcu.events = self.fcu.events, []
        for sev, text in ev:
            self.statustext(sev, text)

    def _periodic(self, t: float):
        """The streams of PX4's onboard link at their rates (sim time; at most one of each per tick)."""
        if self.face is not None:           # hook: the face's own streams (/fmu/out/* over DDS)
            self.face.periodic(t)
            return
        nx, rt = self._next, self._rates
        for key, send in self._senders.items():
            rate = rt[key]
            if rate > 0.0 and t + 1e-9 >= nx[key]:
                send(t)
                nx[key] = max(nx[key] + 1.0 / rate, t)

    # ------------------------------------------------------------------ sending
    def _send_raw(self, buf: bytes) -> None:
        self.stats["tx_msgs"] += 1
        if self._sock is None:
            return
        for peer in self._peers:
            try:
                self._sock.sendto(buf, peer)
            except OSError:
                self.stats["send_errors"] += 1

    def _heartbeat_wall(self):
        now = time.monotonic()
        if now - self._last_hb_wall >= 1.0:
            self._send_heartbeat()

    def _send_heartbeat(self, t: float | None = None):
        self._last_hb_wall = time.monotonic()
        fcu = self.fcu
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if fcu.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if fcu.main_mode in (MAIN_AUTO, MAIN_OFFBOARD):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        custom = (fcu.main_mode << 16) | (fcu.sub_mode << 24)
        if fcu.crashed or (fcu.failsafe and fcu.armed):
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if fcu.armed else mavlink.MAV_STATE_STANDBY
        self._tx.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, status)

    def _send_imu(self, t: float):
        if self.face is not None:           # hook: SensorCombined instead of HIGHRES_IMU
            self.face.send_imu(t, self.plant.imu())
            trace.record("emulator/imu_sent", int(t * 1e6) * 1000)
            return
        s = self.plant.imu()
        acc = s.acc_B * _FRD
        gyr = s.gyro_B * _FRD
        st = self.plant._S  # cheap access to the attitude for the magnetometer
        C_WB = quat.to_matrix(st[6:10])
        mag_W = np.array([0.0, 0.21, -0.43])           # ENU earth field (gauss), ASSUMED mid-latitude
        mag_B = (C_WB.T @ mag_W) * _FRD
        h = float(st[2])
        p_hpa = 1013.25 * (1.0 - 2.25577e-5 * h) ** 5.25588
        self._tx.highres_imu_send(int(t * 1e6), *acc, *gyr, *mag_B, p_hpa, 0.0, h, 25.0, 0x1FFF, 0)
        self._imu_last = (t, acc, gyr, mag_B, p_hpa)
        trace.record("emulator/imu_sent", int(t * 1e6) * 1000)

    def _imu_sample(self, t: float):
        """The last HIGHRES_IMU sample (FRD: m/s^2, rad/s, gauss, hPa); SCALED/RAW_IMU repeat it (no
        second draw from the IMU noise: the HIGHRES_IMU stream stays the same with them on)."""
        if self._imu_last is None:
            return t, np.array([0.0, 0.0, -9.81]), np.zeros(3), np.zeros(3), 1013.25
        return self._imu_last

    def _send_scaled_imu(self, t: float):
        ts, acc, gyr, mag, _ = self._imu_sample(t)
        i16 = lambda v, k: [int(np.clip(round(x * k), -32767, 32767)) for x in v]   # noqa: E731
        self._tx.scaled_imu_send(int(ts * 1e3), *i16(acc / 9.80665, 1000.0), *i16(gyr, 1000.0),   # mG, mrad/s
                                 *i16(mag, 1000.0), 2500)                                     # mgauss, cdegC

    def _send_raw_imu(self, t: float):
        # PX4 has no RAW_IMU stream: the emulator's "raw" units are SCALED_IMU's (mG, mrad/s, mgauss)
        ts, acc, gyr, mag, _ = self._imu_sample(t)
        i16 = lambda v, k: [int(np.clip(round(x * k), -32767, 32767)) for x in v]   # noqa: E731
        self._tx.raw_imu_send(int(ts * 1e6), *i16(acc / 9.80665, 1000.0), *i16(gyr, 1000.0),
                              *i16(mag, 1000.0), 0, 2500)

    def _send_pressure(self, t: float):
        ts, _, _, _, p_hpa = self._imu_sample(t)
        self._tx.scaled_pressure_send(int(ts * 1e3), p_hpa, 0.0, 2500)

    def _send_attitude_quaternion(self, t: float):
        q_WB, w_B = self.fcu_attitude()
        q = q_enu_flu_to_ned_frd(q_WB)
        w = w_B * _FRD
        self._tx.attitude_quaternion_send(int(t * 1e3), q[3], q[0], q[1], q[2], *w, [0.0, 0.0, 0.0, 0.0])

    def _send_attitude(self, t: float):
        q_WB, w_B = self.fcu_attitude()
        q = q_enu_flu_to_ned_frd(q_WB)
        w = w_B * _FRD
        roll, pitch, yaw = quat.to_euler(q)
        self._tx.attitude_send(int(t * 1e3), roll, pitch, yaw, *w)

    def _send_position(self, t: float):
        st = self.plant.state
        r = enu_to_ned(st.r_WB)
        v = enu_to_ned(st.v_WB)
        self._tx.local_position_ned_send(int(t * 1e3), *r, *v)

    def _send_odometry(self, t: float):
        """As PX4's ODOMETRY stream (src/modules/mavlink/streams/ODOMETRY.hpp): frame LOCAL_NED, child
        BODY_FRD, the velocity in the body frame, covariances unknown (NaN), estimator AUTOPILOT."""
        st = self.plant.state
        q = q_enu_flu_to_ned_frd(st.q_WB)
        v_B = (quat.to_matrix(st.q_WB).T @ np.asarray(st.v_WB)) * _FRD
        nan21 = [float("nan")] * 21
        self._tx.odometry_send(int(t * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                               *enu_to_ned(st.r_WB), [q[3], q[0], q[1], q[2]], *v_B, *(st.w_B * _FRD),
                               nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def _geodetic(self, r_W) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm AMSL) of an ENU point about the EKF origin (flat earth)."""
        p = self.p
        lat = p.home_lat_deg + math.degrees(r_W[1] / _EARTH_R)
        lon = p.home_lon_deg + math.degrees(r_W[0] / (_EARTH_R * math.cos(math.radians(p.home_lat_deg))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((p.home_alt_m + r_W[2]) * 1000))

    def _send_global_position(self, t: float):
        st = self.plant.state
        lat, lon, alt = self._geodetic(st.r_WB)
        v = enu_to_ned(st.v_WB)
        hdg = int(round(math.degrees(quat.to_euler(q_enu_flu_to_ned_frd(st.q_WB))[2]) * 100)) % 36000
        cms = [int(np.clip(round(x * 100), -32767, 32767)) for x in v]
        self._tx.global_position_int_send(int(t * 1e3), lat, lon, alt,
                                          int(round((st.r_WB[2] - self._home_r[2]) * 1000)), *cms, hdg)

    def _send_altitude(self, t: float):
        z = float(self.plant.state.r_WB[2])
        self._tx.altitude_send(int(t * 1e6), z, self.p.home_alt_m + z, z, z - self._home_r[2],
                               float("nan"), float("nan"))

    def _send_home(self, t: float | None = None):
        lat, lon, alt = self._geodetic(self._home_r)
        x, y, z = enu_to_ned(self._home_r)
        self._tx.home_position_send(lat, lon, alt, x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    int(self.plant.t * 1e6))

    def _send_ext_state(self, t: float | None = None):
        fcu = self.fcu
        if self.plant.state.on_ground:
            ls = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif (fcu.main_mode, fcu.sub_mode) == (MAIN_AUTO, SUB_LAND):
            ls = mavlink.MAV_LANDED_STATE_LANDING
        else:
            ls = mavlink.MAV_LANDED_STATE_IN_AIR
        self._tx.extended_sys_state_send(mavlink.MAV_VTOL_STATE_MC, ls)

    def _send_battery(self, t: float | None = None):
        b = self.plant.battery()
        cells = [65535] * 10
        for i in range(min(b.cells, 10)):
            cells[i] = int(round(b.voltage_v / b.cells * 1000))
        cur = int(np.clip(round(b.current_a * 100), -32768, 32767))
        rem = int(np.clip(round(b.remaining * 100), 0, 100))
        energy_hj = int(b.consumed_mah * 3.6 * b.ocv_v / 100)
        self._tx.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500,
                                     cells, cur, int(b.consumed_mah), energy_hj, rem)

    def prearm_failures(self) -> list[tuple[str, str]]:
        """The flight stack's failing pre-arm checks now: (sensor, reason); [] = arming accepted."""
        return self.fcu.prearm_failures(self.plant.t)

    def _send_sys_status(self, t: float | None = None):
        """SYS_STATUS as PX4 fills it: present = enabled = what the vehicle has; a failing pre-arm check
        clears its sensor's health bit; MAV_SYS_STATUS_PREARM_CHECK is in health (only) while arming
        would be accepted (MAVSDK: health.is_armable)."""
        b = self.plant.battery()
        health = _SENSORS
        fails = self.fcu.prearm_failures(self.plant.t)
        for sensor, _ in fails:
            health &= ~_SENSOR_BITS[sensor]
        if not fails:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        cur = int(np.clip(round(b.current_a * 100), -32768, 32767))
        rem = int(np.clip(round(b.remaining * 100), 0, 100))
        mv = int(np.clip(round(b.voltage_v * 1000), 0, 65535))
        self._tx.sys_status_send(_SENSORS, _SENSORS, health, 300, mv, cur, rem, 0,
                                 min(self.stats["garbage"], 65535), 0, 0, 0, 0)

    def statustext(self, severity: int, text: str):
        self._tx.statustext_send(severity, text.encode()[:50])

    def _ack(self, command: int, result: int, sysid=0, compid=0):
        if self.face is not None:           # hook: VehicleCommandAck to the command's source
            self.face.command_ack(command, result, sysid, compid)
            return
        self._tx.command_ack_send(command, result, 0, 0, sysid, compid)

    # ------------------------------------------------------------------ receiving
    def poll(self, timeout: float = 0.0) -> int:
        """Read and handle every waiting datagram (wait up to timeout for the first)."""
        if self.face is not None:           # hook: the face's inbound messages, handled in this thread
            return self.face.poll(timeout)
        if self._sock is None:
            if timeout > 0:
                time.sleep(timeout)
            return 0
        n = 0
        if timeout > 0:
            try:
                r, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError):
                return 0
            if not r:
                return 0
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:          # e.g. ICMP port unreachable from a peer that went away
                self.stats["send_errors"] += 1
                continue
            n += 1
            self.stats["rx_bytes"] += len(data)
            self.handle_datagram(data, addr)
        return n

    def handle_datagram(self, data: bytes, addr=None) -> None:
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:
            self.stats["garbage"] += 1
            self._rx = mavlink.MAVLink(None, srcSystem=self.p.sysid, srcComponent=self.p.compid)
            self._rx.robust_parsing = True
            return
        good = 0
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats["garbage"] += 1
                continue
            good += 1
            self.stats["rx_msgs"] += 1
            try:
                self.handle_message(m)
            except Exception:
                self.stats["rejected"] += 1
        if good and addr is not None and addr not in self._peers and len(self._peers) < self.p.max_peers:
            self._peers.append(addr)
        if not msgs and data:
            self.stats["garbage"] += 1

    def setpoint_arrived(self, stamp: float) -> None:
        """Lockstep gate (called for every setpoint the flight stack took, by the MAVLink side and by a
        face): only a setpoint computed from this tick's data releases the next tick; a keep-alive repeat
        of an older one does not count.  ``stamp``: the state time it was computed from [s] on the sim
        clock (MAVLink time_usec / time_boot_ms, DDS ActuatorMotors.timestamp_sample); peers that send
        no stamp (0) release the tick as before."""
        if stamp > 0.0 and abs(stamp - self._t_tick_end) > self.p.sim_stamp_window_s:
            stamp = 0.0     # the peer's own clock (MAVSDK: host steady clock), not the sim's: unstamped
            self.stats["foreign_stamps"] = self.stats.get("foreign_stamps", 0) + 1
        if self._lockstep_misses >= self.p.lockstep_release_after:
            self.statustext(mavlink.MAV_SEVERITY_NOTICE, "lockstep: setpoints again, back in step")
        self._lockstep_misses = 0
        if stamp > 0.0:
            self._stamped_stream = True
            trace.record("emulator/setpoint_received", int(round(stamp * 1e6)) * 1000)
        if stamp <= 0.0 or stamp >= self._t_tick_end - 1.5e-3:
            self._new_setpoint = True
        else:
            self.stats["stale_setpoints"] = self.stats.get("stale_setpoints", 0) + 1

    def _for_us(self, m) -> bool:
        ts = getattr(m, "target_system", 0)
        return ts in (0, self.p.sysid)

    def handle_message(self, m) -> None:
        mid = m.get_msgId()
        if not self._for_us(m):
            return
        t = self.plant.t
        if mid in _SETPOINT_IDS:
            sp = self._decode_setpoint(m, t)
            if sp is None:
                self.stats["rejected"] += 1
                return
            self.stats["setpoints"] += 1
            if self._link_delay is not None:     # lockstep with a real-time-like link: it arrives later
                due = max(t + self._link_delay(), self._delayed[-1][0] if self._delayed else t)   # in order
                sp.t = due
                self._delayed.append((due, sp))
            else:
                self.fcu.on_setpoint(sp)
            # lockstep: the MAVLink node stamps setpoints with the time of the state they were computed
            # from (time_usec / time_boot_ms on the sim clock)
            us = (m.time_usec if mid == mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
                  else m.time_boot_ms * 1000)
            self.setpoint_arrived(int(us) * 1e-6)
            return
        if mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            self._command_acked(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                                m.get_srcSystem(), m.get_srcComponent())
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_INT:     # x, y: degE7 (or local); z as param 7
            self._command_acked(m.command, [m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z],
                                m.get_srcSystem(), m.get_srcComponent())
        elif mid == mavlink.MAVLINK_MSG_ID_SET_MODE:
            self._mode_request((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF, 0, 0)
        elif mid == mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL:
            self.fcu.on_manual(t, m.x, m.y, m.z, m.r)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 == 0:
                self._tx.timesync_send(int(t * 1e9), m.ts1)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for i, name in enumerate(self._params):
                self._send_param(name, i)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            names = list(self._params)
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="ignore")
            name = name.rstrip("\x00")
            if m.param_index >= 0 and m.param_index < len(names):
                name = names[m.param_index]
            if name in self._params:
                self._send_param(name, names.index(name))
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="ignore")
            name = name.rstrip("\x00")
            if name in self._params:
                typ = self._params[name][1]
                if typ == mavlink.MAV_PARAM_TYPE_INT32:       # bytewise, as PX4 (the peer's type is ours)
                    value = float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
                else:
                    value = float(m.param_value)
                if math.isfinite(value):
                    self._params[name] = (value, typ)
                idx = list(self._params).index(name)
                self._send_param(name, idx)
                # and again shortly after, unsolicited, as PX4 sends every changed parameter on all links
                # (src/modules/mavlink/mavlink_parameters.cpp, send_untransmitted): ground software that
                # watches a parameter (MAVSDK's failure plugin: SYS_FAILURE_EN) learns of the change
                self.call(lambda: self._send_param(name, idx))
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            self._tx.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), 0)

    def _send_param(self, name: str, index: int):
        """PARAM_VALUE as PX4 sends it: an INT32's bytes in the float field (bytewise encoding)."""
        v, typ = self._params[name]
        if typ == mavlink.MAV_PARAM_TYPE_INT32:
            v = struct.unpack("<f", struct.pack("<i", int(v)))[0]
        self._tx.param_value_send(name.encode(), v, typ, len(self._params), index)

    def _command_acked(self, cmd: int, prm: list, src_sys: int, src_comp: int):
        """Every command gets a COMMAND_ACK, as from PX4: a handler error is MAV_RESULT_FAILED with a
        STATUSTEXT saying why (nothing fails silently)."""
        try:
            self._command(cmd, [float(x) for x in prm], src_sys, src_comp)
        except Exception as e:  # noqa: BLE001 - the peer must hear about it
            self.stats["command_errors"] = self.stats.get("command_errors", 0) + 1
            self._ack(cmd, mavlink.MAV_RESULT_FAILED, src_sys, src_comp)
            self.statustext(mavlink.MAV_SEVERITY_ERROR, f"command {cmd} failed: {type(e).__name__}"[:50])

    def _command(self, cmd: int, prm: list, src_sys: int, src_comp: int):
        """``prm``: the 7 parameters; NaN is PX4's "not set" (MAVSDK sends unused ones as NaN)."""
        fcu, t, st = self.fcu, self.plant.t, self.plant.state

        def num(i: int, default: float = 0.0) -> float:
            return prm[i] if math.isfinite(prm[i]) else default
        ACC, DEN, UNS = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            was_armed = fcu.armed
            ok, why = fcu.request_arm(t, num(0) > 0.5, force=int(num(1)) == FORCE_MAGIC)
            if not ok:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, why)
            elif fcu.armed and not was_armed:      # PX4 sets home at arming
                self._home_r = np.array(st.r_WB, dtype=float)
            self._ack(cmd, ACC if ok else DEN, src_sys, src_comp)
            self._flush_events()
            self._send_heartbeat()
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if int(num(0)) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._mode_request(int(num(1)), int(num(2)), src_sys, src_comp)
            else:
                self._ack(cmd, DEN, src_sys, src_comp)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            ok, why = fcu.takeoff(t, st, num(6) or None)
            if not ok:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, why)
            self._ack(cmd, ACC if ok else DEN, src_sys, src_comp)
            self._flush_events()
        elif cmd in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            ok, _ = fcu.request_mode(t, *MODES["LAND"], st)
            self._ack(cmd, ACC if ok else DEN, src_sys, src_comp)
            self._flush_events()
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            # param2: interval in us; 0 = the stream's default rate, -1 = off (MAVLink message interval
            # protocol, as PX4's mavlink_receiver set_message_interval)
            key = _STREAM_KEYS.get(int(num(0, -1)))
            if key is None or not math.isfinite(prm[1]):
                self._ack(cmd, UNS if key is None else DEN, src_sys, src_comp)
                return
            if prm[1] == 0:
                rate = self._default_rates[key]
            elif prm[1] < 0:
                rate = 0.0
            else:
                rate = float(np.clip(1e6 / prm[1], 0.1, 1000.0))
            self._rates[key] = rate
            self._next[key] = t
            if key == "imu":
                self._imu_clock.reset(rate if rate > 0 else 1e-6, t)
            self._ack(cmd, ACC, src_sys, src_comp)
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(num(0, -1))
            key = _STREAM_KEYS.get(msg_id)
            if key is None:
                self._ack(cmd, UNS, src_sys, src_comp)
                return
            rate = self._rates[key]
            self._ack(cmd, ACC, src_sys, src_comp)
            self._tx.message_interval_send(msg_id, int(round(1e6 / rate)) if rate > 0 else -1)
        elif cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            want = int(num(0, -1)) if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE else mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            key = _STREAM_KEYS.get(want)
            if want == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(cmd, ACC, src_sys, src_comp)
                self._send_version()
            elif key is not None and key != "imu":
                self._ack(cmd, ACC, src_sys, src_comp)
                self._senders[key](t)
            else:
                self._ack(cmd, UNS, src_sys, src_comp)
        elif cmd == mavlink.MAV_CMD_INJECT_FAILURE:
            # PX4 failure injection (docs: "System Failure Injection"; needs SYS_FAILURE_EN = 1, else
            # DENIED): a sensor switched off fails its pre-arm check and clears its SYS_STATUS health bit
            unit, ftype = int(num(0, -1)), int(num(1, -1))
            if self._params["SYS_FAILURE_EN"][0] != 1:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Failure injection disabled (SYS_FAILURE_EN)")
                self._ack(cmd, DEN, src_sys, src_comp)
            elif unit not in _FAILURE_UNITS or (ftype != mavlink.FAILURE_TYPE_OK and ftype not in _FAILURE_TYPES):
                self._ack(cmd, UNS, src_sys, src_comp)
            else:
                sensor = _FAILURE_UNITS[unit]
                if ftype == mavlink.FAILURE_TYPE_OK:
                    fcu.sensor_failures.pop(sensor, None)
                else:
                    fcu.sensor_failures[sensor] = _FAILURE_TYPES[ftype]
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Failure injection: {sensor} "
                                f"{'ok' if ftype == mavlink.FAILURE_TYPE_OK else _FAILURE_TYPES[ftype]}")
                self._ack(cmd, ACC, src_sys, src_comp)
                self._send_sys_status()
        else:
            self._ack(cmd, UNS, src_sys, src_comp)

    def _mode_request(self, main: int, sub: int, src_sys: int, src_comp: int, first: bool = True) -> None:
        """A mode change, ACKed as DO_SET_MODE.  OFFBOARD without an offboard signal yet is decided at
        the next tick, as PX4's commander decides in its own cycle after the MAVLink receiver has
        published what came in with the command: MAVSDK's offboard.start() right after its first
        setpoint can put the mode command on the wire ahead of that setpoint."""
        fcu, t = self.fcu, self.plant.t
        if first and main == MAIN_OFFBOARD and not fcu.offboard_stream_ok(t):
            self.call(lambda: self._mode_request(main, sub, src_sys, src_comp, first=False))
            return
        ok, _ = fcu.request_mode(t, main, sub, self.plant.state)
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
                  src_sys, src_comp)
        self._flush_events()
        self._send_heartbeat()

    def _send_version(self):
        # PX4's capabilities (src/modules/mavlink/streams/AUTOPILOT_VERSION.hpp) without FTP and missions
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | _CAP_SET_ACTUATOR_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        v = (1 << 24) | (13 << 16) | (3 << 8) | 255   # "1.13.3 release": the last PX4 with actuator targets
        self._tx.autopilot_version_send(caps, v, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 1)

    def _decode_setpoint(self, m, t: float) -> Setpoint | None:
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            mask = m.type_mask
            q_WB = None
            if not mask & 128:
                qw, qx, qy, qz = m.q
                q = np.array([qx, qy, qz, qw], dtype=float)
                n = float(np.linalg.norm(q))
                if not np.all(np.isfinite(q)) or abs(n - 1.0) > 0.1:
                    return None
                q_WB = q_ned_frd_to_enu_flu(q / n)
            rates = None
            if (mask & 7) != 7:
                r = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], dtype=float)
                r = np.where([mask & 1, mask & 2, mask & 4], 0.0, r)
                if not np.all(np.isfinite(r)):
                    return None
                rates = r * _FRD
            thrust = self.fcu.setpoint.thrust if (mask & 64 and self.fcu.setpoint) else m.thrust
            if not math.isfinite(thrust):
                return None
            if q_WB is None and rates is None:
                return None
            return Setpoint("attitude", t, q_WB=q_WB, rates_B=rates, thrust=float(np.clip(thrust, 0.0, 1.0)))
        if mid == mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            if m.group_mlx != 0:
                return None
            c = np.array(m.controls[:6], dtype=float)
            if not np.all(np.isfinite(c)):
                return None
            return Setpoint("actuator", t, motors=np.clip(c, -1.0, 1.0))
        if mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
                return None
            mask = m.type_mask
            nan = float("nan")

            def vec(vals, bit0):
                v = [nan if mask & (bit0 << k) else float(vals[k]) for k in range(3)]
                return ned_to_enu(v)
            r = vec((m.x, m.y, m.z), 1)
            v = vec((m.vx, m.vy, m.vz), 8)
            a = vec((m.afx, m.afy, m.afz), 64)
            yaw = None if mask & 1024 or not math.isfinite(m.yaw) else math.pi / 2 - m.yaw
            if np.all(np.isnan(r)) and np.all(np.isnan(v)) and np.all(np.isnan(a)):
                return None
            return Setpoint("position", t, r_W=r, v_W=v, a_W=a, yaw=yaw)
        return None


# ====================================================================== batch runs / CLI

def load_vehicle(path: str | None):
    """(Vehicle, PlantParams) from a vehicle file, or defaults (hex_bidir)."""
    from safemav.common import params as prm
    from .schema import SimConfig
    if path is None:
        from pathlib import Path
        default = Path(__file__).resolve().parents[3] / "params" / "vehicles" / "hex_bidir.yaml"
        if not default.exists():
            cfg = SimConfig()
            return cfg.vehicle, cfg.plant
        path = str(default)
    cfg = prm.load(SimConfig, [path], "sim")
    return cfg.vehicle, cfg.plant


def run_hover(duration_s: float = 20.0, seed: int = 0, altitude_m: float = 1.5,
              gust_sigma_mps: float = 0.5, vehicle_file: str | None = None) -> dict:
    """Take off with the emulator's own controller, hold a point for duration_s in gusty air.

    The flight stack sees ground truth (like PX4 with a good EKF); mocap/IMU noise does not
    enter.  Returns metrics: hover RMSE (3-D, over the hold), max error, real-time factor."""
    vehicle, pp = load_vehicle(vehicle_file)
    pp = dataclasses.replace(pp, seed=int(seed), wind=dataclasses.replace(
        pp.wind, gust_sigma_mps=(gust_sigma_mps, gust_sigma_mps, gust_sigma_mps / 3)))
    plant = Plant(vehicle, pp, seed=seed)
    emu = Px4Emulator(plant, EmulatorParams(), udp=None, bind=None)
    wall0 = time.perf_counter()
    emu.fcu.takeoff(plant.t, plant.state, altitude_m)
    target = np.array([plant.state.r_WB[0], plant.state.r_WB[1], altitude_m])
    t_settle = None
    err = []
    while True:
        info = emu.tick()
        if t_settle is None:
            if emu.fcu.mode_name == "LOITER":
                t_settle = info.t + 3.0
            elif info.t > 30:
                break
            continue
        if info.t >= t_settle:
            err.append(info.truth.r_WB - target)
            if info.t >= t_settle + duration_s:
                break
    wall = time.perf_counter() - wall0
    e = np.array(err) if err else np.full((1, 3), np.nan)
    norms = np.linalg.norm(e, axis=1)
    return {"name": "sim_hover", "duration_s": float(duration_s), "seed": int(seed),
            "gust_sigma_mps": gust_sigma_mps, "hover_rmse_m": float(np.sqrt(np.mean(norms ** 2))),
            "hover_rmse_xy_m": float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
            "hover_rmse_z_m": float(np.sqrt(np.mean(e[:, 2] ** 2))), "max_err_m": float(np.max(norms)),
            "sim_time_s": float(plant.t), "wall_s": wall, "real_time_factor": float(plant.t / wall),
            "crashed": bool(plant.state.crashed), "battery_v": plant.battery().voltage_v}


def _addr(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return (host or "127.0.0.1", int(port))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="safemav-px4-emulator", description=__doc__.split("\n")[0])
    ap.add_argument("--udp", default="127.0.0.1:14540", help="where to send MAVLink (GCS / MAVLink node)")
    ap.add_argument("--bind", default="127.0.0.1:14580", help="local address to receive on")
    ap.add_argument("--vehicle", default=None, help="vehicle parameter file (params/vehicles/*.yaml)")
    ap.add_argument("--realtime", action="store_true", help="follow the wall clock")
    ap.add_argument("--no-lockstep", action="store_true", help="free-run even in OFFBOARD")
    ap.add_argument("--speed-factor", type=float, default=1.0,
                    help="free-run limit x real time (0 = none); 1 as PX4 SITL: peers stream in wall time and "
                         "PX4's offboard timeout (COM_OF_LOSS_T) counts sim time")
    ap.add_argument("--duration", type=float, default=None, help="stop after this sim time (s)")
    ap.add_argument("--seed", type=int, default=None)
    a = ap.parse_args(argv)
    vehicle, pp = load_vehicle(a.vehicle)
    plant = Plant(vehicle, pp, seed=a.seed)
    ep = EmulatorParams(realtime=a.realtime, lockstep=not a.no_lockstep, max_speed_factor=a.speed_factor)
    emu = Px4Emulator(plant, ep, udp=_addr(a.udp), bind=_addr(a.bind))
    print(f"px4 emulator: {vehicle.name}, sending to {a.udp}, listening on {a.bind}", file=sys.stderr)
    try:
        emu.run(until_t=a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    print(json.dumps({"t": plant.t, **emu.stats}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
