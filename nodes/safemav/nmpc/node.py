"""NMPC node: /odometry + /reference → /control/wrench ([M_B, T]) at 100 Hz, with predictions and stats.

The control tick is driven by the state: a solve starts as soon as an odometry sample crosses the
next 10 ms boundary (no timer phase error, minimal latency; in the lockstep simulator this makes a
run repeatable), and the command carries the stamp of the state it was computed from.  A timer
watches for a missing state.

Motor failure (thesis 4.6, 4.8.2): on the first motor declared failed on /motor_health the node
applies the reconfiguration policy of :mod:`safemav.recovery.policy` (reduced input box, post-failure
weights, stage 1 "stabilise" then stage 2 "recover") through the core's setters, and reports each
stage as a diagnostics event.

Failsafes: solver failure or deadline overrun → the core's shifted previous solution (reported on
/nmpc/stats and /diagnostics); odometry older than ``state_timeout_s`` → no command is published,
so the MAVLink node stops streaming and PX4's own failsafe takes over.
"""
from __future__ import annotations

from collections import deque

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from safemav_interfaces.msg import MotorHealth, SolverStats
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common.grid import StampGrid
from safemav.common import topics as T
from safemav.common.rosconv import ReferenceArrays, odometry_to_state, reference_from_msg
from safemav.common.rosnode import ERROR, OK, QOS_STREAM, WARN, SafemavNode, finite, run_node, stamp_to_s

from safemav.recovery.policy import RecoveryPolicy, apply_nmpc

from .core import Nmpc, NmpcReference
from .model import predict
from .disturbance import DisturbanceObserver
from .params import NmpcNodeParams


