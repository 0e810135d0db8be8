"""Pure core of the uXRCE-DDS link to PX4 (issue 21): topic names, PX4 time, frames, outputs,
modes and the command/ack state machine.  No rclpy, no clock, no threads.

Frames: every NED/FRD ↔ ENU/FLU conversion is the MAVLink link's (``safemav.mavlink.core``: one
frames layer for both links); PX4's DDS messages carry quaternions as [w, x, y, z] like MAVLink's.

Outputs (``output_mode``):

* ``motors`` — safemav motor i's signed thrust f_i → ω_i (eq 2.8, k_T of the rotation direction) →
  c_i (eq 2.9 at the measured voltage), the MAVLink link's ``motor_controls``; then
  ``ActuatorMotors.control[motor_to_output[i]] = c_i``. PX4's convention for reversible motors
  (CA_R_REV bit k, sent as ``reversible_flags``): control in [-1, 1], negative = reverse thrust; a
  motor outside CA_R_REV takes [0, 1] and a negative command is clipped to 0 (counted). Controls no
  safemav motor drives are NaN (PX4: disarmed value).
* ``wrench`` — the NMPC's body wrench [M_B (N m), T (N)] (FLU) → FRD, normalised:
  ``VehicleThrustSetpoint.xyz = [0, 0, -T / thrust_scale]`` and
  ``VehicleTorqueSetpoint.xyz = M_FRD / torque_scale`` (clipped to [-1, 1], counted); PX4's control
  allocation makes the motor commands.
* ``attitude`` — q_WB (ENU/FLU) → q_NED_FRD, collective thrust [N] → normalised thrust with the
  MAVLink link's battery-voltage model, ``thrust_body = [0, 0, -c]``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common.vehicle import N_MOTORS, Propulsion, Vehicle
from safemav.mavlink import core as MC

from .params import PX4_MAX_MOTORS

# --------------------------------------------------------------------------------- PX4 constants
# VehicleCommand / VehicleCommandAck / VehicleStatus values (px4_msgs; the same numbers as MAVLink's)
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
ARM_FORCE_MAGIC = MC.ARM_FORCE_MAGIC
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_IN_PROGRESS = 0, 1, 5
RESULT_NAMES = MC.MAV_RESULT
ARMING_STATE_ARMED = 2
NAV_STATE_OFFBOARD = 14

# VehicleStatus.nav_state → the mode names the MAVLink link reports (FcuState.mode)
NAV_STATE_NAMES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO.MISSION", 4: "AUTO.LOITER", 5: "AUTO.RTL",
                   6: "POSCTL.SLOW", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD",
                   15: "STABILIZED", 17: "AUTO.TAKEOFF", 18: "AUTO.LAND", 19: "AUTO.FOLLOW_TARGET",
                   20: "AUTO.PRECLAND", 21: "ORBIT", 22: "AUTO.VTOL_TAKEOFF"}


def nav_state_name(nav_state: int) -> str:
    n = int(nav_state)
    if 23 <= n <= 30:
        return f"EXTERNAL{n - 22}"
    return NAV_STATE_NAMES.get(n, f"UNKNOWN({n})")


# --------------------------------------------------------------------------------- topics

def px4_topic(direction: str, name: str, message_version: int = 0, namespace: str = "") -> str:
    """The DDS topic PX4's uXRCE-DDS client uses: ``[/NS]/fmu/{in,out}/NAME`` with ``_vN`` appended when
    the message's MESSAGE_VERSION is N > 0 (PX4 v1.16+ versioned messages; 0 or absent = no suffix)."""
    if direction not in ("in", "out"):
        raise ValueError(f"direction {direction!r} must be 'in' or 'out'")
    ns = namespace.strip("/")
    base = f"/{ns}/fmu/{direction}/{name}" if ns else f"/fmu/{direction}/{name}"
    return f"{base}_v{int(message_version)}" if int(message_version) > 0 else base


# --------------------------------------------------------------------------------- time

def us_to_s(t_us: int) -> float:
    return int(t_us) * 1e-6


