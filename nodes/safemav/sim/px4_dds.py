"""The emulated PixRacer's uXRCE-DDS face (issue 21, item 3): the same vehicle as over MAVLink, offered as
PX4 + the Micro XRCE-DDS Agent offer it — px4_msgs on ``[/NS]/fmu/out/*`` and ``[/NS]/fmu/in/*``.

``sim.link: dds`` (SimNode) builds the emulator with this face instead of its UDP socket. The face owns
no flight logic: the commander (arming and pre-arm checks, modes, offboard availability and the
offboard-loss failsafe), the controllers and the mixer are :class:`safemav.sim.px4.FlightStack`'s, the
commands are the emulator's (``Px4Emulator._command_acked``: VehicleCommand carries MAVLink's command
numbers and parameters), and the lockstep gate is the emulator's (``Px4Emulator.setpoint_arrived``).
What is the face's: the topics, the message layouts, and PX4's uXRCE-DDS rules that differ from
MAVLink's:

* **offboard signal** — OffboardControlMode with a control flag set is PX4's proof of life (commander,
  ``offboard_control_update()``), not the setpoints: ``FlightStack.on_offboard_signal`` on each one, and
  the setpoints go in with ``proof_of_life=False``. So OFFBOARD is refused without the heartbeat, and
  COM_OF_LOSS_T after the last one the failsafe lands (in the air) or switches to Position (on the ground);
* **which setpoint drives** — the flag of the last OffboardControlMode (PX4's vehicle_control_mode),
  not the kind of the last message: ``direct_actuator`` → ActuatorMotors, ``thrust_and_torque`` →
  VehicleThrustSetpoint + VehicleTorqueSetpoint through PX4's allocation (``FlightStack.allocate``),
  ``attitude`` → VehicleAttitudeSetpoint into the attitude and rate loops. The newest setpoint of the
  selected kind drives; others are kept (a mode change takes the newest of its kind) and counted;
* **ActuatorMotors** — control[k] is PX4 motor k+1 in [-1, 1], NaN = disarmed (off). Negative only
  for a motor in this vehicle's CA_R_REV (``ca_r_rev``, PX4's own parameter: the message's
  ``reversible_flags`` is informational, a mismatch is counted); otherwise clipped to 0 and counted;
* **time** — every ``timestamp`` is the sim clock in µs (PX4 SITL in lockstep with the agent's timesync:
  px4_dds ``imu_stamp: fcu``, ``px4_timestamps: synced``). Lockstep: a fresh setpoint for the tick is a
  new ActuatorMotors / thrust / torque ``timestamp_sample`` (the state time the command was computed
  from, as MAVLink's time_usec), VehicleAttitudeSetpoint's ``timestamp`` (it has no sample time).

Streams (sim time; the emulator's ``EmulatorParams`` rates so that both faces feed the graph alike):
``sensor_combined`` at ``imu_rate_hz`` (400 Hz: real PX4 publishes it at IMU_INTEG_RATE, 200 Hz by
default, and the client's ``dds_topics.yaml`` limits it further — a vehicle flown like this needs
IMU_INTEG_RATE = 400 and ``rate_limit: 400.`` on sensor_combined), ``vehicle_attitude`` at
``attitude_rate_hz`` (50), ``vehicle_odometry`` at ``odometry_rate_hz`` (30), ``battery_status`` at
``battery_rate_hz`` (2), ``vehicle_status`` at ``status_rate_hz`` and at once on a change of arming
state, nav_state or failsafe, ``vehicle_command_ack`` for each command, to its source.

Threads: the subscriptions run on the ROS node's executor and only queue the message; ``poll`` (the
emulator thread, via ``Px4Emulator.poll``) handles them, so the flight stack is touched by one thread
as with MAVLink. Publishing happens in the emulator thread.

This is the only sim module that imports px4_msgs (lazily, in :class:`Px4DdsFace`): a MAVLink run does
not need the package.
"""
from __future__ import annotations

import math
import queue
from dataclasses import dataclass

import numpy as np

from safemav.common.frames import FLU_FRD as _FRD, enu_to_ned, q_enu_flu_to_ned_frd, q_ned_frd_to_enu_flu
from safemav.common.params import param

from .px4 import MAIN_ACRO, MAIN_ALTCTL, MAIN_AUTO, MAIN_MANUAL, MAIN_OFFBOARD, MAIN_POSCTL, MAIN_STABILIZED, \
    SUB_LAND, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_TAKEOFF, Setpoint

