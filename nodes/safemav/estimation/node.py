"""Estimation node: /imu (400 Hz) + /mocap/pose (100 Hz) → /odometry of the body frame at IMU rate.

Policy for late poses is the core's (buffer and re-propagate, see ``safemav.estimation.core``).
Status changes (init → ok → degraded → lost) are /diagnostics events.
"""
from __future__ import annotations


import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu
from std_msgs.msg import Header

from safemav.common import topics as T
from safemav.common import trace
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import ERROR, OK, QOS_STREAM, WARN, SafemavNode, run_node, stamp_to_s

from .core import Eskf, warmup
from .params import EstimationNodeParams

LEVEL = {"ok": OK, "init": WARN, "degraded": WARN, "lost": ERROR}


class EstimationNode(SafemavNode):
    schema = EstimationNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("estimation", overrides=overrides, **kwargs)
        warmup()                # the numba kernels compile (cold cache: seconds) now, not in the first IMU callback
        self.core = Eskf(self.p)
        self.pub = self.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
        self.create_subscription(Imu, T.IMU, self._on_imu, QOS_STREAM)
        self.create_subscription(PoseStamped, self.p.pose_topic, self._on_pose, QOS_STREAM)
        self._echo_pub = self.create_publisher(Header, T.SIM_LOCKSTEP_POSE, QOS_STREAM) if self.p.lockstep_echo else None
        self.n_imu = 0
        self.last_status = None
        self.msg = Odometry()
        self.msg.header.frame_id = T.WORLD_FRAME
        self.msg.child_frame_id = T.BODY_FRAME
        # how old each pose is when it arrives, against the newest IMU sample (graph time): the mocap's
        # own latency plus the transport's; in lockstep the transport's share should be nil
        self._pose_age_ms = np.zeros(100)
        self._n_pose = 0
        self._pose_age_max_ms = 0.0

    def _on_imu(self, m: Imu) -> None:
        t = stamp_to_s(m.header.stamp)
        a, g = m.linear_acceleration, m.angular_velocity
        if not self.core.propagate(t, np.array([a.x, a.y, a.z]), np.array([g.x, g.y, g.z])):
            self.diag.count("rejected_imu")
            return
        self.n_imu += 1
        if not self.core.initialised or self.n_imu % self.p.publish_every:
            return
        est = self.core.output(t)
        if est.status != self.last_status:
            self.diag.event(LEVEL.get(est.status, WARN), f"estimator {self.last_status} -> {est.status}")
            self.last_status = est.status
            self.diag.status(LEVEL.get(est.status, WARN), est.status)
        fill_odometry(self.msg, m.header.stamp, est.r_WB, est.q_WB, est.v_WB, est.w_B, est.pose_cov, est.twist_cov)
        self.pub.publish(self.msg)

    def _on_pose(self, m: PoseStamped) -> None:
        p, q = m.pose.position, m.pose.orientation
        t_pose = stamp_to_s(m.header.stamp)
        trace.record("estimation/pose_received", int(round(t_pose * 1e6)) * 1000)
        if self.n_imu:
            age_ms = 1e3 * (self.core.time_s - t_pose)
            self._pose_age_ms[self._n_pose % len(self._pose_age_ms)] = age_ms
            self._n_pose += 1
            self._pose_age_max_ms = max(self._pose_age_max_ms, age_ms)
            if self._n_pose % len(self._pose_age_ms) == 0:
                self.diag.set("pose_age_ms_median", f"{np.median(self._pose_age_ms):.1f}")
                self.diag.set("pose_age_ms_window_max", f"{self._pose_age_ms.max():.1f}")
                self.diag.set("pose_age_ms_max", f"{self._pose_age_max_ms:.1f}")
        res = self.core.update_pose(t_pose, np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
        if self._echo_pub is not None:
            self._echo_pub.publish(Header(stamp=m.header.stamp))
        if not res.accepted and res.reason not in ("init", "deferred"):
            self.diag.count(f"pose_{res.reason}")
        if self.n_imu % 400 == 0:
            for k, v in self.core.output(self.core.time_s).counters.items() if self.core.initialised else ():
                self.diag.set(k, v)


def main(argv=None):
    return run_node(EstimationNode, argv)
