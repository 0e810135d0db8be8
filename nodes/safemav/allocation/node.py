"""Allocation node: /control/wrench → /motor_commands (signed per-motor thrust), reacting to /motor_health.

A motor declared failed on /motor_health is pinned to 0 N and the configured failure strategy is
applied (thesis 4.6); the switch is reported on /diagnostics as an event.  With ``recovery.enabled``
the reconfiguration policy of :mod:`safemav.recovery.policy` runs here as in the NMPC node (same
parameters, same stage rule on /odometry): stage 1 keeps every motor in its direction (yaw given up
first), stage 2 applies ``failure_strategy`` with the post-failure weights and direction hysteresis.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import MotorCommands, MotorHealth, SolverStats

from safemav.common import topics as T
from safemav.common.rosconv import odometry_to_state
from safemav.common.rosnode import ERROR, OK, QOS_STREAM, WARN, SafemavNode, finite, run_node, stamp_to_s
from safemav.recovery.policy import RecoveryPolicy, apply_allocation

from .core import Allocator
from .params import AllocationNodeParams, with_idle


class AllocationNode(SafemavNode):
    schema = AllocationNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("allocation", overrides=overrides, **kwargs)
        self.core = Allocator(with_idle(self.p))
        self.pub = self.create_publisher(MotorCommands, T.MOTOR_COMMANDS, QOS_STREAM)
        self.stats_pub = self.create_publisher(SolverStats, T.ALLOCATION_STATS, QOS_STREAM)
        self.create_subscription(WrenchStamped, T.WRENCH_CMD, self._on_wrench, QOS_STREAM)
        self.create_subscription(MotorHealth, T.MOTOR_HEALTH, self._on_health, QOS_STREAM)
        self.tick = 0
        self.misses = 0
        p = self.p
        # the allocation applies only the allocation half of the policy: no NMPC box is needed here
        rp = dataclasses.replace(p.recovery, strategy=p.failure_strategy, box="healthy")
        self.recovery = RecoveryPolicy(rp, p.vehicle, None, ((0, 0, 0, 0), (1, 1, 1, 1)), p.weights,
                                       p.vehicle.propulsion.t_hyst_s)
        if rp.enabled:
            self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)

    def _on_health(self, m: MotorHealth) -> None:
        if not self.p.follow_health:
            return
        for i, failed in enumerate(m.failed):
            if failed and not self.core.failed[i]:
                if self.p.idle_thrust_n > 0:          # back to the full thrust range (set_failed rebuilds)
                    self.core.params = dataclasses.replace(self.core.params, vehicle=self.p.vehicle)
                self.core.set_failed(i, True)
                ch = self.recovery.on_failure(i, self.now_s())
                if ch is not None:
                    self._apply_recovery(ch[1])
                self.diag.event(WARN, f"motor {i + 1} failed: allocation strategy {self.core.effective_strategy}"
                                      f" (recovery stage {self.recovery.stage})")
                self.diag.set("strategy", self.core.effective_strategy)

    def _apply_recovery(self, cfg) -> None:
        try:
            apply_allocation(self.core, cfg)
        except (ValueError, TypeError) as e:   # keep flying with the plain set_failed configuration
            self.diag.count("recovery_rejected")
            self.diag.event(ERROR, f"recovery configuration rejected: {e}")
            return
        self.diag.set("recovery_stage", self.recovery.stage)

    def _on_odom(self, m: Odometry) -> None:
        if self.recovery.stage != "stabilise":
            return
        x = odometry_to_state(m)
        if not finite(x):
            return
        ch = self.recovery.update(self.now_s(), x[10:13], x[3:7])
        if ch is not None:
            self._apply_recovery(ch[1])
            self.diag.event(WARN, f"attitude recovered: allocation strategy {self.core.effective_strategy}, "
                                  f"weights {list(ch[1].weights)}, t_hyst {ch[1].t_hyst_s} s")

    def _on_wrench(self, m: WrenchStamped) -> None:
        u = np.array([m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z, m.wrench.force.z])
        t0 = time.perf_counter()
        res = self.core.allocate(u, stamp_to_s(m.header.stamp))
        ms = (time.perf_counter() - t0) * 1e3
        if res.rejected:
            self.diag.count("rejected_wrench")
            return
        out = MotorCommands()
        out.header.stamp = m.header.stamp
        out.header.frame_id = T.BODY_FRAME
        out.thrust_n = [float(x) for x in res.f]
        out.reversed = [bool(x) for x in res.reversed]
        out.failed = [bool(x) for x in self.core.failed]
        out.wrench_cmd = [float(x) for x in u]
        out.wrench_achieved = [float(x) for x in res.u_achieved]
        out.saturated = bool(res.saturated)
        self.pub.publish(out)
        self.tick += 1
        missed = ms > self.p.deadline_ms
        self.misses += int(missed)
        if res.saturated:
            self.diag.count("saturated")
        st = SolverStats(solver="allocation/active-set-64", solve_time_ms=ms, deadline_ms=self.p.deadline_ms,
                         status="ok" if res.converged else "not_converged", fallback=False,
                         deadline_missed=missed, tick=self.tick, deadline_misses=self.misses, cost=float(res.cost))
        st.header.stamp = m.header.stamp
        self.stats_pub.publish(st)
        self.diag.status(OK, f"strategy {self.core.effective_strategy}")


def main(argv=None):
    return run_node(AllocationNode, argv)