class NmpcNode(SafemavNode):
    schema = NmpcNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("nmpc", overrides=overrides, **kwargs)
        self.core = Nmpc(self.p)
        self.x = None
        self.t_x = -1e9
        self.ref = None
        self.tick = 0
        self._skips = 0                   # stale ticks skipped in a row
        self.stale_skips = 0
        self.diag.count("stale_ticks_skipped", 0)
        self.misses = 0
        self.fallbacks = 0
        self.pub = self.create_publisher(WrenchStamped, T.WRENCH_CMD, QOS_STREAM)
        self.stats_pub = self.create_publisher(SolverStats, T.NMPC_STATS, QOS_STREAM)
        self.path_pub = self.create_publisher(Path, T.NMPC_PATH, 5)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, self._on_ref, QOS_STREAM,
                                 adapt=reference_from_msg)
        self.create_subscription(MotorHealth, T.MOTOR_HEALTH, self._on_health, QOS_STREAM)
        p = self.p
        self.recovery = RecoveryPolicy(p.recovery, p.vehicle, p.weights, (p.u_min, p.u_max), (1.0, 1.0, 1.0, 1.0),
                                       p.vehicle.propulsion.t_hyst_s)
        self.grid = StampGrid(1.0 / self.p.rate_hz)
        self.timer = self.create_timer(0.05, self._watchdog)
        # offset-free NMPC (issue 19): an external force/moment estimate in the prediction model
        self.obs = (DisturbanceObserver(p.disturbance, p.vehicle.mass_kg, p.vehicle.inertia_kgm2)
                    if p.disturbance.enabled else None)
        self._u_last = np.array([0.0, 0.0, 0.0, p.vehicle.hover_thrust_n])
        # the commands sent, with the graph time each came into force: max(the state's stamp, the clock when
        # it was published) + delay_compensation_s. The observer pairs a state with the command in force at
        # its stamp: behind the vehicle (issue 18) the newest command was sent only now, and pairing it with
        # an older state read the difference as a disturbance
        self._u_hist: list[tuple[float, np.ndarray]] = []
        self._z_ground: float | None = None
        self._mass, self._J = p.vehicle.mass_kg, np.asarray(p.vehicle.inertia_kgm2, dtype=float)
        self._obs_stage = "healthy"
        # the observer's force estimate over the last ~0.3 s (100 Hz ticks): at a motor failure the one from
        # before the failure began is kept (below)
        self._f_hist: deque = deque(maxlen=max(1, int(round(0.3 * p.rate_hz))))
        self._f_keep = np.zeros(3)
        self._path_every = max(1, int(round(self.p.rate_hz / self.p.path_rate_hz)))
        self.diag.set("backend", getattr(self.core, "backend", "?"))

    def _on_odom(self, m: Odometry) -> None:
        # 400 Hz in, 100 Hz used: only the sample a tick starts on is converted (issue 18)
        t = stamp_to_s(m.header.stamp)
        if not self.grid.due(t):                  # ticks on multiples of the period (safemav.common.grid)
            if self.x is not None:
                self.t_x = self.now_s()
            return
        x = odometry_to_state(m)
        if not finite(x):
            self.diag.count("rejected_odometry")
            return
        self.x = x
        self.t_x = now = self.now_s()
        age = now - t
        if not 0.0 < age < 1.0:     # on time, or another clock (a recording replayed without its /clock)
            age = 0.0
        if self._stale(age):
            return
        self._tick(m.header.stamp, t, age)

    def _stale(self, age_s: float) -> bool:
        """Skip this tick? Real time on a saturated onboard computer (issue 18): when the process falls
        behind, the odometry of the last tens of milliseconds waits in a queue and each of its ticks would
        cost a solve (with the allocation and the link, ~3 of the ~4 ms the 400 Hz chain costs per tick)
        for a command that is obsolete when it leaves: the backlog then never drains, the commands act
        ever later and the vehicle goes unstable (realtime_square: 60-100 ms behind, then a false motor
        declaration). Skipping such ticks drains it within a few ticks; ``max_stale_skips`` bounds the
        time without a new command."""
        lim = self.p.stale_skip_s
        if lim <= 0 or age_s <= lim or self._skips >= self.p.max_stale_skips:
            self._skips = 0
            return False
        self._skips += 1
        self.stale_skips += 1
        self.diag.count("stale_ticks_skipped")
        return True

    def _on_ref(self, ref: ReferenceArrays | None) -> None:
        if ref is None:
            self.diag.count("rejected_reference")
            return
        ts, r, q, v, a, wz = ref
        if len(ts) == 0 or not finite(ts, r, q, v, a) or np.any(np.diff(ts) <= 0):
            self.diag.count("rejected_reference")
            return
        m_kg = self.p.vehicle.mass_kg
        thrust = m_kg * np.linalg.norm(a + np.array([0.0, 0.0, 9.81]), axis=1)
        uff = np.zeros((len(ts), 4))
        uff[:, 3] = thrust
        w = np.zeros((len(ts), 3))
        w[:, 2] = wz
        self.ref = (ts, r, q, v, w, uff)

    def _on_health(self, m: MotorHealth) -> None:
        for i, failed in enumerate(m.failed):
            if failed and not self.recovery.failed[i]:
                ch = self.recovery.on_failure(i, self.now_s())
                if ch is not None:
                    self._apply_recovery(ch[0], f"motor {i + 1} failed")

    def _apply_recovery(self, cfg, why: str) -> None:
        try:
            apply_nmpc(self.core, cfg)
        except ValueError as e:            # a bad box from the policy must not kill the node
            self.diag.count("recovery_rejected")
            self.diag.event(ERROR, f"{why}: recovery configuration rejected: {e}")
            return
        st = self.recovery.stage
        self.diag.event(WARN, f"{why}: NMPC stage {st}, box {[round(v, 3) for v in cfg.u_min]}.."
                              f"{[round(v, 3) for v in cfg.u_max]}, q_q {list(cfg.weights.q_q)}")
        self.diag.set("recovery_stage", st)

    def _watchdog(self) -> None:
        if self.x is None or self.now_s() - self.t_x > self.p.state_timeout_s:
            self.diag.count("stale_state_checks")
            self.diag.status(WARN, "no fresh odometry: not commanding")

    def _update_disturbance(self, t: float) -> None:
        """The observer learns in the air only (on the ground the contact is no disturbance: held). A motor
        failure resets its moment; its force from before the failure (0.3 s before the declaration, ahead of
        the failure's own transient) is kept: a payload, weak propellers or the wind do not change when a
        motor stops, and the five-motor flight needs their compensation most (robustness campaign, session
        12: at -10/-15 % thrust and +20 % mass the failure was found in 0.10 s and the vehicle then sank
        1.9 m to the ground with the force reset to zero). While the recovery stabilises the kept force is
        applied and nothing is learnt; from the recovery's second stage on the observer starts from it and
        gives the force and the roll/pitch moment."""
        if self.obs is None:
            return
        z = float(self.x[2])
        self._z_ground = z if self._z_ground is None else min(self._z_ground, z)
        stage = self.recovery.stage
        if stage != self._obs_stage:             # a motor failed, or the attitude recovered: start afresh
            if self._obs_stage == "healthy":
                self._f_keep = (self._f_hist[0].copy() if self._f_hist and self.p.disturbance.keep_force_on_failure
                                else np.zeros(3))
            self._obs_stage = stage
            self.obs.reset(f_W=self._f_keep)
            self.core.set_disturbance(self._f_keep, np.zeros(3))
            self.diag.set("disturbance_kept_f_W_n", [round(float(v), 2) for v in self._f_keep])
        if stage == "stabilise":                 # the recovery's first stage: its own model and the kept force
            return
        airborne = z - self._z_ground > self.p.disturbance.min_height_m
        f_W, m_B = self.obs.update(t, self.x[7:10], self.x[10:13], self.x[3:7], self._u_at(t), airborne)
        if stage != "healthy":
            # five motors: the yaw moment the allocation cannot give reads as a yaw disturbance, and taking
            # it (all three axes) crashed the showcase; roll and pitch (a CoM offset) and the force stay
            m_B = np.array([m_B[0], m_B[1], 0.0])
        self.core.set_disturbance(f_W, m_B)
        if stage == "healthy":
            self._f_hist.append(np.array(f_W, dtype=float))
        if self.tick % 100 == 0:
            self.diag.set("disturbance_f_W_n", [round(float(v), 2) for v in f_W])
            self.diag.set("disturbance_m_B_nm", [round(float(v), 3) for v in m_B])

    def _u_at(self, t: float) -> np.ndarray:
        """The command in force at graph time t (the oldest one kept if t is older still)."""
        for t_on, u in reversed(self._u_hist):
            if t_on <= t:
                return u
        return self._u_hist[0][1] if self._u_hist else self._u_last

    def _tick(self, stamp, t: float, age_s: float = 0.0) -> None:
        self._update_disturbance(t)
        if self.recovery.stage == "stabilise":
            ch = self.recovery.update(self.now_s(), self.x[10:13], self.x[3:7])
            if ch is not None:
                self._apply_recovery(ch[0], "attitude recovered")
        # the command computed now acts delay_compensation_s later: start from the state then, reached with
        # the command in force until then (the model with the disturbance estimate). A state that was already
        # age_s old on the graph clock when its tick came (real time, the process behind the vehicle: issue
        # 18) is that much older still: predicted further, up to age_compensation_max_s
        tau = self.p.delay_compensation_s + min(max(0.0, age_s), self.p.age_compensation_max_s)
        x0 = predict(self.x, self._u_last, tau, self._mass, self._J, self.core.f_dist, self.core.m_dist)
        t0 = t + tau
        if self.ref is None:
            ref = NmpcReference.hover(self.x[0:3], 0.0, self.p)
        else:
            ts, r, q, v, w, uff = self.ref
            ref = NmpcReference.from_samples(t0, ts, r, self.p, q=q, v=v, w=w, u_ff=uff)
        sol = self.core.solve(x0, ref)
        self.tick += 1
        missed = sol.solve_time_ms > self.p.tick_deadline_ms
        self.misses += int(missed)
        self.fallbacks += int(sol.fallback)
        if sol.fallback:
            self.diag.count("fallbacks")
            self.diag.status(WARN if self.core.consecutive_fallbacks < 10 else ERROR, f"fallback: {sol.status}")
        else:
            self.diag.status(OK, "ok")
        u = sol.u0
        if finite(u):
            self._u_last = np.clip(u, self.core.u_min, self.core.u_max)
            now = self.now_s()
            t_on = now if t < now < t + 1.0 else t          # sent now: in force from then (see _u_hist)
            self._u_hist.append((t_on + self.p.delay_compensation_s, self._u_last))
            if len(self._u_hist) > 16:
                del self._u_hist[0]
            w = WrenchStamped()
            w.header.stamp = stamp
            w.header.frame_id = T.BODY_FRAME
            w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = (float(x) for x in u[:3])
            w.wrench.force.z = float(u[3])
            self.pub.publish(w)
        st = SolverStats()
        st.header.stamp = stamp
        st.solver = f"nmpc/{self.p.solver.scheme}"
        st.solve_time_ms = float(sol.solve_time_ms)
        st.deadline_ms = float(self.p.tick_deadline_ms)
        st.iterations = int(getattr(sol, "qp_iterations", 0) or 0)
        st.status = str(sol.status)
        st.fallback = bool(sol.fallback)
        st.deadline_missed = bool(missed)
        st.tick = self.tick
        st.deadline_misses = self.misses
        st.fallbacks = self.fallbacks
        st.cost = float(sol.cost) if np.isfinite(sol.cost) else -1.0
        self.stats_pub.publish(st)
        if self.tick % self._path_every == 0 and sol.X is not None:
            self._publish_path(sol.X, t)

    def _publish_path(self, X, t) -> None:
        path = Path()
        path.header.stamp = self.get_clock().now().to_msg()
        path.header.frame_id = T.WORLD_FRAME
        times = t + self.core.times
        for k in range(0, len(X), 5):
            ps = PoseStamped()
            ps.header.frame_id = T.WORLD_FRAME
            sec = int(times[k]); ps.header.stamp.sec = sec; ps.header.stamp.nanosec = int((times[k] - sec) * 1e9)
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in X[k, 0:3])
            o = ps.pose.orientation
            o.x, o.y, o.z, o.w = (float(v) for v in X[k, 3:7])
            path.poses.append(ps)
        self.path_pub.publish(path)


def main(argv=None):
    return run_node(NmpcNode, argv)
