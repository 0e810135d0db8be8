"""Aerial-writing node (thesis ch. 5): the hybrid MAV-arm NMPC on /odometry at 100 Hz, publishing
the wrench [M_B, T] to the allocation node (reversal disabled there) and the end effector command
(reprojected, inverse kinematics, servo speed limit) on /arm/command; the writing references
(text, size, speed as parameters) and the sequence hover → approach → write → retreat.

Take-off and landing are the mission node's (mission ``hover``): while the sequence is idle or
done the NMPC tracks the mission's /reference as a free flyer (end effector gains off); once the
mission has held for ``sequence.settle_s`` the sequence starts from the hover point, and when it
is back there the node commands ``land`` on /mission/command.

Published for evaluation (stamp = the state the tick was computed from): /arm/reference/mav
(r_WB^r, eq 5.12), /arm/reference/end_effector (r_WE^r), /arm/reference/force (force.z = f_c^r),
/arm/surface (T_WT, latched); solver statistics on /nmpc/stats (this is the graph's NMPC).

Failsafes: solver failure/overrun → the core's shifted previous solution; odometry older than
``state_timeout_s`` → no command (PX4 failsafe), as the free-flight NMPC node.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import ArmCommand, MissionState, SolverStats
from safemav_interfaces.srv import SetMissionMode
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common.grid import StampGrid
from safemav.common import quat, topics as T
from safemav.common.params import param, section
from safemav.common.rosconv import ReferenceArrays, odometry_to_state, reference_from_msg
from safemav.common.rosnode import (ERROR, OK, QOS_LATCHED, QOS_STREAM, WARN, SafemavNode, finite, run_node,
                                    stamp_to_s)
from safemav.common.vehicle import Vehicle

from . import kinematics as K
from . import nmpc as AN
from . import sequence as SQ
from . import writing as W

# right-handed contact frame of a wall x_W = const seen from x < const: z_T = -x_W (out of the wall),
# y_T = +z_W (up the text), x_T = y_T × z_T = -y_W (left to right as seen from the MAV)
_C_WT_WALL = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
Q_WT_WALL = tuple(float(x) for x in quat.from_matrix(_C_WT_WALL))


@dataclass(frozen=True)
class WritingNodeParams:
    vehicle: Vehicle = section(Vehicle)
    text: str = param("RSS", doc="text to write (stroke font of writing.py; ^ = superscript)")
    height_m: float = param(0.10, gt=0.01, hi=1.0, unit="m", doc="cap height (thesis: 10-40 cm)")
    speed_mps: float = param(0.075, gt=0, hi=1, unit="m/s", doc="max end effector speed (thesis 7.5-27.5 cm/s)")
    accel_mps2: float = param(0.025, gt=0, hi=5, unit="m/s^2", doc="max end effector acceleration")
    spacing: float = param(0.2, lo=0, hi=2, doc="letter spacing (fraction of the height)")
    press_depth_m: float = param(0.005, lo=0, hi=0.03, unit="m", assumed=True,
                                 doc="pen spring compression while writing (f_c^r = k_s · depth)")
    retract_height_m: float = param(0.03, gt=0, hi=0.3, unit="m", assumed=True, doc="pen clearance between strokes")
    surface_q_WT: tuple[float, ...] = param(list(Q_WT_WALL), length=4, lo=-1, hi=1,
                                            doc="T_WT orientation (safemav calibrate surface); default: wall x = const")
    surface_r_WT_m: tuple[float, ...] = param([1.0, 0.0, 1.5], length=3, lo=-1e3, hi=1e3, unit="m",
                                              doc="T_WT origin: centre of the text on the surface")
    nmpc: AN.ArmNmpcParams = section(AN.ArmNmpcParams)
    delta: K.DeltaParams = section(K.DeltaParams)
    sequence: SQ.SequenceParams = section(SQ.SequenceParams)
    rate_hz: float = param(100.0, gt=0, hi=1000, unit="Hz")
    state_timeout_s: float = param(0.1, gt=0, hi=5, unit="s", doc="older odometry → stop commanding")
    tick_deadline_ms: float = param(10.0, gt=0, hi=1000, unit="ms", doc="a longer solve is a counted deadline miss")

    def validate(self):
        if abs(float(np.linalg.norm(self.surface_q_WT)) - 1.0) > 1e-6:
            raise ValueError("surface_q_WT must be a unit quaternion [x, y, z, w]")
        try:
            W.layout(self.text, self.height_m)
        except (KeyError, ValueError) as e:
            raise ValueError(f"text {self.text!r} cannot be written with the stroke font: {e}") from None

    def writing(self) -> W.WritingParams:
        return W.WritingParams(text=self.text, height_m=self.height_m, spacing=self.spacing, v_max_mps=self.speed_mps,
                               a_max_mps2=self.accel_mps2, press_depth_m=self.press_depth_m,
                               retract_height_m=self.retract_height_m, k_s=self.nmpc.model.k_s)


class ArmNmpcNode(SafemavNode):
    schema = WritingNodeParams

    def __init__(self, overrides: dict | None = None, name: str = "writing", **kwargs):
        super().__init__(name, overrides=overrides, **kwargs)
        p = self.p
        self.C_WT = quat.to_matrix(quat.normalize(np.array(p.surface_q_WT)))
        self.r_WT = np.array(p.surface_r_WT_m)
        self.core = AN.ArmNmpc(p.nmpc, self.C_WT, self.r_WT, p.delta)
        self.arm = K.DeltaArm(p.delta)
        self.seq = SQ.WritingSequence(p.writing(), self.C_WT, self.r_WT, self.core.r_BE0, p.sequence,
                                      dt_s=1.0 / p.rate_hz)
        self.N, self.dt = self.core.N, p.nmpc.dt_s
        self.x = None
        self.t_x = -1e9
        self.ref = None
        self.mission_state = ""
        self.t_state = 0.0
        self.tick = self.misses = self.fallbacks = self.projected = 0
        self.grid = StampGrid(1.0 / self.p.rate_hz)
        self._land_future = None
        self._land_sent = False
        self._last_seq_state = SQ.IDLE
        self.wrench_pub = self.create_publisher(WrenchStamped, T.WRENCH_CMD, QOS_STREAM)
        self.arm_pub = self.create_publisher(ArmCommand, T.ARM_COMMAND, QOS_STREAM)
        self.stats_pub = self.create_publisher(SolverStats, T.NMPC_STATS, QOS_STREAM)
        self.ee_ref_pub = self.create_publisher(PointStamped, T.ARM_EE_REFERENCE, QOS_STREAM)
        self.mav_ref_pub = self.create_publisher(PointStamped, T.ARM_MAV_REFERENCE, QOS_STREAM)
        self.f_ref_pub = self.create_publisher(WrenchStamped, T.ARM_FORCE_REFERENCE, QOS_STREAM)
        self.surface_pub = self.create_publisher(PoseStamped, T.ARM_SURFACE, QOS_LATCHED)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, self._on_ref, QOS_STREAM,
                                 adapt=reference_from_msg)
        self.create_subscription(MissionState, T.MISSION_STATE, self._on_mission, QOS_LATCHED)
        self.mission_client = self.create_client(SetMissionMode, T.SRV_MISSION)
        self.timer = self.create_timer(0.05, self._watchdog)
        self._publish_surface()
        self.diag.set("backend", getattr(self.core, "backend", "?"))
        self.diag.set("text", p.text)
        self.diag.set("writing_duration_s", round(self.seq.duration_s, 2))
        self.diag.set("sequence", SQ.IDLE)

    # ------------------------------------------------------------------ inputs
    def _publish_surface(self) -> None:
        m = PoseStamped()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = T.WORLD_FRAME
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in self.r_WT)
        q = quat.from_matrix(self.C_WT)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        self.surface_pub.publish(m)

    def _on_mission(self, m: MissionState) -> None:
        if m.state != self.mission_state:
            self.mission_state = m.state
            self.t_state = self.now_s()

    def _on_ref(self, ref: ReferenceArrays | None) -> None:
        if ref is None:
            self.diag.count("rejected_reference")
            return
        ts, r, q, v, a, wz = ref
        if len(ts) == 0 or not finite(ts, r, q, v) or np.any(np.diff(ts) <= 0):
            self.diag.count("rejected_reference")
            return
        self.ref = (ts, r, q, v)

    def _on_odom(self, m: Odometry) -> None:
        x = odometry_to_state(m)
        if not finite(x):
            self.diag.count("rejected_odometry")
            return
        self.x = x
        self.t_x = self.now_s()
        t = stamp_to_s(m.header.stamp)
        if self.grid.due(t):
            self._tick(m.header.stamp, t)

    def _watchdog(self) -> None:
        if self.x is None or self.now_s() - self.t_x > self.p.state_timeout_s:
            self.diag.count("stale_state_checks")
            self.diag.status(WARN, "no fresh odometry: not commanding")

    # ------------------------------------------------------------------ references
    def _mission_reference(self, times: np.ndarray):
        """(r_B, v_B, q) of the mission's reference at times (hover where we are without one)."""
        K_ = len(times)
        if self.ref is None:
            return np.tile(self.x[0:3], (K_, 1)), np.zeros((K_, 3)), np.tile(self.seq.q_ref, (K_, 1))
        ts, r, q, v = self.ref
        r_B = np.stack([np.interp(times, ts, r[:, i]) for i in range(3)], axis=1)
        v_B = np.stack([np.interp(times, ts, v[:, i]) for i in range(3)], axis=1)
        v_B[(times < ts[0]) | (times > ts[-1])] = 0.0
        idx = np.clip(np.searchsorted(ts, times), 0, len(ts) - 1)
        qq = q[idx].copy()
        qq /= np.linalg.norm(qq, axis=1, keepdims=True)
        return r_B, v_B, qq

    def _update_sequence(self, t: float) -> str:
        st = self.seq.state(t)
        if st == SQ.IDLE and self.mission_state == "Hold" and self.ref is not None \
                and self.now_s() - self.t_state >= self.p.sequence.settle_s:
            r_hover, _, _ = self._mission_reference(np.array([t]))
            self.seq.start(t, r_hover[0])
            st = self.seq.state(t)
            p = self.p
            self.diag.event(OK, f"writing text={p.text!r} height_m={p.height_m:g} speed_mps={p.speed_mps:g} "
                                f"accel_mps2={p.accel_mps2:g} ({self.seq.duration_s:.1f} s)")
        if st != self._last_seq_state:
            self.diag.event(OK, f"writing sequence {self._last_seq_state} -> {st}")
            self.diag.set("sequence", st)
            self._last_seq_state = st
        if st == SQ.DONE and self.p.sequence.land_after and not self._land_sent:
            if self.mission_client.service_is_ready():
                self._land_future = self.mission_client.call_async(SetMissionMode.Request(mode="land"))
                self._land_sent = True
                self.diag.event(OK, "writing done: landing commanded")
            else:
                self.diag.count("mission_service_unavailable")
        return st

    # ------------------------------------------------------------------ tick
    def _tick(self, stamp, t: float) -> None:
        st = self._update_sequence(t)
        N = self.N
        times = t + self.dt * np.arange(N + 1)
        if st in (SQ.IDLE, SQ.DONE):
            r_B, v_B, q = self._mission_reference(times)
            C = quat.to_matrix(q[0])
            r_E = r_B + C @ self.core.r_BE0
            f = np.zeros(N + 1)
            track = np.zeros(N + 1)
            contact = False
        else:
            hr = self.seq.reference(times)
            r_B, v_B, r_E, f, track = hr.r_B, hr.v_B, hr.r_E, hr.f, hr.track_E
            q = np.tile(self.seq.q_ref, (N + 1, 1))
            contact = bool(hr.contact[0])
        ref = AN.ArmNmpcReference(r_B=r_B, q=q, v_B=v_B, w=np.zeros((N + 1, 3)), r_E=r_E, f=f, track_E=track)
        sol = self.core.solve(self.x, ref, tick_s=1.0 / self.p.rate_hz)
        self.tick += 1
        missed = sol.solve_time_ms > self.p.tick_deadline_ms
        self.misses += int(missed)
        self.fallbacks += int(sol.fallback)
        if sol.fallback:
            self.diag.count("fallbacks")
            self.diag.status(WARN if self.core.consecutive_fallbacks < 10 else ERROR, f"fallback: {sol.status}")
        else:
            self.diag.status(OK, st)
        u = sol.u0
        if not finite(u):
            return
        w = WrenchStamped()
        w.header.stamp = stamp
        w.header.frame_id = T.BODY_FRAME
        w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = (float(x) for x in u[:3])
        w.wrench.force.z = float(u[3])
        self.wrench_pub.publish(w)
        cmd = self.arm.command(u[4:7], 1.0 / self.p.rate_hz)
        self.projected += int(cmd.projected)
        if cmd.projected:
            self.diag.count("reprojected_commands")
        a = ArmCommand()
        a.header.stamp = stamp
        a.header.frame_id = "arm_base"
        a.r_ae.x, a.r_ae.y, a.r_ae.z = (float(x) for x in cmd.p_AE)
        a.joint_angles_rad = [float(x) for x in cmd.theta]
        a.contact = contact
        a.reprojected = bool(cmd.projected)
        self.arm_pub.publish(a)
        for pub, vec in ((self.ee_ref_pub, r_E[0]), (self.mav_ref_pub, r_B[0])):
            ps = PointStamped()
            ps.header.stamp = stamp
            ps.header.frame_id = T.WORLD_FRAME
            ps.point.x, ps.point.y, ps.point.z = (float(x) for x in vec)
            pub.publish(ps)
        fr = WrenchStamped()
        fr.header.stamp = stamp
        fr.header.frame_id = "end_effector"
        fr.wrench.force.z = float(f[0])
        fr.wrench.torque.z = 1.0 if contact else 0.0          # contact flag (evaluation)
        fr.wrench.torque.x = float(SQ.STATES.index(st))       # sequence state index (evaluation)
        self.f_ref_pub.publish(fr)
        s = SolverStats()
        s.header.stamp = stamp
        s.solver = "nmpc-arm/rti"
        s.solve_time_ms = float(sol.solve_time_ms)
        s.deadline_ms = float(self.p.tick_deadline_ms)
        s.iterations = int(sol.qp_iterations or 0)
        s.status = str(sol.status)
        s.fallback = bool(sol.fallback)
        s.deadline_missed = bool(missed)
        s.tick = self.tick
        s.deadline_misses = self.misses
        s.fallbacks = self.fallbacks
        s.cost = float(sol.cost) if np.isfinite(sol.cost) else -1.0
        self.stats_pub.publish(s)


def main(argv=None):
    return run_node(ArmNmpcNode, argv)
