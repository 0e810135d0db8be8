"""Linear MPC node: /odometry + /reference → /attitude_setpoint (q_WB, T [N]) and /mpc/stats.

The position MPC of thesis 3.4-3.5 / 3.7.1 (:class:`safemav.mpc.core.LinearMpc`) runs on a grid of
the node clock driven by the state, like the NMPC node: a solve starts as soon as an odometry sample
crosses the next multiple of ``1 / rate_hz`` (thesis: 20 Hz), and every setpoint carries the stamp
of the state it was computed from.  Between solves the last command is re-sent at ``output_rate_hz``
(stamped with the newest state) so PX4's offboard stream stays alive and the lockstep simulator,
which advances one 10 ms control tick per fresh setpoint, keeps going; set ``output_rate_hz`` equal to
``rate_hz`` to publish only solves.

The reference (trajectory_msgs/MultiDOFJointTrajectory, ``safemav.common.rosconv.reference_arrays``)
is interpolated linearly onto the MPC's own grid t + k dt_s, k = 0..N (held after its last sample):
positions, velocities and accelerations (feed-forward), yaw from the orientations.

Failsafes: an odometry sample with NaN/Inf is rejected and counted (no tick); odometry older than
``state_timeout_s`` → nothing is published, so the MAVLink node stops streaming and PX4's
offboard-loss failsafe takes over; a bad reference is rejected (the previous one is kept; with none,
hover where the vehicle is); solver failures are the core's fallbacks (shifted solution, then hover),
reported on /mpc/stats and /diagnostics.  While the FCU reports disarmed the core is reset, so the
integral terms of eq 3.27 start from zero at every take-off.
"""
from __future__ import annotations

import math

import numpy as np
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import AttitudeThrust, FcuState, SolverStats
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common.grid import StampGrid
from safemav.common import quat
from safemav.common import topics as T
from safemav.common.rosconv import ReferenceArrays, odometry_to_state, reference_from_msg
from safemav.common.rosnode import (ERROR, OK, QOS_LATCHED, QOS_STREAM, WARN, SafemavNode, finite, run_node,
                                    stamp_to_s)

from .core import FALLBACK_HOVER, FALLBACK_SHIFTED, QP_FAILED, REF_INVALID, STATE_INVALID, LinearMpc, MpcReference, MpcState
from .params import MpcNodeParams

_FLAGS = ((REF_INVALID, "ref_invalid"), (STATE_INVALID, "state_invalid"), (QP_FAILED, "qp_failed"),
          (FALLBACK_SHIFTED, "shifted"), (FALLBACK_HOVER, "hover"))


def status_text(status: int) -> str:
    """'ok' or the core's status flags joined by '+' (e.g. 'qp_failed+shifted')."""
    if status == 0:
        return "ok"
    return "+".join(name for bit, name in _FLAGS if status & bit) or f"status {status}"