# VehicleStatus.nav_state of PX4's (main, sub) modes (commander's navigation state)
NAV_STATE = {(MAIN_MANUAL, 0): 0, (MAIN_ALTCTL, 0): 1, (MAIN_POSCTL, 0): 2, (MAIN_AUTO, SUB_MISSION): 3,
             (MAIN_AUTO, SUB_LOITER): 4, (MAIN_AUTO, SUB_RTL): 5, (MAIN_ACRO, 0): 10, (MAIN_OFFBOARD, 0): 14,
             (MAIN_STABILIZED, 0): 15, (MAIN_AUTO, SUB_TAKEOFF): 17, (MAIN_AUTO, SUB_LAND): 18}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_HEXAROTOR = 13
_CONTROL_FLAGS = ("position", "velocity", "acceleration", "attitude", "body_rate", "thrust_and_torque",
                  "direct_actuator")
# the OffboardControlMode flag that selects each setpoint kind this vehicle follows (the highest set flag
# wins, as PX4's vehicle_control_mode: direct_actuator over thrust_and_torque over attitude)
_KIND_OF_FLAG = (("direct_actuator", "motors"), ("thrust_and_torque", "wrench"), ("attitude", "attitude"))


@dataclass(frozen=True)
class DdsFaceParams:
    """``sim.dds.*``: the emulated PX4's uXRCE-DDS side (used with ``sim.link: dds``)."""
    namespace: str = param("", doc="PX4's UXRCE_DDS_NS: topics become /NS/fmu/...; '' = none (PX4's default)")
    motor_to_output: tuple[int, ...] = param([0, 1, 2, 3, 4, 5], length=6, lo=0, hi=11,
                                             doc="PX4 motor index (ActuatorMotors.control[k]) that drives plant "
                                                 "motor i (safemav numbering, Fig 4.3): the vehicle's wiring")
    ca_r_rev: int = param(63, lo=0, hi=4095, doc="PX4's CA_R_REV on the emulated vehicle: bit k = PX4 motor k+1 "
                                                 "may run reversed (negative control)")
    torque_scale_nm: tuple[float, ...] = param([1.0, 1.0, 0.3], length=3, gt=0.0, hi=100.0, unit="N m",
                                               assumed=True,
                                               doc="thrust_and_torque: body torque (x, y, z) that a normalised "
                                                   "VehicleTorqueSetpoint of 1 means in this vehicle's allocation "
                                                   "(px4_dds.torque_scale_nm must agree, as on a real vehicle)")
    thrust_scale_n: float = param(0.0, lo=0.0, hi=1000.0, unit="N", assumed=True,
                                  doc="thrust_and_torque: the thrust that VehicleThrustSetpoint.xyz[2] = -1 means; "
                                      "0 = six motors at full command at the present battery voltage")
    status_rate_hz: float = param(2.0, gt=0, hi=50, unit="Hz",
                                  doc="vehicle_status besides the one sent on every change (PX4: on change and "
                                      "at least ~2 Hz)")
    queue_depth: int = param(10, lo=1, hi=1000, doc="history depth of the /fmu endpoints (PX4's client: 10 "
                                                    "on its readers)")


def _topic(direction: str, name: str, msg_type, namespace: str) -> str:
    """PX4's uXRCE-DDS topic name: ``[/NS]/fmu/{in,out}/NAME``, ``_vN`` for a MESSAGE_VERSION N > 0."""
    ns = namespace.strip("/")
    t = (f"/{ns}" if ns else "") + f"/fmu/{direction}/{name}"
    v = int(getattr(msg_type, "MESSAGE_VERSION", 0) or 0)
    return f"{t}_v{v}" if v > 0 else t


def _us(t_s: float) -> int:
    return max(int(round(t_s * 1e6)), 0)