def s_to_us(t_s: float) -> int:
    """Graph time [s] → PX4 µs (uint64: clipped at 0)."""
    return max(int(round(t_s * 1e6)), 0)


class Px4Time:
    """PX4 timestamps ↔ the graph clock.

    Inbound: ``stamp(t_px4_s, rx_s, stream)`` maps a PX4 sample time into the graph clock with the
    MAVLink link's :class:`FcuClock` (``receive`` / ``fcu`` / ``fcu_offset``: the smallest observed
    reception offset, reset when either clock jumps). Outbound: ``px4_us(t_graph_s)`` is the
    ``timestamp`` of a /fmu/in message: the graph time (``synced``: PX4's client timesync turns agent
    time into PX4 time) or the graph time minus the learnt offset (``boot``: PX4 boot time; None until an
    offset is known)."""

    def __init__(self, stamp_mode: str = "fcu_offset", out_mode: str = "synced"):
        from safemav.mavlink.clock import FcuClock
        if out_mode not in ("synced", "boot"):
            raise ValueError(f"out_mode {out_mode!r} must be 'synced' or 'boot'")
        self.clock = FcuClock(stamp_mode)
        self._offset_clock = FcuClock("fcu_offset") if stamp_mode != "fcu_offset" else self.clock
        self.out_mode = out_mode
        self.offset_s: float | None = None      # graph time - PX4 time

    def stamp(self, t_px4_s: float, rx_s: float, stream: str) -> float:
        out = self.clock.stamp(t_px4_s, rx_s, stream)
        off = out if self._offset_clock is self.clock else self._offset_clock.stamp(t_px4_s, rx_s, stream)
        self.offset_s = off - t_px4_s
        return out

    def px4_us(self, t_graph_s: float) -> int | None:
        if self.out_mode == "synced":
            return s_to_us(t_graph_s)
        if self.offset_s is None:
            return None
        return s_to_us(t_graph_s - self.offset_s)


class MonotonicStream:
    """Rejects samples whose PX4 timestamp does not advance (repeats, out of order); a step back of
    more than ``reset_s`` is a PX4 reboot / clock reset and is taken."""

    def __init__(self, reset_s: float = 1.0):
        self.reset_s = reset_s
        self.last: int | None = None
        self.resets = 0

    def offer(self, t_us: int) -> str:
        t = int(t_us)
        if t <= 0:
            return "no_timestamp"
        if self.last is not None and t <= self.last:
            if self.last - t > self.reset_s * 1e6:
                self.last, self.resets = t, self.resets + 1
                return "ok"
            return "out_of_order"
        self.last = t
        return "ok"


# --------------------------------------------------------------------------------- inbound checks

def imu_from_sensor_combined(gyro_frd, acc_frd) -> tuple[np.ndarray, np.ndarray]:
    """SensorCombined gyro_rad / accelerometer_m_s2 (FRD) → (acc FLU, gyro FLU); ValueError if bad."""
    return MC.imu_from_highres(acc_frd, gyro_frd)


