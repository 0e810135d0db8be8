"""Pure core of the MAVLink node: parameters, frame conversions, thrust models, PX4 modes,
link/command/setpoint state machines.  No rclpy, no clock, no threads: every function takes
plain arrays and the current time as arguments.

Frames: the graph uses ENU (world W) and FLU (body B); PX4 uses NED and FRD.  The conversions are
``safemav.common.frames`` (shared with the px4_dds link and the emulator); here only MAVLink's
[w, x, y, z] quaternion order is added.

Output models (thesis):

* attitude mode (linear MPC, 3.4 / Fig 3.4): PX4 only accepts a normalised collective thrust in
  [0, 1].  The collective thrust T [N] is split evenly over the six motors, T/6 → ω (eq 2.8, normal
  rotation coefficient) → c (eq 2.9 at the measured battery voltage).  This is the per-voltage
  hover-command curve of Fig 3.4 generated from the motor model instead of a separate fit.
* motor mode (NMPC + allocation, 4.5): per-motor signed thrust f_i → ω_i (eq 2.8 with the
  coefficient of the rotation direction) → c_i (eq 2.9 at the measured voltage), negative for a
  reversed motor, re-ordered from safemav numbering (Fig 4.3) to the PX4 mixer outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common import frames as F
from safemav.common import quat as Q
from safemav.common.frames import enu_to_ned, flu_to_frd, frd_to_flu, ned_to_enu  # noqa: F401 (the link's API)
from safemav.common.params import param, section
from safemav.common.vehicle import G, N_MOTORS, Propulsion, Vehicle

# --------------------------------------------------------------------------------- constants

# PX4 main modes (custom_mode bits 16..23) and AUTO sub modes (bits 24..31), px4_custom_mode.h.
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_SUB_AUTO_LAND = 6
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                      8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_AUTO_LOITER = 3

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ARM_FORCE_MAGIC = 21196.0

MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
              5: "IN_PROGRESS", 6: "CANCELLED"}
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_IN_PROGRESS = 5

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_IGNORE_THRUST, ATT_IGNORE_ATTITUDE = 64, 128

# safemav motor i (Fig 4.3: 30° + 60°(i-1) CCW from x) on a frame wired as PX4's Hexa-X (motor 1 right
# CW, 2 left CCW, 3 front-left CW, 4 rear-right CCW, 5 front-right CCW, 6 rear-left CW): 0-based outputs.
# Spin directions agree: safemav odd motors (+Mz) land on PX4 CW motors.
PX4_HEXA_X_ORDER = (2, 1, 5, 3, 0, 4)

UINT16_MAX = 65535
INT16_MAX = 32767


# --------------------------------------------------------------------------------- parameters

URL_SCHEMES = ("serial", "udpin", "udpout", "tcp", "tcpin")


@dataclass(frozen=True)
class ImuNoise:
    """Diagonal covariances put into sensor_msgs/Imu (ASSUMED: typical PixRacer MPU9250/ICM20608)."""
    gyro_variance: float = param(3.0e-5, gt=0, unit="(rad/s)^2", assumed=True)
    accel_variance: float = param(4.0e-3, gt=0, unit="(m/s^2)^2", assumed=True)
    orientation_variance: float = param(1.0e-3, gt=0, unit="rad^2", assumed=True,
                                        doc="used when the FCU attitude is fresh")


@dataclass(frozen=True)
class ThrustCommandModel:
    """Collective thrust [N] → PX4's normalised thrust [0, 1] at the battery voltage (thesis Fig 3.4): the
    one thrust → command model of the project, owned by the link (the MAVLink node and the px4_dds node).
    The linear MPC works in newtons; ``safemav identify`` fits ``linear_hover`` from a recorded flight."""
    mode: str = param("propulsion", choices=("propulsion", "linear_hover"),
                      doc="propulsion: eq 2.8/2.9 per motor (T/6 -> omega -> command at V); linear_hover: the "
                          "identified hover line c_hover(V) = hover_a + hover_b V of Fig 3.4, scaled to other "
                          "thrusts as c = c_hover(V) (T / m g)^exponent")
    hover_a: float = param(1.217, assumed=True, doc="c_hover = hover_a + hover_b * V (linear_hover)")
    hover_b: float = param(-0.04345, assumed=True, unit="1/V")
    exponent: float = param(0.5, gt=0, hi=2, assumed=True, doc="c = c_hover (T/mg)^exponent (linear_hover)")


@dataclass(frozen=True)
class MavlinkParams:
    vehicle: Vehicle = section(Vehicle)
    imu_noise: ImuNoise = section(ImuNoise)
    thrust: ThrustCommandModel = section(ThrustCommandModel)
    url: str = param("udpin:0.0.0.0:14540",
                     doc="serial:/dev/ttyACM0:921600 | udpin:HOST:PORT | udpout:HOST:PORT | tcp:HOST:PORT")
    source_system: int = param(1, lo=1, hi=255, doc="our MAVLink system id")
    source_component: int = param(191, lo=1, hi=255, doc="our component id (191 = onboard computer)")
    target_system: int = param(1, lo=1, hi=255, doc="PX4 system id")
    target_component: int = param(1, lo=1, hi=255, doc="PX4 autopilot component id")
    heartbeat_rate_hz: float = param(1.0, gt=0, hi=10, unit="Hz")
    heartbeat_timeout_s: float = param(2.0, gt=0.1, hi=30, unit="s", doc="no FCU heartbeat → link lost")
    reconnect_period_s: float = param(2.0, gt=0.1, hi=60, unit="s",
                                      doc="while the link is lost, reopen the connection this often")
    output_mode: str = param("attitude", choices=("none", "attitude", "motors"),
                             doc="which controller output is forwarded to PX4")
    stream_rate_hz: float = param(50.0, lo=20.0, hi=500.0, unit="Hz",
                                  doc="offboard keep-alive: re-send the last fresh setpoint this often")
    max_command_age_s: float = param(0.25, gt=0, hi=2.0, unit="s",
                                     doc="a setpoint older than this is never sent; streaming stops")
    land_on_stale: bool = param(False, doc="when streaming stops in OFFBOARD while armed (the controllers went "
                                           "silent: a killed or stuck process), ask PX4 for AUTO.LAND at once "
                                           "instead of holding the last setpoint until its own offboard-loss "
                                           "timeout (COM_OF_LOSS_T) ends an open-loop stretch. Off by default: "
                                           "beside a busy process a real-time take-off stalled for 0.25 s and "
                                           "was landed (and crashed) where PX4's own timeout would have let it "
                                           "fly on")
    max_future_stamp_s: float = param(0.05, lo=0, hi=1.0, unit="s",
                                      doc="setpoints stamped further in the future are rejected")
    motor_to_output: tuple[int, ...] = param([0, 1, 2, 3, 4, 5], length=6, lo=0, hi=7,
                                             doc="PX4 control index (0-based) that drives safemav motor i. "
                                                 "Default: a pass-through mixer wired in safemav order (as "
                                                 "the emulator); ESCs wired as PX4 Hexa-X: PX4_HEXA_X_ORDER")
    nominal_voltage_v: float = param(15.2, gt=0, hi=60, unit="V",
                                     doc="used by the thrust models until a battery voltage is measured")
    voltage_min_v: float = param(6.0, gt=0, unit="V", doc="readings below are implausible and rejected")
    voltage_max_v: float = param(30.0, gt=0, unit="V", doc="readings above are implausible and rejected")
    voltage_filter_tau_s: float = param(0.5, lo=0, hi=30, unit="s", doc="low-pass on the measured voltage")
    battery_timeout_s: float = param(5.0, gt=0, hi=120, unit="s",
                                     doc="older voltage readings fall back to nominal_voltage_v")
    attitude_timeout_s: float = param(0.2, gt=0, hi=5, unit="s",
                                      doc="FCU attitude older than this is not put into /imu")
    stream_requests: str = param("ATTITUDE:off LOCAL_POSITION_NED:off GLOBAL_POSITION_INT:off ODOMETRY:off "
                                 "ALTITUDE:off HOME_POSITION:off",
                                 doc="message intervals asked of PX4 on every connection (MAV_CMD_SET_MESSAGE_"
                                     "INTERVAL), NAME:Hz, NAME:off or NAME:default, space separated. Default: "
                                     "off the streams of PX4's onboard set this node does not read (at 30-50 Hz "
                                     "each they cost the receive thread a wake-up per message: issue 18); e.g. "
                                     "add HIGHRES_IMU:400 where PX4 is not configured for it")
    command_timeout_s: float = param(0.5, gt=0, hi=10, unit="s", doc="wait for COMMAND_ACK per attempt")
    command_retries: int = param(3, lo=0, hi=20, doc="re-sends of a COMMAND_LONG without ACK")
    offboard_on_arm: bool = param(True, doc="an arm request first switches PX4 to OFFBOARD")
    offboard_settle_s: float = param(0.1, lo=0, hi=2, unit="s",
                                     doc="with offboard_on_arm: after PX4 reports OFFBOARD, it must stay there "
                                         "this long (graph clock) before the arm command goes out. PX4 can "
                                         "accept OFFBOARD and fall back to hold at once when the setpoints "
                                         "stop reaching it; the heartbeat that says so may still be queued "
                                         "behind the one that reported OFFBOARD")
    imu_frame_id: str = param("imu")
    imu_fast_path: bool = param(True, doc="with imu_batch_hz = 0: publish /imu and /fcu/attitude from the "
                                          "receive thread (lowest latency); false: from the node thread")
    imu_batch_hz: float = param(0.0, lo=0, hi=1000, unit="Hz",
                                doc="> 0: wake the node thread for the IMU stream only when a sample's stamp "
                                    "crosses a multiple of 1/imu_batch_hz (the controllers' tick grid), with "
                                    "the samples since the last one. 0 (default): every sample on its own; a "
                                    "busy node thread still takes what queued up in one go. Measured in the "
                                    "composed graph (bench graph, 40 s): 0 gives IMU -> wire 2.3 / 5.6 ms "
                                    "(median / p99) at 0.54 cores, 100 Hz 3.5 / 7.5 ms at 0.52 cores: the "
                                    "tick's sample waited behind the three before it")
    imu_stamp: str = param("fcu_offset", choices=("receive", "fcu", "fcu_offset"),
                           doc="how /imu is stamped: receive time, FCU time (simulation), FCU time + "
                               "estimated offset (safemav.mavlink.clock)")
    fcu_state_rate_hz: float = param(2.0, gt=0, hi=50, unit="Hz")

    def validate(self):
        try:
            parse_url(self.url)
        except ValueError as e:   # name the key and value, not just the section
            raise ValueError(f"url = {self.url!r}: {e}") from None
        if len(set(self.motor_to_output)) != N_MOTORS:
            raise ValueError(f"motor_to_output {list(self.motor_to_output)} must name 6 different outputs")
        if self.voltage_min_v >= self.voltage_max_v:
            raise ValueError("voltage_min_v must be < voltage_max_v")
        if not self.voltage_min_v <= self.nominal_voltage_v <= self.voltage_max_v:
            raise ValueError("nominal_voltage_v must lie within [voltage_min_v, voltage_max_v]")
        try:
            parse_stream_requests(self.stream_requests)
        except ValueError as e:
            raise ValueError(f"stream_requests: {e}") from None


def parse_url(url: str) -> tuple[str, str, int | None]:
    """Our URL → (scheme, pymavlink device string, baud or None).

    ``serial:/dev/ttyACM0:921600`` → ("serial", "/dev/ttyACM0", 921600);
    ``udpin:0.0.0.0:14540`` → ("udpin", "udpin:0.0.0.0:14540", None), likewise udpout/tcp/tcpin.
    Raises ValueError with a readable reason.
    """
    if not isinstance(url, str) or ":" not in url:
        raise ValueError(f"url {url!r} must look like SCHEME:..., SCHEME one of {', '.join(URL_SCHEMES)}")
    scheme, rest = url.split(":", 1)
    if scheme not in URL_SCHEMES:
        raise ValueError(f"url scheme {scheme!r} must be one of {', '.join(URL_SCHEMES)}")
    if scheme == "serial":
        dev, sep, baud = rest.rpartition(":")
        if not sep or not dev or not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f"serial url {url!r} must look like serial:/dev/ttyACM0:921600")
        return scheme, dev, int(baud)
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"url {url!r} must look like {scheme}:HOST:PORT with 0 < PORT < 65536")
    return scheme, f"{scheme}:{host}:{int(port)}", None


# --------------------------------------------------------------------------------- frames

def q_enu_flu_from_px4(q_wxyz) -> np.ndarray:
    """PX4 attitude q_NED_FRD as MAVLink sends it ([w, x, y, z]) → q_WB (ENU/FLU) as [x, y, z, w].

    Raises ValueError for a non-finite or (near) zero quaternion; any other norm is normalised.
    """
    q = np.asarray(q_wxyz, dtype=float)
    return F.q_ned_frd_to_enu_flu(Q.normalize(np.array([q[1], q[2], q[3], q[0]])))


def px4_q_from_enu_flu(q_xyzw) -> list[float]:
    """q_WB (ENU/FLU, [x, y, z, w]) → PX4 q_NED_FRD as MAVLink wants it ([w, x, y, z])."""
    q = F.q_enu_flu_to_ned_frd(Q.normalize(np.asarray(q_xyzw, dtype=float)))
    return [float(q[3]), float(q[0]), float(q[1]), float(q[2])]


def imu_from_highres(acc_frd, gyro_frd) -> tuple[np.ndarray, np.ndarray]:
    """HIGHRES_IMU specific force and rate (FRD) → FLU; raises ValueError on non-finite values."""
    a, g = np.asarray(acc_frd, dtype=float), np.asarray(gyro_frd, dtype=float)
    if a.shape != (3,) or g.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(g))):
        raise ValueError("non-finite or malformed IMU sample")
    return frd_to_flu(a), frd_to_flu(g)


# --------------------------------------------------------------------------------- thrust models

def collective_thrust_command(thrust_n: float, voltage_v: float, vehicle: Vehicle,
                              model: ThrustCommandModel | None = None) -> tuple[float, bool]:
    """Normalised PX4 thrust in [0, 1] for collective thrust T [N] at battery voltage V (``model``: the
    link's ThrustCommandModel; None: propulsion).

    propulsion: per-motor thrust T/6 → ω (eq 2.8, normal rotation) → c (eq 2.9 at V); linear_hover:
    c = (hover_a + hover_b V) (T / m g)^exponent (Fig 3.4).  Returns (c, saturated).
    """
    if not (math.isfinite(thrust_n) and math.isfinite(voltage_v)):
        raise ValueError("non-finite thrust or voltage")
    if model is not None and model.mode == "linear_hover":
        c_hover = model.hover_a + model.hover_b * voltage_v
        c = c_hover * (max(thrust_n, 0.0) / (vehicle.mass_kg * G)) ** model.exponent
        return min(max(c, 0.0), 1.0), thrust_n < 0 or c > 1.0
    prop = vehicle.propulsion
    f = max(thrust_n, 0.0) / N_MOTORS
    omega = float(prop.omega_from_thrust(f))
    c = float(prop.command_from_omega(omega, voltage_v))
    saturated = thrust_n < 0 or (c >= 1.0 and float(prop.omega_from_command(1.0, voltage_v)) < omega - 1e-9)
    return min(max(c, 0.0), 1.0), saturated


def collective_thrust_from_command(c: float, voltage_v: float, vehicle: Vehicle,
                                   model: ThrustCommandModel | None = None) -> float:
    """Inverse of :func:`collective_thrust_command`: the collective thrust [N] of command c at voltage V."""
    c = min(max(float(c), 0.0), 1.0)
    if model is not None and model.mode == "linear_hover":
        c_hover = model.hover_a + model.hover_b * voltage_v
        return vehicle.mass_kg * G * (c / c_hover) ** (1.0 / model.exponent)
    return N_MOTORS * float(vehicle.propulsion.thrust_from_command(c, voltage_v))


def fit_hover_line(voltage_v, hover_command) -> tuple[float, float, float]:
    """Least-squares line c_hover = a + b V from hover samples (Fig 3.4): (hover_a, hover_b, rmse)."""
    V = np.asarray(voltage_v, dtype=float).ravel()
    c = np.asarray(hover_command, dtype=float).ravel()
    A = np.stack([np.ones_like(V), V], axis=1)
    coef, *_ = np.linalg.lstsq(A, c, rcond=None)
    rmse = float(np.sqrt(np.mean((A @ coef - c) ** 2)))
    return float(coef[0]), float(coef[1]), rmse


@dataclass(frozen=True)
class MotorOutput:
    controls: list[float]     # 8 PX4 group-0 controls, normalised, negative = reversed
    commands: np.ndarray      # 6 normalised commands in safemav motor order
    saturated: np.ndarray     # 6 bools: command clipped at |c| = 1 or thrust outside the model
    reverse_blocked: np.ndarray  # 6 bools: negative thrust asked of a non-bidirectional propulsion


def motor_controls(thrust_n, voltage_v: float, prop: Propulsion, motor_to_output) -> MotorOutput:
    """Per-motor signed thrust [N] (safemav order) → SET_ACTUATOR_CONTROL_TARGET controls.

    f_i → ω_i with k_T of the rotation direction (eq 2.8) → c_i at V (eq 2.9), sign kept (negative =
    reversed rotation), then re-ordered so that control ``motor_to_output[i]`` drives motor i.
    """
    f = np.asarray(thrust_n, dtype=float)
    if f.shape != (N_MOTORS,) or not np.all(np.isfinite(f)) or not math.isfinite(voltage_v):
        raise ValueError("need 6 finite motor thrusts and a finite voltage")
    blocked = np.zeros(N_MOTORS, dtype=bool)
    if not prop.bidirectional:
        blocked = f < 0
        f = np.where(blocked, 0.0, f)
    omega = prop.omega_from_thrust(f)
    c = prop.command_from_omega(omega, voltage_v)
    omega_max = float(prop.omega_from_command(1.0, voltage_v))
    saturated = (np.abs(omega) > omega_max + 1e-9) | blocked
    controls = [0.0] * 8
    for i, out in enumerate(motor_to_output):
        controls[int(out)] = float(c[i])
    return MotorOutput(controls, c, saturated, blocked)


# --------------------------------------------------------------------------------- PX4 modes

def px4_mode_name(custom_mode: int) -> str:
    """PX4 custom_mode → "OFFBOARD", "POSCTL", "AUTO.LAND", ... ("UNKNOWN(n)" otherwise)."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"UNKNOWN({int(custom_mode)})"
    if main == PX4_MAIN_AUTO:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def is_armed(base_mode: int) -> bool:
    return bool(int(base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)


# --------------------------------------------------------------------------------- battery

def battery_voltage(cells_mv, ext_mv=()) -> float | None:
    """Total voltage [V] from BATTERY_STATUS voltages (mV, UINT16_MAX = not present) or None."""
    vals = [int(v) for v in list(cells_mv) + list(ext_mv or ()) if v is not None]
    # voltages_ext uses 0 for "not present"; voltages uses UINT16_MAX
    good = [v for v in vals if 0 < v < UINT16_MAX]
    return sum(good) / 1000.0 if good else None


class VoltageFilter:
    """First-order low-pass on the measured battery voltage with plausibility gate and timeout."""

    def __init__(self, tau_s: float, v_min: float, v_max: float, timeout_s: float, nominal_v: float):
        self.tau, self.v_min, self.v_max, self.timeout, self.nominal = tau_s, v_min, v_max, timeout_s, nominal_v
        self.value: float | None = None
        self.t_last: float | None = None

    def update(self, v: float | None, t: float) -> bool:
        """Feed one reading at time t; False if it was rejected (None, non-finite, implausible)."""
        if v is None or not math.isfinite(v) or not self.v_min <= v <= self.v_max:
            return False
        if self.value is None or self.t_last is None or self.tau <= 0 or t - self.t_last > self.timeout:
            self.value = float(v)
        else:
            dt = max(t - self.t_last, 0.0)
            a = 1.0 - math.exp(-dt / self.tau)
            self.value += a * (float(v) - self.value)
        self.t_last = t
        return True

    def get(self, t: float) -> tuple[float, bool]:
        """(voltage to use, measured?) at time t."""
        if self.value is None or self.t_last is None or t - self.t_last > self.timeout:
            return self.nominal, False
        return self.value, True


# --------------------------------------------------------------------------------- link health

class LinkMonitor:
    """Heartbeat-timeout link state: 'waiting' → 'connected' ↔ 'lost'."""

    def __init__(self, timeout_s: float):
        self.timeout = timeout_s
        self.t_heartbeat: float | None = None
        self.state = "waiting"
        self.losses = 0

    def on_heartbeat(self, t: float) -> str | None:
        self.t_heartbeat = t
        if self.state != "connected":
            prev, self.state = self.state, "connected"
            return f"{prev}->connected"
        return None

    def poll(self, t: float) -> str | None:
        """Call periodically; returns a transition text when the link is declared lost."""
        if self.state == "connected" and self.age(t) > self.timeout:
            self.state = "lost"
            self.losses += 1
            return "connected->lost"
        return None

    def age(self, t: float) -> float:
        return math.inf if self.t_heartbeat is None else max(t - self.t_heartbeat, 0.0)

    @property
    def connected(self) -> bool:
        return self.state == "connected"


# --------------------------------------------------------------------------------- commands

@dataclass
class PendingCommand:
    command: int
    params: tuple
    t_sent: float
    attempts: int = 1
    confirmation: int = 0


class CommandTracker:
    """COMMAND_LONG retries/timeouts: one pending command per command id.

    ``start`` → caller sends; ``poll(t)`` returns [("resend", pc) | ("timeout", pc)];
    ``on_ack`` returns (pc, done, accepted) for a matching ACK (IN_PROGRESS extends the deadline).
    """

    def __init__(self, timeout_s: float, retries: int):
        self.timeout, self.retries = timeout_s, retries
        self.pending: dict[int, PendingCommand] = {}

    def start(self, command: int, params, t: float) -> PendingCommand | None:
        if command in self.pending:
            return None
        pc = PendingCommand(int(command), tuple(float(p) for p in params), t)
        self.pending[pc.command] = pc
        return pc

    def on_ack(self, command: int, result: int, t: float):
        pc = self.pending.get(int(command))
        if pc is None:
            return None, False, False
        if result == MAV_RESULT_IN_PROGRESS:
            pc.t_sent = t
            return pc, False, False
        del self.pending[pc.command]
        return pc, True, result == MAV_RESULT_ACCEPTED

    def poll(self, t: float) -> list:
        out = []
        for cmd, pc in list(self.pending.items()):
            if t - pc.t_sent >= self.timeout:
                if pc.attempts <= self.retries:
                    pc.attempts += 1
                    pc.confirmation = min(pc.confirmation + 1, 255)
                    pc.t_sent = t
                    out.append(("resend", pc))
                else:
                    del self.pending[cmd]
                    out.append(("timeout", pc))
        return out

    def cancel(self, command: int) -> PendingCommand | None:
        return self.pending.pop(int(command), None)


# --------------------------------------------------------------------------------- setpoints

class SetpointGate:
    """Freshness rules for controller setpoints (both output modes).

    ``offer`` decides whether a new setpoint stamped ``stamp_s`` may go out at ``now_s``:
    'send', or a reason it may not ('stale', 'future', 'out_of_order').  ``keepalive`` gives the last
    accepted payload while it is younger than ``max_age`` (else None: stop streaming so PX4's own
    offboard-loss failsafe takes over).
    """

    def __init__(self, max_age_s: float, max_future_s: float):
        self.max_age, self.max_future = max_age_s, max_future_s
        self.payload = None
        self.stamp: float | None = None
        self.streaming = False

    def offer(self, payload, stamp_s: float, now_s: float) -> str:
        if not math.isfinite(stamp_s):
            return "stale"
        if stamp_s > now_s + self.max_future:
            return "future"
        if now_s - stamp_s > self.max_age:
            return "stale"
        if self.stamp is not None and stamp_s < self.stamp:
            return "out_of_order"
        self.payload, self.stamp, self.streaming = payload, stamp_s, True
        return "send"

    def keepalive(self, now_s: float):
        """(payload or None, transition) where transition is 'stopped' when streaming just ended."""
        if self.payload is None or self.stamp is None:
            return None, None
        if now_s - self.stamp > self.max_age:
            was = self.streaming
            self.streaming = False
            return None, ("stopped" if was else None)
        return self.payload, None

    def fresh(self, now_s: float) -> bool:
        """Is there a setpoint young enough to be sent (no side effects)?"""
        return self.payload is not None and self.stamp is not None and now_s - self.stamp <= self.max_age

    def reset(self) -> None:
        self.payload, self.stamp, self.streaming = None, None, False


class RateEstimator:
    """Rate [Hz] of a stream from its own timestamps (e.g. HIGHRES_IMU time_usec), EMA of intervals."""

    def __init__(self, alpha: float = 0.02):
        self.alpha = alpha
        self.t_last: float | None = None
        self.dt: float | None = None

    def update(self, t: float) -> None:
        if self.t_last is not None:
            d = t - self.t_last
            if 0 < d < 1.0:
                self.dt = d if self.dt is None else self.dt + self.alpha * (d - self.dt)
            elif d >= 1.0 or d < -1.0:   # gap or FCU reboot: start again
                self.dt = None
        self.t_last = t

    @property
    def rate_hz(self) -> float:
        return 0.0 if not self.dt else 1.0 / self.dt


# --------------------------------------------------------------------------------- stream intervals

# MAVLink message ids of the streams a PX4 onboard link may carry (common.xml; a test checks them against
# pymavlink's), for MAV_CMD_SET_MESSAGE_INTERVAL requests by name
STREAM_IDS = {"SYS_STATUS": 1, "SYSTEM_TIME": 2, "GPS_RAW_INT": 24, "SCALED_IMU": 26, "RAW_IMU": 27,
              "SCALED_PRESSURE": 29, "ATTITUDE": 30, "ATTITUDE_QUATERNION": 31, "LOCAL_POSITION_NED": 32,
              "GLOBAL_POSITION_INT": 33, "SERVO_OUTPUT_RAW": 36, "RC_CHANNELS": 65, "VFR_HUD": 74,
              "ATTITUDE_TARGET": 83, "POSITION_TARGET_LOCAL_NED": 85, "HIGHRES_IMU": 105, "TIMESYNC": 111,
              "ALTITUDE": 141, "BATTERY_STATUS": 147, "ESTIMATOR_STATUS": 230, "VIBRATION": 241,
              "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245, "ODOMETRY": 331}


def parse_stream_requests(spec: str) -> list[tuple[str, int, float]]:
    """``"ODOMETRY:off HIGHRES_IMU:400 SYS_STATUS:default"`` → [(name, message id, interval µs)] for
    MAV_CMD_SET_MESSAGE_INTERVAL (param 2: -1 = off, 0 = the autopilot's default rate, else the
    interval). Raises ValueError naming the bad entry."""
    out = []
    for item in spec.replace(",", " ").split():
        name, sep, rate = item.partition(":")
        name = name.strip().upper()
        if name not in STREAM_IDS:
            raise ValueError(f"{item!r}: unknown stream {name!r} (known: {', '.join(sorted(STREAM_IDS))})")
        if not sep or rate == "off":
            interval = -1.0
        elif rate == "default":
            interval = 0.0
        else:
            try:
                hz = float(rate)
            except ValueError:
                raise ValueError(f"{item!r}: the rate must be a number of Hz, 'off' or 'default'") from None
            if not (0.0 < hz <= 1000.0):
                raise ValueError(f"{item!r}: the rate must be in (0, 1000] Hz")
            interval = 1e6 / hz
        out.append((name, STREAM_IDS[name], interval))
    return out


class StreamRequests:
    """The message intervals asked of the autopilot once per connection, one after the other (the
    command tracker holds one pending command per id, and every request is the same command).
    PX4 forgets them when it reboots: :meth:`reset` on every (re)connection."""

    def __init__(self, requests: list[tuple[str, int, float]]):
        self.requests = list(requests)
        self.reset()

    def reset(self) -> None:
        self.i = 0
        self.results: dict[str, str] = {}

    def next(self) -> tuple[str, int, float] | None:
        return self.requests[self.i] if self.i < len(self.requests) else None

    def done(self, ok: bool, text: str) -> tuple[str, bool, str] | None:
        """The answer to the request :meth:`next` gave; returns (stream, ok, text)."""
        req = self.next()
        if req is None:
            return None
        self.results[req[0]] = "ACCEPTED" if ok else text
        self.i += 1
        return req[0], ok, text

    @property
    def summary(self) -> str:
        acc = sum(1 for v in self.results.values() if v == "ACCEPTED")
        return f"{acc}/{len(self.requests)} accepted" + ("" if self.next() is None else f", {len(self.requests) - self.i} to ask")
