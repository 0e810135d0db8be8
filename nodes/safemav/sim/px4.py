"""A PX4-like flight stack for the emulated PixRacer (pure: no sockets, no clock, no threads).

Commander (arming rules with PX4's pre-arm checks, modes, offboard rules and failsafe), a position
controller (POSCTL / AUTO hold, take-off, land), attitude P → rate PI control, and a PX4-style mixer
in command space (normalised thrust 0..1 maps to motor commands as on PX4 with THR_MDL_FAC = 0, so
the hover command depends on battery voltage, as in thesis Fig 3.4).

Offboard as PX4's commander (src/modules/commander/Commander.cpp, offboard_control_update): every
setpoint message is a proof of life; OFFBOARD is available from the first one on and lost
COM_OF_LOSS_T after the last one (a hysteresis from true to false only), so one setpoint then a mode
switch is enough (MAVSDK's offboard.start()).  Which rule comes from where: README.md of this package.

Everything here is in ENU/FLU; the MAVLink side (:mod:`safemav.sim.emulator`) converts from
PX4's NED/FRD before calling in.  Time is the simulation time passed in by the caller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.params import param, section
from safemav.common.vehicle import G, Vehicle, allocation_matrix

from .px4_attitude import Px4AttitudeParams

# PX4 custom main modes / auto sub modes (px4_custom_mode.h)
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6

MODES = {  # name -> (main, sub)
    "MANUAL": (MAIN_MANUAL, 0), "STABILIZED": (MAIN_STABILIZED, 0), "ALTCTL": (MAIN_ALTCTL, 0),
    "POSCTL": (MAIN_POSCTL, 0), "OFFBOARD": (MAIN_OFFBOARD, 0), "ACRO": (MAIN_ACRO, 0),
    "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF), "LOITER": (MAIN_AUTO, SUB_LOITER), "LAND": (MAIN_AUTO, SUB_LAND),
    "RTL": (MAIN_AUTO, SUB_RTL), "MISSION": (MAIN_AUTO, SUB_MISSION),
}
MODE_NAMES = {v: k for k, v in MODES.items()}

FORCE_MAGIC = 21196   # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross costs ~40 us on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _clip(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class Px4Params:
    """Gains and rules of the emulated flight stack (PX4 defaults where PX4 has one)."""
    att_p: tuple[float, ...] = param([6.5, 6.5, 2.8], length=3, gt=0, hi=30, unit="1/s",
                                     doc="MC_ROLL_P, MC_PITCH_P, MC_YAW_P")
    rate_p: tuple[float, ...] = param([18.0, 18.0, 7.0], length=3, gt=0, hi=200, unit="1/s", assumed=True,
                                      doc="rate loop in angular-acceleration units (alpha = k * e_w)")
    rate_i: tuple[float, ...] = param([24.0, 24.0, 4.0], length=3, lo=0, hi=200, unit="1/s^2", assumed=True,
                                      doc="I/P ratio of PX4 MC_ROLLRATE_I/P (0.2/0.15)")
    rate_max: tuple[float, ...] = param([3.8, 3.8, 3.5], length=3, gt=0, hi=20, unit="rad/s",
                                        doc="MC_ROLLRATE_MAX 220 deg/s, MC_YAWRATE_MAX 200 deg/s")
    pos_p: tuple[float, ...] = param([0.95, 0.95, 1.0], length=3, gt=0, hi=10, unit="1/s",
                                     doc="MPC_XY_P, MPC_XY_P, MPC_Z_P")
    vel_p: tuple[float, ...] = param([1.8, 1.8, 4.0], length=3, gt=0, hi=20, unit="1/s",
                                     doc="MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC")
    vel_i: tuple[float, ...] = param([0.4, 0.4, 2.0], length=3, lo=0, hi=20, unit="1/s^2",
                                     doc="MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC")
    vel_d: tuple[float, ...] = param([0.2, 0.2, 0.0], length=3, lo=0, hi=5, unit="-",
                                     doc="MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC")
    vel_max_xy: float = param(5.0, gt=0, hi=20, unit="m/s", doc="MPC_XY_VEL_MAX (reduced)")
    vel_max_up: float = param(3.0, gt=0, hi=10, unit="m/s", doc="MPC_Z_VEL_MAX_UP")
    vel_max_down: float = param(1.5, gt=0, hi=10, unit="m/s", doc="MPC_Z_VEL_MAX_DN")
    tilt_max_rad: float = param(0.785, gt=0.05, lt=1.5, unit="rad", doc="MPC_TILTMAX_AIR 45 deg")
    takeoff_speed: float = param(1.5, gt=0, hi=5, unit="m/s", doc="MPC_TKO_SPEED")
    takeoff_alt_m: float = param(2.5, gt=0.2, hi=100, unit="m", doc="MIS_TAKEOFF_ALT")
    land_speed: float = param(0.7, gt=0.05, hi=5, unit="m/s", doc="MPC_LAND_SPEED")
    idle_command: float = param(0.08, lo=0, hi=0.3, doc="normalised motor command when armed (PWM_MIN)")
    offboard_loss_s: float = param(0.5, gt=0, hi=10, unit="s",
                                   doc="COM_OF_LOSS_T (PX4 default 1.0): OFFBOARD is lost this long after the "
                                       "last setpoint; then land in the air (COM_OBL_ACT 0), Position on the ground")
    disarm_land_s: float = param(2.0, lo=0, hi=60, unit="s", doc="COM_DISARM_LAND (0 = off)")
    disarm_preflight_s: float = param(10.0, lo=0, hi=600, unit="s", doc="COM_DISARM_PRFLT (0 = off)")
    battery_min_remaining: float = param(0.15, lo=0, hi=1, doc="arming needs this state of charge")
    attitude: Px4AttitudeParams = section(Px4AttitudeParams)   # the inner loop's own estimate (issue 19)


@dataclass
class Setpoint:
    kind: str                       # "attitude" | "actuator" | "position"
    t: float                        # sim time it arrived
    q_WB: np.ndarray | None = None  # attitude (ENU/FLU)
    rates_B: np.ndarray | None = None
    thrust: float = 0.0             # normalised 0..1
    motors: np.ndarray | None = None
    r_W: np.ndarray | None = None   # position mode: position (nan = unused)
    v_W: np.ndarray | None = None
    a_W: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


class FlightStack:
    """Commander + controllers.  Call :meth:`update` at the rate-loop rate with the state.

    Events (for STATUSTEXT) accumulate in ``events`` as (severity, text); the caller drains it.
    """

    def __init__(self, vehicle: Vehicle, params: Px4Params | None = None):
        self.vehicle = vehicle
        self.p = params or Px4Params()
        self.armed = False
        self.main_mode, self.sub_mode = MAIN_POSCTL, 0
        self.events: list[tuple[int, str]] = []
        self.setpoint: Setpoint | None = None
        self.t_setpoint = -math.inf          # sim time of the last setpoint (offboard proof of life)
        self.sensor_failures: dict[str, str] = {}   # injected (MAV_CMD_INJECT_FAILURE): sensor -> failure type
        self.hold_r: np.ndarray | None = None
        self.hold_yaw = 0.0
        self.manual = np.array([0.0, 0.0, 500.0, 0.0])   # MANUAL_CONTROL x, y, z, r
        self.manual_t = -1e9
        self.landed = True
        self.was_airborne = False
        self.t_armed = 0.0
        self.t_landed = 0.0
        self.failsafe = False
        self.crashed = False
        self.battery_remaining = 1.0
        self.voltage = 16.8
        self.takeoff_target: np.ndarray | None = None
        A = allocation_matrix(vehicle.arm_length_m, vehicle.propulsion)
        self._Apinv = np.linalg.pinv(A)[:, :3]           # moment -> thrust deltas (6x3)
        self.J = vehicle.J
        self._reset_integrators()
        self.last_cmd = np.zeros(6)
        self.n_offboard_losses = 0

    # ------------------------------------------------------------------ helpers
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main_mode, self.sub_mode), f"{self.main_mode}.{self.sub_mode}")

    def _event(self, sev: int, text: str) -> None:
        self.events.append((sev, text[:50]))

    def _reset_integrators(self):
        self._rate_int = np.zeros(3)
        self._vel_int = np.zeros(3)
        self._vel_prev = None

    def offboard_stream_ok(self, t: float) -> bool:
        """PX4's offboard_control_signal_lost, negated: a setpoint within COM_OF_LOSS_T (sim time)."""
        return t - self.t_setpoint <= self.p.offboard_loss_s

    def prearm_failures(self, t: float) -> list[tuple[str, str]]:
        """Failing pre-arm checks as (SYS_STATUS sensor, PX4's reason), [] when arming would be accepted.

        The subset of PX4's health and arming checks this vehicle can fail (PX4 1.13
        src/modules/commander/Arming/PreFlightCheck/checks/*.cpp, 1.14+
        src/modules/commander/HealthAndArmingChecks/checks/*.cpp): sensors switched off by failure
        injection (gyro, accel, mag, baro), battery below the arming minimum, a detected crash, a mode
        that cannot be armed in, OFFBOARD without an offboard signal."""
        out = []
        for sensor, what in (("gyro", "Gyro Sensor 0 missing"), ("accel", "Accel Sensor 0 missing"),
                             ("mag", "Compass Sensor 0 missing"), ("baro", "Barometer 0 missing")):
            if sensor in self.sensor_failures:
                out.append((sensor, "Preflight Fail: " + what))
        if self.battery_remaining < self.p.battery_min_remaining:
            out.append(("battery", "Arming denied: battery low"))
        if self.crashed:
            out.append(("attitude", "Arming denied: crash detected"))
        if (self.main_mode, self.sub_mode) == (MAIN_AUTO, SUB_LAND):
            out.append(("mode", "Arming denied: not in armable mode"))
        if self.main_mode == MAIN_OFFBOARD and not self.offboard_stream_ok(t):
            out.append(("mode", "Arming denied: no offboard signal"))
        return out

    # ------------------------------------------------------------------ inputs
    def on_setpoint(self, sp: Setpoint, proof_of_life: bool = True) -> None:
        """A setpoint from the offboard link.  Over MAVLink every setpoint message is the offboard signal
        (PX4's mavlink_receiver publishes offboard_control_mode with it); over uXRCE-DDS it is not
        (``proof_of_life=False``): only OffboardControlMode is, see :meth:`on_offboard_signal`."""
        self.setpoint = sp
        if proof_of_life:
            self.t_setpoint = max(self.t_setpoint, sp.t)

    def on_offboard_signal(self, t: float) -> None:
        """uXRCE-DDS hook: an OffboardControlMode with a control flag set arrived at sim time t (PX4's
        commander, offboard_control_update(): that, not a setpoint, keeps offboard available)."""
        self.t_setpoint = max(self.t_setpoint, t)

    def allocate(self, M_B, thrust_n: float) -> np.ndarray:
        """uXRCE-DDS hook for OffboardControlMode.thrust_and_torque: PX4's control allocation of a body
        moment M_B [N m] (FLU) and a collective thrust [N] to motor commands, with the rate loop off.  It is
        this flight stack's mixer (pseudo-inverse of the vehicle's effectiveness, yaw gives way first, no
        reversal: PX4's allocator knows neither failures nor the thesis's direction patterns)."""
        c_T = float(self.vehicle.propulsion.command_from_thrust(max(float(thrust_n), 0.0) / 6.0, self.voltage))
        return self._mix(np.asarray(M_B, dtype=float), c_T)

    def on_manual(self, t: float, x: float, y: float, z: float, r: float) -> None:
        self.manual = np.array([x, y, z, r], dtype=float)
        self.manual_t = t

    def request_arm(self, t: float, arm: bool, force: bool = False) -> tuple[bool, str]:
        if arm:
            if self.armed:
                return True, "already armed"
            if not force:
                if not self.landed:
                    return False, "Arming denied: not landed"
                fails = self.prearm_failures(t)
                if fails:
                    return False, fails[0][1]
            self.armed = True
            self.t_armed = t
            self.was_airborne = False
            self._reset_integrators()
            self._event(6, "Armed by external command")
            return True, "armed"
        if not self.armed:
            return True, "already disarmed"
        if not self.landed and not force:
            return False, "Disarming denied: not landed"
        self._disarm("Disarmed by external command")
        return True, "disarmed"

    def _disarm(self, why: str):
        self.armed = False
        self._reset_integrators()
        self._event(6, why)

    def request_mode(self, t: float, main: int, sub: int, state=None) -> tuple[bool, str]:
        name = MODE_NAMES.get((main, sub))
        if main == MAIN_AUTO and sub == 0:
            sub = SUB_LOITER
            name = "LOITER"
        if name is None:
            return False, f"unsupported mode {main}.{sub}"
        if main == MAIN_OFFBOARD and not self.offboard_stream_ok(t):
            self._event(4, "Switching to Offboard denied: no signal")
            return False, "offboard: no setpoint stream"
        if (main, sub) == (MAIN_AUTO, SUB_TAKEOFF) and not self.armed:
            return False, "takeoff needs arming"
        self._set_mode(main, sub, state)
        return True, name

    def _set_mode(self, main, sub, state=None):
        if (main, sub) != (self.main_mode, self.sub_mode):
            self.main_mode, self.sub_mode = main, sub
            if state is not None:
                self._capture_hold(state)
            self._event(6, f"Mode: {self.mode_name}")
            if main == MAIN_AUTO and sub == SUB_RTL:   # no home logic: land in place
                self.sub_mode = SUB_LAND

    def _capture_hold(self, st):
        self.hold_r = np.array(st.r_WB, dtype=float)
        self.hold_yaw = quat.yaw(st.q_WB)
        self._vel_int[:] = 0.0

    def takeoff(self, t: float, st, alt: float | None) -> tuple[bool, str]:
        if not self.armed:
            ok, why = self.request_arm(t, True)
            if not ok:
                return False, why
        z = self.p.takeoff_alt_m if alt is None or not math.isfinite(alt) else float(alt)
        self._capture_hold(st)
        self.takeoff_target = np.array([st.r_WB[0], st.r_WB[1], max(z, st.r_WB[2] + 0.3)])
        self.hold_r = np.array(st.r_WB, dtype=float)
        self._set_mode(MAIN_AUTO, SUB_TAKEOFF)
        return True, "takeoff"

    # ------------------------------------------------------------------ commander tick
    def supervise(self, t: float, st, landed: bool, crashed: bool, battery_remaining: float, voltage: float):
        """Landed detection, auto-disarm, offboard loss failsafe (call every control tick)."""
        self.battery_remaining = battery_remaining
        self.voltage = voltage
        if crashed and not self.crashed:
            self._event(2, "Crash detected")
        self.crashed = crashed
        if landed != self.landed:
            self.landed = landed
            self.t_landed = t
            self._event(6, "Landing detected" if landed else "Takeoff detected")
        if not landed and self.armed:
            self.was_airborne = True
        if self.hold_r is None:
            self._capture_hold(st)
        if self.main_mode == MAIN_OFFBOARD and not self.offboard_stream_ok(t):
            self.n_offboard_losses += 1
            self.failsafe = True
            if self.armed and not landed:
                self._event(3, "Failsafe: offboard lost, landing")
                self._set_mode(MAIN_AUTO, SUB_LAND, st)
            else:
                self._event(4, "Offboard lost: switching to Position")
                self._set_mode(MAIN_POSCTL, 0, st)
        if self.armed and landed:
            if self.was_airborne and self.p.disarm_land_s > 0 and t - self.t_landed >= self.p.disarm_land_s:
                self._disarm("Disarmed: landed")
                if self.main_mode == MAIN_AUTO:
                    self._set_mode(MAIN_POSCTL, 0, st)
            elif (not self.was_airborne and self.p.disarm_preflight_s > 0
                  and t - self.t_armed >= self.p.disarm_preflight_s
                  and not (self.main_mode == MAIN_AUTO and self.sub_mode == SUB_TAKEOFF)):
                self._disarm("Disarmed: no takeoff")
        if (self.main_mode, self.sub_mode) == (MAIN_AUTO, SUB_TAKEOFF) and self.takeoff_target is not None:
            if st.r_WB[2] >= self.takeoff_target[2] - 0.1:
                self.hold_r = self.takeoff_target.copy()
                self._set_mode(MAIN_AUTO, SUB_LOITER)

    # ------------------------------------------------------------------ control
    def update(self, t: float, dt: float, st) -> np.ndarray:
        """Motor commands (6,) in [-1, 1] for the state st (PlantState-like, ENU/FLU)."""
        if not self.armed:
            self.last_cmd = np.zeros(6)
            return self.last_cmd
        sp = self.setpoint
        mode = (self.main_mode, self.sub_mode)
        if self.main_mode == MAIN_OFFBOARD and sp is not None and sp.kind == "actuator":
            cmd = _clip(sp.motors, -1.0, 1.0)
            if not self.vehicle.propulsion.bidirectional:
                cmd = np.maximum(cmd, 0.0)
            self.last_cmd = cmd
            return cmd
        rates_ff = np.zeros(3)
        if self.main_mode == MAIN_OFFBOARD and sp is not None and sp.kind == "attitude":
            q_sp, thrust = sp.q_WB, sp.thrust
            if sp.rates_B is not None:
                rates_ff = sp.rates_B
            if q_sp is None:   # rates only
                return self._rate_and_mix(dt, st, sp.rates_B if sp.rates_B is not None else np.zeros(3), thrust)
        elif self.main_mode in (MAIN_MANUAL, MAIN_STABILIZED, MAIN_ACRO):
            x, y, z, r = self.manual / 1000.0
            q_sp = quat.multiply(quat.from_yaw(quat.yaw(st.q_WB)), quat.from_euler(y * 0.6, x * 0.6, 0.0))
            thrust = float(_clip(z, 0.0, 1.0))
            rates_ff = np.array([0.0, 0.0, r * 2.0])
        else:
            a_sp, yaw_sp = self._position_control(t, dt, st, mode, sp)
            q_sp, thrust = self._acc_to_attitude(st, a_sp, yaw_sp)
        w_sp = self._attitude_control(st.q_WB, q_sp) + rates_ff
        return self._rate_and_mix(dt, st, w_sp, thrust)

    def _position_control(self, t, dt, st, mode, sp):
        p = self.p
        r, v = np.asarray(st.r_WB), np.asarray(st.v_WB)
        hold = self.hold_r if self.hold_r is not None else r.copy()
        yaw_sp = self.hold_yaw
        v_ff = np.zeros(3)
        a_ff = np.zeros(3)
        r_sp = hold.copy()
        if self.main_mode == MAIN_OFFBOARD and sp is not None and sp.kind == "position":
            # NaN entries are "unused" (type_mask): no position error on those axes
            if sp.r_W is not None:
                r_sp = np.where(np.isfinite(sp.r_W), sp.r_W, r)
            else:
                r_sp = r.copy()
            if sp.v_W is not None:
                v_ff = np.where(np.isfinite(sp.v_W), sp.v_W, 0.0)
            if sp.a_W is not None:
                a_ff = np.where(np.isfinite(sp.a_W), sp.a_W, 0.0)
            if sp.yaw is not None and math.isfinite(sp.yaw):
                yaw_sp = sp.yaw
            self.hold_r = r.copy()
            self.hold_yaw = yaw_sp
        elif mode == (MAIN_AUTO, SUB_TAKEOFF) and self.takeoff_target is not None:
            r_sp = np.array([self.takeoff_target[0], self.takeoff_target[1], r[2]])
            v_ff = np.array([0.0, 0.0, p.takeoff_speed])
        elif mode == (MAIN_AUTO, SUB_LAND):
            r_sp = np.array([hold[0], hold[1], r[2]])
            v_ff = np.array([0.0, 0.0, -p.land_speed])
        elif self.main_mode in (MAIN_POSCTL, MAIN_ALTCTL) and t - self.manual_t < 0.5:
            x, y, z, rr = self.manual
            sx, sy, sz = x / 1000.0, y / 1000.0, (z - 500.0) / 500.0
            c, s = math.cos(yaw_sp), math.sin(yaw_sp)
            v_ff = np.array([p.vel_max_xy * (c * sx - s * -sy), p.vel_max_xy * (s * sx + c * -sy),
                             (p.vel_max_up if sz > 0 else p.vel_max_down) * sz])
            self.hold_r = self.hold_r + v_ff * dt
            self.hold_yaw = self.hold_yaw - (rr / 1000.0) * 1.5 * dt
            r_sp = self.hold_r.copy()
            if self.landed and v_ff[2] <= 0:
                self.hold_r[2] = r[2]
        if self.landed and self.main_mode != MAIN_OFFBOARD and mode != (MAIN_AUTO, SUB_TAKEOFF) and r_sp[2] <= r[2] + 0.05:
            # on the ground with no reason to climb: idle
            self._vel_int[:] = 0.0
            return np.array([0.0, 0.0, -G]), yaw_sp
        kp, kv, ki, kd = (np.asarray(x) for x in (p.pos_p, p.vel_p, p.vel_i, p.vel_d))
        v_sp = kp * (r_sp - r) + v_ff
        vxy = np.linalg.norm(v_sp[:2])
        if vxy > p.vel_max_xy:
            v_sp[:2] *= p.vel_max_xy / vxy
        v_sp[2] = _clip(v_sp[2], -max(p.vel_max_down, p.land_speed), p.vel_max_up)
        e_v = v_sp - v
        dv = np.zeros(3) if self._vel_prev is None else (v - self._vel_prev) / dt
        self._vel_prev = v.copy()
        a_sp = kv * e_v + ki * self._vel_int - kd * dv + a_ff
        self._vel_int = _clip(self._vel_int + e_v * dt, -3.0, 3.0)
        return a_sp, yaw_sp

    def _acc_to_attitude(self, st, a_sp, yaw_sp):
        p = self.p
        F = np.asarray(a_sp, dtype=float) + np.array([0.0, 0.0, G])
        if F[2] < 0.1 * G:
            F[2] = 0.1 * G
        # tilt limit
        tilt = math.atan2(np.linalg.norm(F[:2]), F[2])
        if tilt > p.tilt_max_rad:
            k = F[2] * math.tan(p.tilt_max_rad) / np.linalg.norm(F[:2])
            F[:2] *= k
        z_B = F / np.linalg.norm(F)
        x_C = np.array([math.cos(yaw_sp), math.sin(yaw_sp), 0.0])
        y_B = _cross(z_B, x_C)
        y_B /= np.linalg.norm(y_B)
        x_B = _cross(y_B, z_B)
        q_sp = quat.from_matrix(np.column_stack([x_B, y_B, z_B]))
        C = quat.to_matrix(st.q_WB)
        T = self.vehicle.mass_kg * max(float(F @ C[:, 2]), 0.0)   # project on the present thrust axis
        thrust = float(self.vehicle.propulsion.command_from_thrust(T / 6.0, self.voltage))
        return q_sp, thrust

    def _attitude_control(self, q, q_sp):
        e = quat.multiply(quat.conjugate(q), q_sp)
        if e[3] < 0:
            e = -e
        w_sp = 2.0 * np.asarray(self.p.att_p) * e[:3]
        return _clip(w_sp, -np.asarray(self.p.rate_max), np.asarray(self.p.rate_max))

    def _rate_and_mix(self, dt, st, w_sp, thrust):
        p = self.p
        w = np.asarray(st.w_B)
        e = np.asarray(w_sp) - w
        alpha = np.asarray(p.rate_p) * e + np.asarray(p.rate_i) * self._rate_int
        if not self.landed:
            self._rate_int = _clip(self._rate_int + e * dt, -1.5, 1.5)
        M = self.J @ alpha + _cross(w, self.J @ w)
        cmd = self._mix(M, float(_clip(thrust, 0.0, 1.0)))
        self.last_cmd = cmd
        return cmd

    def _mix(self, M, c_T):
        """PX4-like mixer in command space with airmode-style desaturation (yaw gives way first)."""
        prop = self.vehicle.propulsion
        lo, hi = self.p.idle_command, 1.0
        c0 = max(c_T, lo)
        a2, a1, a0 = prop.pwm_coefficients(self.voltage)
        w0 = max(a2 * c0 * c0 + a1 * c0 + a0, 50.0)
        dfdc = 2.0 * prop.k_T_pos * w0 * (2.0 * a2 * c0 + a1)
        d_rp = self._Apinv[:, :2] @ M[:2] / dfdc
        d_y = self._Apinv[:, 2] * M[2] / dfdc
        u = c0 + d_rp + d_y
        if u.max() > hi or u.min() < lo:
            # 1) shrink yaw to the largest share that fits (PX4 mixer: yaw gives way first)
            base = c0 + d_rp
            k = 1.0
            for i in range(6):
                if d_y[i] > 1e-12:
                    k = min(k, (hi - base[i]) / d_y[i])
                elif d_y[i] < -1e-12:
                    k = min(k, (lo - base[i]) / d_y[i])
            u = base + max(k, 0.0) * d_y
            # 2) shift collective to fit roll/pitch (airmode), 3) scale roll/pitch
            if u.max() > hi or u.min() < lo:
                span = u.max() - u.min()
                if span <= hi - lo:
                    shift = hi - u.max() if u.max() > hi else lo - u.min()
                    u = u + shift
                else:
                    s = (hi - lo) / span
                    u = c0 + s * (d_rp + 0.0 * d_y)
                    u = u + (lo - u.min() if u.min() < lo else 0.0)
                    u = np.minimum(u, hi)
        return _clip(u, lo, hi)