class MpcNode(SafemavNode):
    schema = MpcNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("mpc", overrides=overrides, **kwargs)
        self.core = LinearMpc(self.p)
        self.N = self.core.N
        self._k = np.arange(self.N + 1) * self.p.dt_s
        self.x = None
        self.t_x = -1e9
        self.ref = None                 # (ts, r, v, a, yaw_unwrapped, yaw_rate)
        self.armed = None               # None: no FcuState seen (standalone / tests)
        self.last_cmd = None            # (q, w, thrust)
        self.tick = 0
        self.solves = 0
        self.misses = 0
        self.fallbacks = 0
        self.out_grid = StampGrid(1.0 / self.p.output_rate_hz)
        self.t_next_solve = None
        self.pub = self.create_publisher(AttitudeThrust, T.ATTITUDE_SETPOINT, QOS_STREAM)
        self.stats_pub = self.create_publisher(SolverStats, T.MPC_STATS, QOS_STREAM)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, self._on_ref, QOS_STREAM,
                                 adapt=reference_from_msg)
        self.create_subscription(FcuState, T.FCU_STATE, self._on_fcu, QOS_LATCHED)
        self.timer = self.create_timer(0.05, self._watchdog)
        self.diag.set("model", self.p.model)
        self.diag.set("horizon", f"{self.N} x {self.p.dt_s:g} s")

    # ------------------------------------------------------------------ inputs
    def _on_fcu(self, m: FcuState) -> None:
        self.armed = bool(m.armed)
        if not self.armed and self.p.reset_when_disarmed:
            self.core.reset()

    def _on_ref(self, ref: ReferenceArrays | None) -> None:
        if ref is None:
            self.diag.count("rejected_reference")
            return
        ts, r, q, v, a, wz = ref
        if len(ts) == 0 or not finite(ts, r, q, v, a, wz) or np.any(np.diff(ts) <= 0):
            self.diag.count("rejected_reference")
            return
        nq = np.linalg.norm(q, axis=1)
        if np.any(nq < 0.5) or np.any(nq > 1.5):
            self.diag.count("rejected_reference")
            return
        yaw = np.unwrap([quat.yaw(qq / n) for qq, n in zip(q, nq)])
        self.ref = (ts, r, v, a, yaw, wz)

    def _on_odom(self, m: Odometry) -> None:
        x = odometry_to_state(m)
        t = stamp_to_s(m.header.stamp)
        if not finite(x) or not math.isfinite(t) or np.linalg.norm(x[3:7]) < 0.5:
            self.diag.count("rejected_odometry")
            return
        now = self.now_s()
        if abs(now - t) > self.p.state_timeout_s:   # a stale (or future) estimate is no estimate
            self.diag.count("stale_odometry")
            return
        self.x = x
        self.t_x = now
        due = self.out_grid.due(t)                 # outputs on multiples of the period (safemav.common.grid)
        if self.out_grid.jumped:                   # the clock went back (replay, reset): start again
            self.core.reset()
            self.diag.count("clock_jumps")
            self.t_next_solve = None
        if due:
            self._tick(m.header.stamp, t)

    def _watchdog(self) -> None:
        if self.x is None or self.now_s() - self.t_x > self.p.state_timeout_s:
            self.diag.count("stale_state_checks")
            self.diag.status(WARN, "no fresh odometry: not commanding")

    # ------------------------------------------------------------------ control
    def reference_at(self, t: float, r_now: np.ndarray) -> MpcReference:
        """The stored reference on the MPC grid t + k dt (hover at r_now when there is none)."""
        if self.ref is None:
            return MpcReference(r_WB=np.asarray(r_now, float).copy(), yaw_rad=quat.yaw(self.x[3:7]))
        ts, r, v, a, yaw, wz = self.ref
        tq = t + self._k
        R = np.empty((self.N + 1, 3)); V = np.empty((self.N + 1, 3)); A = np.empty((self.N + 1, 3))
        for i in range(3):
            R[:, i] = np.interp(tq, ts, r[:, i])
            V[:, i] = np.interp(tq, ts, v[:, i])
            A[:, i] = np.interp(tq, ts, a[:, i])
        if tq[0] > ts[-1]:                         # past the end of the reference: hold its last point
            V[:] = 0.0
            A[:] = 0.0
        y = np.interp(tq, ts, yaw)
        y = (y + math.pi) % (2 * math.pi) - math.pi
        yr = float(np.interp(t, ts, wz)) if tq[0] <= ts[-1] else 0.0
        return MpcReference(r_WB=R, v_WB=V, a_WB=A, yaw_rad=y, yaw_rate_rps=yr)

    def _tick(self, stamp, t: float) -> None:
        self.tick += 1
        Ps = 1.0 / self.p.rate_hz
        if self.t_next_solve is None or t >= self.t_next_solve - 1e-4 or self.last_cmd is None:
            self.t_next_solve = (math.floor((t + 1e-4) / Ps) + 1) * Ps
            self._solve(stamp, t)
        else:
            self._publish(stamp, *self.last_cmd)
            self.diag.count("setpoints_repeated")

    def _solve(self, stamp, t: float) -> None:
        x = self.x
        st = MpcState(r_WB=x[0:3], v_WB=x[7:10], q_WB=x[3:7], w_B=x[10:13], stamp_s=t)
        if self.ref is not None and t > self.ref[0][-1] + 1.0:
            self.diag.count("stale_reference_ticks")
        out = self.core.solve(st, self.reference_at(t, x[0:3]))
        self.solves += 1
        missed = out.solve_time_ms > self.p.tick_deadline_ms
        fallback = bool(out.status & (FALLBACK_SHIFTED | FALLBACK_HOVER))
        self.misses += int(missed)
        self.fallbacks += int(fallback)
        if out.status:
            self.diag.count("status_" + status_text(out.status))
        if fallback:
            self.diag.count("fallbacks")
            self.diag.status(ERROR if out.status & FALLBACK_HOVER else WARN, f"fallback: {status_text(out.status)}")
        elif out.status & REF_INVALID:
            self.diag.status(WARN, "reference rejected by the core: holding")
        else:
            self.diag.status(OK, "ok")
        self.diag.set("slack_max", f"{out.slack_max:.3g}")
        q = np.asarray(out.q_WB_cmd, float)
        w = np.array([0.0, 0.0, float(out.yaw_rate_cmd_rps)])
        if finite(q, w, out.thrust_n) and abs(np.linalg.norm(q) - 1.0) < 1e-3:
            self.last_cmd = (q, w, float(out.thrust_n))
            self._publish(stamp, *self.last_cmd)
        else:                                       # the core never returns this; do not send it if it does
            self.diag.count("rejected_outputs")
        s = SolverStats()
        s.header.stamp = stamp
        s.solver = f"mpc/{self.p.model}"
        s.solve_time_ms = float(out.solve_time_ms)
        s.deadline_ms = float(self.p.tick_deadline_ms)
        s.iterations = int(max(out.iterations, 0))
        s.status = status_text(out.status)
        s.fallback = fallback
        s.deadline_missed = bool(missed)
        s.tick = self.solves
        s.deadline_misses = self.misses
        s.fallbacks = self.fallbacks
        s.cost = -1.0                               # the core reports no cost
        self.stats_pub.publish(s)

    def _publish(self, stamp, q, w, thrust_n) -> None:
        m = AttitudeThrust()
        m.header.stamp = stamp
        m.header.frame_id = T.WORLD_FRAME
        m.q_wb.x, m.q_wb.y, m.q_wb.z, m.q_wb.w = (float(v) for v in q)
        m.w_b.x, m.w_b.y, m.w_b.z = (float(v) for v in w)
        m.thrust_n = thrust_n
        m.thrust_normalized = math.nan    # the link's: it converts thrust_n at the measured voltage (mavlink.thrust)
        m.use_rates = bool(self.p.use_rates)
        self.pub.publish(m)


def main(argv=None):
    return run_node(MpcNode, argv)