class Px4DdsFace:
    """PX4's /fmu topics on ``node`` (an rclpy node: the SimNode) for a :class:`Px4Emulator` (``attach``)."""

    def __init__(self, node, params: DdsFaceParams | None = None):
        from px4_msgs.msg import (ActuatorMotors, BatteryStatus, OffboardControlMode, SensorCombined,
                                  VehicleAttitude, VehicleAttitudeSetpoint, VehicleCommand, VehicleCommandAck,
                                  VehicleOdometry, VehicleStatus, VehicleThrustSetpoint, VehicleTorqueSetpoint)
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        self.p = params or DdsFaceParams()
        self.node = node
        self.emu = None
        self.M = dict(SensorCombined=SensorCombined, VehicleAttitude=VehicleAttitude, VehicleOdometry=VehicleOdometry,
                      BatteryStatus=BatteryStatus, VehicleStatus=VehicleStatus, VehicleCommandAck=VehicleCommandAck)
        d = self.p.queue_depth
        # the agent's writers for PX4's publications: best effort, transient local; its readers: best effort,
        # volatile (a volatile or transient-local best-effort reader matches either)
        qos_out = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=d, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        qos_in = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=d, reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
        ns = self.p.namespace
        self.topics_out = {n: _topic("out", n, t, ns) for n, t in (
            ("sensor_combined", SensorCombined), ("vehicle_attitude", VehicleAttitude),
            ("vehicle_odometry", VehicleOdometry), ("battery_status", BatteryStatus),
            ("vehicle_status", VehicleStatus), ("vehicle_command_ack", VehicleCommandAck))}
        types = dict(sensor_combined=SensorCombined, vehicle_attitude=VehicleAttitude,
                     vehicle_odometry=VehicleOdometry, battery_status=BatteryStatus, vehicle_status=VehicleStatus,
                     vehicle_command_ack=VehicleCommandAck)
        self.pub = {n: node.create_publisher(types[n], t, qos_out) for n, t in self.topics_out.items()}
        self._q: queue.Queue = queue.Queue()
        self.topics_in = {}
        for name, typ in (("offboard_control_mode", OffboardControlMode), ("actuator_motors", ActuatorMotors),
                          ("vehicle_thrust_setpoint", VehicleThrustSetpoint),
                          ("vehicle_torque_setpoint", VehicleTorqueSetpoint),
                          ("vehicle_attitude_setpoint", VehicleAttitudeSetpoint), ("vehicle_command", VehicleCommand)):
            t = _topic("in", name, typ, ns)
            self.topics_in[name] = t
            node.create_subscription(typ, t, lambda m, k=name: self._q.put((k, m)), qos_in)
        self.stats: dict[str, int] = {}
        self.ocm_flags: dict | None = None       # last OffboardControlMode's flags
        self._latest: dict[str, Setpoint] = {}    # newest setpoint of each kind (motors, wrench, attitude)
        self._thrust = self._torque = None        # (timestamp_sample [s], xyz) of the last thrust / torque
        self._active = None                       # kind the last OffboardControlMode selects
        self._status_key = None
        self._next: dict[str, float] = {}
        self._att_msg = VehicleAttitude()
        self._imu_msg = SensorCombined()

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n
        if self.emu is not None:
            self.emu.stats["dds_" + key] = self.stats[key]

    # ------------------------------------------------------------------ emulator hooks
    def attach(self, emu) -> None:
        self.emu = emu
        t = emu.plant.t
        self._next = {k: t for k in ("attitude", "odometry", "battery", "status")}

    def poll(self, timeout: float = 0.0) -> int:
        """Handle every queued inbound message (wait up to timeout for the first): the emulator thread."""
        try:
            item = self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return 0
        n = 0
        while True:
            n += 1
            self._count("rx")
            try:
                self._handle(*item)
            except Exception:      # no input may stop the vehicle
                self._count("rejected")
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return n

    def send_imu(self, t: float, s) -> None:
        """One IMU sample (plant.imu(): FLU in the IMU frame) as SensorCombined (FRD)."""
        m = self._imu_msg
        m.timestamp = _us(t)
        m.gyro_rad = [float(x) for x in s.gyro_B * _FRD]
        m.accelerometer_m_s2 = [float(x) for x in s.acc_B * _FRD]
        m.accelerometer_timestamp_relative = 0                # the same sample time for both
        dt_us = int(round(1e6 / self.emu._rates["imu"])) if self.emu._rates["imu"] > 0 else 0
        m.gyro_integral_dt = m.accelerometer_integral_dt = dt_us
        self.pub["sensor_combined"].publish(m)
        self._count("sensor_combined")

    def periodic(self, t: float) -> None:
        """The /fmu/out streams due at sim time t (at most one of each per tick) and vehicle_status on change."""
        e = self.emu.p
        for key, rate, send in (("attitude", e.attitude_rate_hz, self._send_attitude),
                                ("odometry", e.odometry_rate_hz, self._send_odometry),
                                ("battery", e.battery_rate_hz, self._send_battery),
                                ("status", self.p.status_rate_hz, self._send_status)):
            if rate > 0.0 and t + 1e-9 >= self._next[key]:
                send(t)
                self._next[key] = max(self._next[key] + 1.0 / rate, t)
        if self._key() != self._status_key:
            self._send_status(t)

    def command_ack(self, command: int, result: int, sysid: int, compid: int) -> None:
        """VehicleCommandAck to the command's source (target = its source system/component), then the
        vehicle's status (the command may have changed it)."""
        A = self.M["VehicleCommandAck"]
        t = self.emu.plant.t
        self.pub["vehicle_command_ack"].publish(A(timestamp=_us(t), command=int(command), result=int(result),
                                                  target_system=int(sysid) & 0xFF,
                                                  target_component=int(compid) & 0xFFFF, from_external=False))
        self._count("acks")
        self._send_status(t)

    # ------------------------------------------------------------------ outbound
    def _key(self):
        f = self.emu.fcu
        return (f.armed, NAV_STATE.get((f.main_mode, f.sub_mode), 0), bool(f.failsafe))

    def _send_status(self, t: float) -> None:
        fcu, emu = self.emu.fcu, self.emu
        armed, nav, failsafe = key = self._key()
        S = self.M["VehicleStatus"]
        m = S(timestamp=_us(t), arming_state=ARMING_STATE_ARMED if armed else ARMING_STATE_DISARMED,
              nav_state=nav, nav_state_user_intention=nav, failsafe=failsafe,
              armed_time=_us(fcu.t_armed) if armed else 0, vehicle_type=VEHICLE_TYPE_ROTARY_WING,
              system_type=MAV_TYPE_HEXAROTOR, system_id=emu.p.sysid, component_id=emu.p.compid,
              pre_flight_checks_pass=not fcu.prearm_failures(t))
        self.pub["vehicle_status"].publish(m)
        self._status_key = key
        self._count("vehicle_status")

    def _q_ned_frd(self):
        q = q_enu_flu_to_ned_frd(self.emu.plant.state.q_WB)     # [x, y, z, w]
        return [float(q[3]), float(q[0]), float(q[1]), float(q[2])]

    def _send_attitude(self, t: float) -> None:
        m = self._att_msg
        m.timestamp = m.timestamp_sample = _us(t)
        m.q = self._q_ned_frd()
        self.pub["vehicle_attitude"].publish(m)
        self._count("vehicle_attitude")

    def _send_odometry(self, t: float) -> None:
        st = self.emu.plant.state
        O = self.M["VehicleOdometry"]
        nan3 = [math.nan] * 3
        m = O(timestamp=_us(t), timestamp_sample=_us(t), pose_frame=O.POSE_FRAME_NED,
              velocity_frame=O.VELOCITY_FRAME_NED, quality=100)
        m.position = [float(x) for x in enu_to_ned(st.r_WB)]
        m.q = self._q_ned_frd()
        m.velocity = [float(x) for x in enu_to_ned(st.v_WB)]
        m.angular_velocity = [float(x) for x in np.asarray(st.w_B) * _FRD]
        m.position_variance = m.orientation_variance = m.velocity_variance = nan3
        self.pub["vehicle_odometry"].publish(m)
        self._count("vehicle_odometry")

    def _send_battery(self, t: float) -> None:
        b = self.emu.plant.battery()
        B = self.M["BatteryStatus"]
        m = B(timestamp=_us(t), connected=True, voltage_v=float(b.voltage_v), current_a=float(b.current_a),
              current_average_a=float(b.current_a), discharged_mah=float(b.consumed_mah),
              remaining=float(np.clip(b.remaining, 0.0, 1.0)), scale=1.0, time_remaining_s=math.nan,
              temperature=math.nan, cell_count=int(b.cells), source=B.SOURCE_POWER_MODULE, id=1,
              nominal_voltage=math.nan)
        cells = [0.0] * 14
        for i in range(min(int(b.cells), 14)):
            cells[i] = float(b.voltage_v / b.cells)
        m.voltage_cell_v = cells
        self.pub["battery_status"].publish(m)
        self._count("battery_status")

    # ------------------------------------------------------------------ inbound (emulator thread)
    def _handle(self, kind: str, m) -> None:
        getattr(self, "_on_" + kind)(m)

    def _stamp(self, t_us) -> float:
        return int(t_us) * 1e-6

    def _on_offboard_control_mode(self, m) -> None:
        flags = {k: bool(getattr(m, k)) for k in _CONTROL_FLAGS}
        self.ocm_flags = flags
        self._count("offboard_control_mode")
        if not any(flags.values()):
            self._count("offboard_control_mode_no_flag")       # PX4: no control flag, no offboard signal
            return
        self.emu.fcu.on_offboard_signal(self.emu.plant.t)
        active = next((kind for flag, kind in _KIND_OF_FLAG if flags[flag]), None)
        if active is None:
            self._count("offboard_mode_unsupported")            # position / velocity / rates: not emulated
        if active != self._active:
            self._active = active
            sp = self._latest.get(active)
            if sp is not None:                                 # PX4 takes the newest of the selected kind
                self.emu.fcu.on_setpoint(sp, proof_of_life=False)

    def _offer(self, kind: str, sp: Setpoint, stamp_s: float) -> None:
        self._latest[kind] = sp
        if kind != self._active:
            self._count(f"ignored_{kind}")                     # not what the OffboardControlMode selects
            return
        self.emu.stats["setpoints"] += 1
        self.emu.fcu.on_setpoint(sp, proof_of_life=False)
        self.emu.setpoint_arrived(stamp_s)

    def _on_actuator_motors(self, m) -> None:
        c = np.asarray(m.control, dtype=float)
        if c.shape != (12,):
            self._count("rejected_actuator_motors")
            return
        idx = list(self.p.motor_to_output)
        u = c[idx]
        u = np.where(np.isfinite(u), u, 0.0)                   # NaN: disarmed value, the motor is off
        if np.any(~np.isfinite(c[idx])):
            self._count("motors_nan")
        if (int(m.reversible_flags) & 0xFFF) != (self.p.ca_r_rev & 0xFFF):
            self._count("reversible_flags_mismatch")
        rev = np.array([bool((self.p.ca_r_rev >> int(k)) & 1) for k in idx])
        blocked = (u < 0) & ~rev
        if blocked.any():
            self._count("reverse_blocked")
            u = np.where(blocked, 0.0, u)
        t = self.emu.plant.t
        self._offer("motors", Setpoint("actuator", t, motors=np.clip(u, -1.0, 1.0)), self._stamp(m.timestamp_sample))

    def _wrench(self, which: str, m) -> None:
        xyz = np.asarray(m.xyz, dtype=float)
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            self._count(f"rejected_{which}")
            return
        stamp = self._stamp(m.timestamp_sample)
        if which == "thrust":
            self._thrust = (stamp, xyz)
        else:
            self._torque = (stamp, xyz)
        if self._thrust is None or self._torque is None:
            return
        # PX4's allocator runs on the newest of both; lockstep counts the pair once both carry the tick's stamp
        fcu = self.emu.fcu
        prop = fcu.vehicle.propulsion
        full = self.p.thrust_scale_n or 6.0 * float(prop.thrust_from_command(1.0, fcu.voltage))
        T = float(np.clip(-self._thrust[1][2], 0.0, 1.0)) * full
        M_B = np.clip(self._torque[1], -1.0, 1.0) * np.asarray(self.p.torque_scale_nm) * _FRD
        cmd = fcu.allocate(M_B, T)
        self._offer("wrench", Setpoint("actuator", self.emu.plant.t, motors=cmd),
                    min(self._thrust[0], self._torque[0]))

    def _on_vehicle_thrust_setpoint(self, m) -> None:
        self._wrench("thrust", m)

    def _on_vehicle_torque_setpoint(self, m) -> None:
        self._wrench("torque", m)

    def _on_vehicle_attitude_setpoint(self, m) -> None:
        qw, qx, qy, qz = (float(x) for x in m.q_d)
        q = np.array([qx, qy, qz, qw])
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        tb = np.asarray(m.thrust_body, dtype=float)
        if not (math.isfinite(n) and abs(n - 1.0) < 0.1) or not np.all(np.isfinite(tb)):
            self._count("rejected_vehicle_attitude_setpoint")
            return
        t = self.emu.plant.t
        sp = Setpoint("attitude", t, q_WB=q_ned_frd_to_enu_flu(q / n), rates_B=None,
                      thrust=float(np.clip(-tb[2], 0.0, 1.0)))
        self._offer("attitude", sp, self._stamp(m.timestamp))

    def _on_vehicle_command(self, m) -> None:
        emu = self.emu
        if int(m.target_system) not in (0, emu.p.sysid) or int(m.target_component) not in (0, emu.p.compid):
            self._count("commands_not_for_us")                 # PX4's commander ignores them (no ack)
            return
        self._count("commands")
        prm = [float(m.param1), float(m.param2), float(m.param3), float(m.param4), float(m.param5),
               float(m.param6), float(m.param7)]
        emu._command_acked(int(m.command), prm, int(m.source_system), int(m.source_component))