def attitude_from_px4(q_wxyz) -> np.ndarray:
    """VehicleAttitude.q / VehicleOdometry.q (q_NED_FRD, [w, x, y, z]) → q_WB (ENU/FLU) [x, y, z, w].
    PX4 marks an invalid quaternion with NaN in q[0]: ValueError, as for a zero or non-finite one."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or float(np.linalg.norm(q)) < 0.5:
        raise ValueError("invalid PX4 quaternion")
    return MC.q_enu_flu_from_px4(q)


@dataclass(frozen=True)
class Battery:
    voltage_v: float
    current_a: float          # ROS sign: negative = discharging (NaN unknown)
    percentage: float         # 0..1 or NaN
    temperature_c: float      # NaN unknown
    cells_v: list


def battery_from_px4(voltage_v, current_a, remaining, temperature, cells, cell_count, connected) -> Battery | None:
    """BatteryStatus → ROS conventions; None if not connected or no plausible voltage (0 = unknown)."""
    v = float(voltage_v)
    if not connected or not math.isfinite(v) or v <= 0:
        return None
    i = float(current_a)
    cur = -i if math.isfinite(i) and i != -1.0 else math.nan      # PX4: positive = discharging, -1 unknown
    r = float(remaining)
    pct = r if math.isfinite(r) and 0.0 <= r <= 1.0 else math.nan
    n = int(cell_count)
    cv = [float(c) for c in list(cells)[:n] if math.isfinite(float(c)) and float(c) > 0] if n > 0 else []
    t = float(temperature)
    return Battery(v, cur, pct, t if math.isfinite(t) else math.nan, cv)


# --------------------------------------------------------------------------------- outputs

@dataclass(frozen=True)
class ActuatorOut:
    control: list            # 12 floats, PX4 motor order, NaN = not driven
    reversible_flags: int
    commands: np.ndarray     # 6 normalised commands, safemav order (after clipping)
    saturated: np.ndarray    # 6 bools (the thrust model's saturation)
    reverse_blocked: np.ndarray  # 6 bools: negative asked, but propulsion or CA_R_REV does not allow it


def reversible_in_px4(motor_to_output, ca_r_rev: int) -> np.ndarray:
    """Per safemav motor: is its PX4 motor in CA_R_REV?"""
    return np.array([bool((int(ca_r_rev) >> int(k)) & 1) for k in motor_to_output])


def actuator_motors(thrust_n, voltage_v: float, prop: Propulsion, motor_to_output, ca_r_rev: int) -> ActuatorOut:
    """Per-motor signed thrust [N] (safemav order) → ActuatorMotors.control (PX4 order)."""
    mo = MC.motor_controls(thrust_n, voltage_v, prop, motor_to_output)
    c = np.clip(np.asarray(mo.commands, dtype=float), -1.0, 1.0)
    rev_ok = reversible_in_px4(motor_to_output, ca_r_rev)
    blocked = np.asarray(mo.reverse_blocked, dtype=bool) | ((c < 0) & ~rev_ok)
    c = np.where((c < 0) & ~rev_ok, 0.0, c)
    control = [math.nan] * PX4_MAX_MOTORS
    for i, k in enumerate(motor_to_output):
        control[int(k)] = float(c[i])
    return ActuatorOut(control, int(ca_r_rev) & 0xFFFF, c, np.asarray(mo.saturated, dtype=bool), blocked)


def motor_thrusts_from_actuator(control, voltage_v: float, prop: Propulsion, motor_to_output) -> np.ndarray:
    """Inverse of :func:`actuator_motors` for the PX4 side (tests, an emulator): control → f_i [N]."""
    c = np.array([float(control[int(k)]) for k in motor_to_output])
    return np.asarray(prop.thrust_from_command(c, voltage_v), dtype=float)


def full_thrust_n(voltage_v: float, vehicle: Vehicle) -> float:
    """Six motors at command 1 at voltage V (eq 2.9 then eq 2.8)."""
    return N_MOTORS * float(vehicle.propulsion.thrust_from_command(1.0, voltage_v))


@dataclass(frozen=True)
class WrenchOut:
    thrust_xyz: list     # VehicleThrustSetpoint.xyz (FRD, normalised)
    torque_xyz: list     # VehicleTorqueSetpoint.xyz (FRD, normalised)
    saturated: bool


def wrench_setpoint(moment_flu, thrust_n: float, thrust_scale_n: float, torque_scale_nm) -> WrenchOut:
    """Body moment M_B [N m] (FLU) and collective thrust T [N] (along +z_B) → normalised FRD setpoints."""
    m = np.asarray(moment_flu, dtype=float)
    if m.shape != (3,) or not np.all(np.isfinite(m)) or not math.isfinite(thrust_n):
        raise ValueError("need a finite 3-vector moment and a finite thrust")
    if not (math.isfinite(thrust_scale_n) and thrust_scale_n > 0):
        raise ValueError("thrust scale must be positive")
    s = np.asarray(torque_scale_nm, dtype=float)
    tz = -max(float(thrust_n), 0.0) / thrust_scale_n          # FRD: thrust up = -z
    tq = MC.flu_to_frd(m) / s
    sat = thrust_n < 0 or tz < -1.0 or bool(np.any(np.abs(tq) > 1.0))
    return WrenchOut([0.0, 0.0, float(max(tz, -1.0))], [float(x) for x in np.clip(tq, -1.0, 1.0)], sat)


@dataclass(frozen=True)
class AttitudeOut:
    q_d: list            # q_NED_FRD [w, x, y, z]
    thrust_body: list    # FRD, normalised
    saturated: bool


def attitude_setpoint(q_wb_xyzw, thrust_n: float, voltage_v: float, vehicle: Vehicle,
                      model: MC.ThrustCommandModel | None = None) -> AttitudeOut:
    c, sat = MC.collective_thrust_command(thrust_n, voltage_v, vehicle, model)
    return AttitudeOut(MC.px4_q_from_enu_flu(q_wb_xyzw), [0.0, 0.0, -float(c)], sat)


def offboard_flags(output_mode: str) -> dict:
    """OffboardControlMode fields for an output mode (exactly one control level true)."""
    flags = {k: False for k in ("position", "velocity", "acceleration", "attitude", "body_rate",
                                "thrust_and_torque", "direct_actuator")}
    key = {"motors": "direct_actuator", "wrench": "thrust_and_torque", "attitude": "attitude"}.get(output_mode)
    if key is None:
        raise ValueError(f"no offboard control mode for output mode {output_mode!r}")
    flags[key] = True
    return flags


# --------------------------------------------------------------------------------- commands

def vehicle_command_fields(command: int, params, confirmation: int, target_system: int, target_component: int,
                           source_system: int, source_component: int) -> dict:
    """VehicleCommand fields (without timestamp) for one attempt of a command."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return {"command": int(command), "param1": p[0], "param2": p[1], "param3": p[2], "param4": p[3],
            "param5": p[4], "param6": p[5], "param7": p[6], "target_system": int(target_system),
            "target_component": int(target_component), "source_system": int(source_system),
            "source_component": int(source_component), "confirmation": int(confirmation) & 0xFF,
            "from_external": True}


