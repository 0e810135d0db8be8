"""Simulator node: the plant and the PixRacer emulator, with the graph's clock and the mocap.

The emulator (its own thread) speaks MAVLink over UDP to the MAVLink node exactly as the PixRacer
would — or, with ``link: dds``, PX4's uXRCE-DDS topics (/fmu/in, /fmu/out) to the px4_dds node, as
PX4 + the Micro XRCE-DDS Agent would (:mod:`safemav.sim.px4_dds`); this node adds what the real lab
provides besides the flight controller: ``/clock`` (use_sim_time), the motion-capture pose
``/mocap/pose`` (with its noise and latency), and — for evaluation only — ``/ground_truth/odometry``
and ``/ground_truth/motors``.  Faults: scheduled by parameters (``fault.motor``, ``fault.at_s``,
``fault.efficiency``) or via ``/sim/inject_fault``.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from safemav_interfaces.msg import MotorCommands
from safemav_interfaces.srv import InjectFault
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from safemav.common import topics as T
from safemav.common import trace
from safemav.common.params import param, section
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import OK, QOS_STREAM, SafemavNode, WARN, run_node, s_to_stamp

from .arm import SimArm, SimArmParams
from .core import Plant
from .emulator import EmulatorParams, Px4Emulator, TickInfo
from .platform import PlatformContact, PlatformParams
from .px4_dds import DdsFaceParams
from .schema import SimConfig


@dataclass(frozen=True)
class FaultSchedule:
    motor: int = param(0, lo=0, hi=6, doc="motor (1..6) to degrade; 0 = no scheduled fault")
    at_s: float = param(10.0, lo=0, unit="s", doc="sim time of the fault")
    efficiency: float = param(0.0, lo=0, hi=1, doc="remaining thrust fraction (0 = complete failure)")


@dataclass(frozen=True)
class MocapDropout:
    at_s: float = param(0.0, lo=0, unit="s", doc="sim time the motion-capture stream stops")
    duration_s: float = param(0.0, lo=0, hi=3600, unit="s", doc="how long no pose is delivered (0 = never)")


_LINK_DELAY_FLOOR_S = 0.001      # a setpoint's way is never shorter: UDP + parsing + the mixer's cycle


def link_delay_sampler(median_s: float, p99_s: float, seed: int = 0):
    """Per-setpoint link delays [s]: floor + log-normal, with the given median and 99th percentile."""
    import math as _m
    rng = np.random.default_rng([seed, 0x11D])
    floor = min(_LINK_DELAY_FLOOR_S, 0.5 * median_s)
    a, b = median_s - floor, p99_s - floor
    if not 0 < a < b:
        raise ValueError("link delay: need 0 < median < p99")
    mu, sigma = _m.log(a), _m.log(b / a) / 2.3263478740408408      # z(0.99)
    return lambda: floor + float(rng.lognormal(mu, sigma))


@dataclass(frozen=True)
class SimNodeParams(SimConfig):
    emulator: EmulatorParams = section(EmulatorParams)
    fault: FaultSchedule = section(FaultSchedule)
    mocap_dropout: MocapDropout = section(MocapDropout)
    platform: PlatformParams = section(PlatformParams)   # moving-platform contact (landing), default off
    arm: SimArmParams = section(SimArmParams)
    link: str = param("mavlink", choices=("mavlink", "dds"),
                      doc="the face the emulated PixRacer offers: mavlink (UDP, to mavlink_host:mavlink_port) or "
                          "dds (PX4's uXRCE-DDS topics /fmu/in, /fmu/out on this node: the px4_dds link)")
    dds: DdsFaceParams = section(DdsFaceParams)
    seed: int = param(1, lo=0, doc="seed of every random process of the run")
    lockstep: bool = param(True, doc="advance only when the last tick's commands arrived (with a timeout)")
    realtime: bool = param(False, doc="follow the wall clock")
    mavlink_host: str = param("127.0.0.1", doc="where the MAVLink node listens")
    mavlink_port: int = param(14540, lo=1, hi=65535)
    bind_port: int = param(0, lo=0, hi=65535, doc="local UDP port of the emulator (0 = any free port)")
    truth_every: int = param(1, lo=1, hi=100, doc="publish ground truth every n-th 10 ms tick")
    speed_factor_unarmed: float = param(1.0, lo=0, hi=100, doc="free-run speed before OFFBOARD (x real time)")
    lockstep_link_delay_s: float = param(0.0, lo=0, hi=0.1, unit="s", assumed=True,
                                         doc="lockstep only: the command latency a real-time run has and lockstep "
                                             "would not (onboard computer to flight controller, its output stage), "
                                             "added to the plant's motors.command_delay_s at the mixer output")
    lockstep_link_delay_p99_s: float = param(
        0.0, lo=0, hi=0.1, unit="s", assumed=True,
        doc="lockstep only, > lockstep_link_delay_s: the link delay varies per setpoint as a real-time run's "
            "does, a shifted log-normal with median lockstep_link_delay_s and this 99th percentile (seeded); "
            "measured in real time here: median 3 ms, p99 13 ms, max 18-20 ms from the IMU sample to the "
            "setpoint at the flight controller. 0 = the fixed delay")
    lockstep_pose_echo: bool = param(False, doc="lockstep: every tick after a pose waits for the estimator's echo of it "
                                                "(/sim/lockstep/pose; estimation.lockstep_echo), and the clock starts "
                                                "once that estimator is discovered (the scenario runner sets both)")
    hold_start: bool = param(False, doc="keep the clock at 0 until /sim/start is called (the scenario runner "
                                        "calls it once every process of the graph is up, so that a cold start "
                                        "— JIT caches being filled — does not eat the mission's time)")


_STAMP_TOL_S = 1.5e-3       # stamps cross MAVLink as µs / ms: a command for tick t may read up to this early


class SimNode(SafemavNode):
    schema = SimNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("sim", overrides=overrides, **kwargs)
        p = self.p
        import dataclasses
        plant_p = p.plant
        # the varying delay is drawn per MAVLink setpoint (the DDS face keeps the fixed one at the mixer output)
        jitter = (p.lockstep and not p.realtime and p.link == "mavlink"
                  and p.lockstep_link_delay_p99_s > p.lockstep_link_delay_s > 0)
        if p.lockstep and not p.realtime and p.lockstep_link_delay_s > 0 and not jitter:
            mo = plant_p.motors
            plant_p = dataclasses.replace(plant_p, motors=dataclasses.replace(
                mo, command_delay_s=mo.command_delay_s + p.lockstep_link_delay_s))
        self.plant = Plant(p.vehicle, plant_p, seed=p.seed)
        if p.platform.enabled:
            g = p.plant.ground
            import dataclasses as _dc   # the deck follows the run's seed (as the camera simulation does)
            self.plant.contact = PlatformContact(_dc.replace(p.platform, seed=p.seed), g.gear_height_m,
                                                 g.crash_speed_mps)
        import dataclasses
        ep = dataclasses.replace(p.emulator, lockstep=p.lockstep, realtime=p.realtime,
                                 max_speed_factor=p.speed_factor_unarmed)
        self.clock_pub = self.create_publisher(Clock, T.CLOCK, 10)
        self.truth_pub = self.create_publisher(Odometry, T.GROUND_TRUTH, QOS_STREAM)
        self.motors_pub = self.create_publisher(MotorCommands, T.GROUND_TRUTH_MOTORS, QOS_STREAM)
        self.mocap_pub = self.create_publisher(PoseStamped, T.MOCAP_POSE, QOS_STREAM)
        self.create_service(InjectFault, T.SRV_INJECT_FAULT, self._on_inject)
        self._echo_cv = threading.Condition()
        self._closing = False
        self._arm_cmd_t = -math.inf         # newest arm command stamp (state time it was computed from) [s]
        self._echo_t = -math.inf            # newest pose stamp the estimator echoed (lockstep) [s]
        self._echo_misses = 0               # consecutive pose-echo timeouts (emulator.lockstep_release_after)
        self._echo_t_released = -math.inf   # the newest echo when the clock stopped waiting for them
        self._echo_sub = self.create_subscription(Header, T.SIM_LOCKSTEP_POSE, self._on_pose_echo, QOS_STREAM)
        self._odom = Odometry()
        self._odom.header.frame_id = T.WORLD_FRAME
        self._odom.child_frame_id = T.BODY_FRAME
        self._n = 0
        self._last_mode = None
        self._timeouts_seen = 0
        if p.link == "dds":       # no UDP socket: PX4's /fmu topics on this node (safemav.sim.px4_dds)
            from .px4_dds import Px4DdsFace
            self.emu = Px4Emulator(self.plant, ep, udp=None, bind=None, on_tick=self._on_tick,
                                   face=Px4DdsFace(self, p.dds))
        else:
            self.emu = Px4Emulator(self.plant, ep, udp=(p.mavlink_host, p.mavlink_port),
                                   bind=("127.0.0.1", p.bind_port), on_tick=self._on_tick)
        if jitter:
            self.emu.set_link_delay(link_delay_sampler(p.lockstep_link_delay_s, p.lockstep_link_delay_p99_s,
                                                       seed=p.seed))
            self.diag.set("lockstep_link_delay", f"median {p.lockstep_link_delay_s * 1e3:g} ms, "
                                                 f"p99 {p.lockstep_link_delay_p99_s * 1e3:g} ms (log-normal)")
        if p.fault.motor > 0:
            self.emu.inject_fault(p.fault.motor - 1, p.fault.efficiency, p.fault.at_s)
            self.diag.set("scheduled_fault", f"motor {p.fault.motor} -> {p.fault.efficiency} at {p.fault.at_s} s")
        self.arm = None
        if p.arm.enabled:
            self._init_arm(p.arm, ep.tick_s)
        self._publish_clock(self.plant.t)
        self.create_service(Trigger, T.SRV_SIM_START, self._on_start)
        if p.hold_start:
            self.diag.status(0, f"held at t = 0 until {T.SRV_SIM_START} is called")
        else:
            self._start()

    def _start(self) -> None:
        if self.p.lockstep and not self.p.realtime and self.p.lockstep_pose_echo:
            self._wait_for_estimator()
        self.emu.start()
        face = self.emu.face
        self.diag.status(0, f"running, emulator on udp {self.emu.port}" if face is None
                         else f"running, emulator on uXRCE-DDS ({face.topics_in['vehicle_command']} ...)")

    def _on_start(self, req, resp):
        if self.emu.running:
            resp.success, resp.message = True, f"already running (t = {self.plant.t:.2f} s)"
            return resp
        self._start()
        self.diag.event(0, "clock started")
        resp.success, resp.message = True, "started"
        return resp

    # called in the emulator thread after every 10 ms tick
    def _on_tick(self, info: TickInfo) -> None:
        stamp = s_to_stamp(info.t)
        poses = []
        d = self.p.mocap_dropout
        for mc in info.mocaps or ((info.mocap,) if info.mocap is not None else ()):
            if d.duration_s > 0 and d.at_s <= mc.t_capture < d.at_s + d.duration_s:
                self.diag.count("mocap_dropped")        # the lab's motion-capture link is out
                continue
            m = PoseStamped()
            m.header.stamp = s_to_stamp(mc.t_capture)
            m.header.frame_id = T.WORLD_FRAME
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in mc.r_WV)
            o = m.pose.orientation
            o.x, o.y, o.z, o.w = (float(x) for x in mc.q_WV)
            poses.append(m)
        if self.p.lockstep and not self.p.realtime:
            # lockstep: /clock and the poses go out when the next tick starts, i.e. once the setpoint computed
            # from this tick's IMU has arrived, and that tick waits until the estimator has taken them:
            # the onboard graph sees IMU, clock and pose in the same order on every machine (issue 18)
            self.emu.call(lambda t=info.t, ps=tuple(poses): self._next_tick_lockstep(t, ps))
        else:
            self._publish_clock(info.t)
            for m in poses:
                self._deliver_pose(m)
        self._n += 1
        if self.arm is not None:
            self._arm_tick(info, stamp)
        if self._n % self.p.truth_every == 0:
            tr = info.truth
            fill_odometry(self._odom, stamp, tr.r_WB, tr.q_WB, tr.v_WB, tr.w_B)
            self.truth_pub.publish(self._odom)
            mc = MotorCommands()
            mc.header.stamp = stamp
            mc.thrust_n = [float(x) for x in tr.f]
            mc.reversed = [bool(w < 0) for w in tr.omega]
            mc.failed = [bool(e < 0.5) for e in tr.efficiency]
            self.motors_pub.publish(mc)
        if self._n % 100 == 0 or self.emu.stats.get("lockstep_timeouts", 0) != self._timeouts_seen:
            if self.emu.stats.get("lockstep_timeouts", 0) != self._timeouts_seen:
                trace.record("sim/lockstep_timeout", int(info.t * 1e6) * 1000)
            self._timeouts_seen = self.emu.stats.get("lockstep_timeouts", 0)
            self.diag.set("lockstep_timeouts", self.emu.stats.get("lockstep_timeouts", 0))
            self.diag.set("stale_setpoints", self.emu.stats.get("stale_setpoints", 0))
            self.diag.set("setpoints", self.emu.stats.get("setpoints", 0))
        if (info.mode, info.armed) != self._last_mode:
            first = self._last_mode is None
            self._last_mode = (info.mode, info.armed)
            self.diag.set("fcu_mode", info.mode)
            if not first:       # the flight controller's view on /diagnostics (what a killed link cannot report)
                fs = self.emu.fcu.failsafe and info.mode.endswith("LAND")
                self.diag.event(WARN if fs else OK, f"flight controller: {'armed' if info.armed else 'disarmed'}, "
                                                    f"{info.mode}" + (" (failsafe: offboard lost)" if fs else ""))
        if info.truth.crashed:
            self.diag.status(2, "vehicle crashed")

    def _wait_for_estimator(self, limit_s: float = 30.0) -> None:
        """Before the clock starts: until the estimator that echoes poses is discovered (it takes /mocap/pose and
        /clock), so that the first poses are not lost to discovery and its start is the same on every machine."""
        import time
        end = time.monotonic() + limit_s
        while not (self._echo_sub.get_publisher_count() > 0 and self.mocap_pub.get_subscription_count() > 0
                   and self.clock_pub.get_subscription_count() > 0):
            if time.monotonic() > end:
                self.diag.event(WARN, f"lockstep: no estimator echoing poses after {limit_s:g} s; starting anyway")
                return
            time.sleep(0.01)

    def _deliver_pose(self, m: PoseStamped) -> None:
        self.mocap_pub.publish(m)
        trace.record("sim/mocap_published", m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)

    def _next_tick_lockstep(self, t_clock: float, poses) -> None:
        """At the start of a lockstep tick: publish the clock and the poses of the tick before, then wait
        (wall time, at most emulator.lockstep_timeout_s) until the estimator echoes the last one's stamp on
        /sim/lockstep/pose (``lockstep_pose_echo``; otherwise it only publishes)."""
        self._publish_clock(t_clock)
        if not poses:
            return
        for m in poses:
            self._deliver_pose(m)
        m = poses[-1]
        if not self.p.lockstep_pose_echo:
            return
        t_pose = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        gone = self._echo_misses >= self.p.emulator.lockstep_release_after
        if gone and self._echo_t > self._echo_t_released:      # it echoes again (late): wait for it again
            self.diag.event(OK, "lockstep: the estimator echoes poses again")
            self._echo_misses, gone = 0, False
        with self._echo_cv:
            # an estimator that stopped echoing (killed) does not hold the clock: after lockstep_release_after
            # timeouts in a row the tick only looks whether an echo came back
            if not self._echo_cv.wait_for(lambda: self._echo_t >= t_pose - 1e-6 or self._closing,
                                          timeout=0.0 if gone else self.p.emulator.lockstep_timeout_s):
                if not gone:
                    self.diag.count("pose_echo_timeouts")
                    self._echo_misses += 1
                    if self._echo_misses >= self.p.emulator.lockstep_release_after:
                        self._echo_t_released = self._echo_t
                        self.diag.event(WARN, f"lockstep: no pose echo for {self._echo_misses} ticks, "
                                              "the clock no longer waits for the estimator")
            elif self._echo_misses:
                self._echo_misses = 0

    def _on_pose_echo(self, h) -> None:
        t = h.stamp.sec + 1e-9 * h.stamp.nanosec
        with self._echo_cv:
            if t > self._echo_t:
                self._echo_t = t
            self._echo_cv.notify_all()

    # ------------------------------------------------------------------ the delta arm (aerial writing)
    def _init_arm(self, ap: SimArmParams, tick_s: float) -> None:
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from safemav_interfaces.msg import ArmCommand
        from sensor_msgs.msg import JointState
        self.arm = SimArm(ap)
        self._arm_dt = tick_s
        self._arm_joint_pub = self.create_publisher(JointState, T.ARM_JOINT_STATES, QOS_STREAM)
        self._arm_force_pub = self.create_publisher(WrenchStamped, T.ARM_FORCE, QOS_STREAM)
        self._arm_ee_pub = self.create_publisher(PointStamped, T.GROUND_TRUTH_END_EFFECTOR, QOS_STREAM)
        self._arm_fc_pub = self.create_publisher(WrenchStamped, T.GROUND_TRUTH_CONTACT, QOS_STREAM)
        self._arm_msgs = (JointState, WrenchStamped, PointStamped)
        self.create_subscription(ArmCommand, T.ARM_COMMAND, self._on_arm_command, QOS_STREAM)
        self.diag.set("arm", "simulated (servo lag, pen spring k_s %.2f N/m)" % ap.k_s)

    def _on_arm_command(self, m) -> None:
        if not self.arm.command(list(m.joint_angles_rad)):
            self.diag.count("rejected_arm_commands")
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        with self._echo_cv:
            self._arm_cmd_t = max(self._arm_cmd_t, t)
            self._echo_cv.notify_all()

    def _wait_arm_command(self, t_tick: float) -> None:
        """Lockstep (at the start of the next tick): wait until the arm command computed from the state at
        t_tick is applied, as the emulator waits for the setpoint; at most emulator.lockstep_timeout_s."""
        with self._echo_cv:
            if not self._echo_cv.wait_for(lambda: self._arm_cmd_t >= t_tick - _STAMP_TOL_S or self._closing,
                                          timeout=self.p.emulator.lockstep_timeout_s):
                self.diag.count("arm_command_timeouts")

    def _arm_tick(self, info: TickInfo, stamp) -> None:
        if self.p.lockstep and not self.p.realtime and self._arm_cmd_t >= info.t - 2.5 * self._arm_dt:
            # the writing node streams commands computed from each tick's state (stamped with it): the
            # next tick waits for this tick's one, so the arm moves the same on every machine (issue 18)
            self.emu.call(lambda t=info.t: self._wait_arm_command(t))
        tr = info.truth
        o = self.arm.step(self._arm_dt, tr.r_WB, tr.q_WB, tr.v_WB, tr.w_B)
        self.plant.set_external_wrench(o.F_W, o.M_B)     # acts during the next tick
        JointState, WrenchStamped, PointStamped = self._arm_msgs
        js = JointState()
        js.header.stamp = stamp
        js.name = ["theta1", "theta2", "theta3"]
        js.position = [float(x) for x in o.theta]
        self._arm_joint_pub.publish(js)
        fm = WrenchStamped()
        fm.header.stamp = stamp
        fm.header.frame_id = "end_effector"
        fm.wrench.force.z = float(o.force_meas)
        self._arm_force_pub.publish(fm)
        pe = PointStamped()
        pe.header.stamp = stamp
        pe.header.frame_id = T.WORLD_FRAME
        pe.point.x, pe.point.y, pe.point.z = (float(x) for x in o.r_WE)
        self._arm_ee_pub.publish(pe)
        fc = WrenchStamped()
        fc.header.stamp = stamp
        fc.header.frame_id = T.WORLD_FRAME
        fc.wrench.force.x, fc.wrench.force.y, fc.wrench.force.z = (float(x) for x in o.F_W)
        fc.wrench.torque.z = float(o.f_c)           # normal contact force magnitude (evaluation)
        self._arm_fc_pub.publish(fc)

    def _publish_clock(self, t: float) -> None:
        c = Clock()
        c.clock = s_to_stamp(t)
        self.clock_pub.publish(c)

    def _on_inject(self, req, resp):
        if not 1 <= req.motor <= 6 or not (0.0 <= req.efficiency <= 1.0) or not math.isfinite(req.at_time_s):
            resp.success, resp.message = False, "motor must be 1..6 and efficiency in [0, 1]"
            return resp
        at = req.at_time_s if req.at_time_s > 0 else None
        self.emu.inject_fault(req.motor - 1, req.efficiency, at)
        resp.success = True
        resp.message = f"motor {req.motor} -> efficiency {req.efficiency} at {'now' if at is None else at}"
        self.diag.event(WARN, f"fault injected: {resp.message}")
        return resp

    def close(self) -> None:
        with self._echo_cv:
            self._closing = True
            self._echo_cv.notify_all()
        self.emu.stop()
        self.diag.set("emulator_stats", self.emu.stats)


def main(argv=None):
    return run_node(SimNode, argv)