def set_offboard_params() -> list:
    """VEHICLE_CMD_DO_SET_MODE: custom mode, PX4 main mode OFFBOARD."""
    return [float(MC.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MC.PX4_MAIN_OFFBOARD), 0.0]


def set_loiter_params() -> list:
    return [float(MC.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MC.PX4_MAIN_AUTO), float(MC.PX4_AUTO_LOITER)]


def arm_params(arm: bool, force: bool) -> list:
    return [1.0 if arm else 0.0, ARM_FORCE_MAGIC if force else 0.0]


class CommandAcks:
    """VehicleCommand retries / VehicleCommandAck matching over DDS.

    PX4 publishes the acks of every command it gets (ground station over MAVLink included) on one
    topic, so an ack is ours only if it is addressed to our source system and component; the ack
    then resolves the pending command of that id (MAVLink's :class:`CommandTracker`: retries with an
    increasing ``confirmation``, IN_PROGRESS extends the wait, a timeout after the last retry).

    ``on_ack`` → ("foreign" | "unexpected" | "progress" | "done", pending command or None, accepted)
    """

    def __init__(self, timeout_s: float, retries: int, source_system: int, source_component: int):
        self.tracker = MC.CommandTracker(timeout_s, retries)
        self.source_system, self.source_component = int(source_system), int(source_component)

    def start(self, command: int, params, t: float):
        return self.tracker.start(command, params, t)

    def on_ack(self, command: int, result: int, target_system: int, target_component: int, t: float):
        if int(target_system) != self.source_system or int(target_component) != self.source_component:
            return "foreign", None, False
        pc, done, accepted = self.tracker.on_ack(int(command), int(result), t)
        if pc is None:
            return "unexpected", None, False
        return ("done" if done else "progress"), pc, accepted

    def poll(self, t: float) -> list:
        return self.tracker.poll(t)

    def cancel(self, command: int):
        return self.tracker.cancel(command)

    @property
    def pending(self) -> dict:
        return self.tracker.pending
