"""The linear MPC node over real topics: odometry + reference in, attitude setpoint + stats out."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import AttitudeThrust, SolverStats
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_STREAM, s_to_stamp
from safemav.common.vehicle import G
from safemav.mission.core import Reference
from safemav.mission.node import reference_msg
from safemav.mpc.node import MpcNode


class Rig:
    """An MpcNode and a helper node that feeds it odometry (wall-clock stamps) and a reference."""

    def __init__(self, ros, **overrides):
        self.ros = ros
        self.node = ros.add(MpcNode(overrides=overrides, context=ros.context))
        self.h = ros.node("mpc_test_helper")
        self.odom_pub = self.h.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
        self.ref_pub = self.h.create_publisher(MultiDOFJointTrajectory, T.REFERENCE, QOS_STREAM)
        self.sp: list[tuple[float, AttitudeThrust]] = []
        self.stats: list[SolverStats] = []
        self.h.create_subscription(AttitudeThrust, T.ATTITUDE_SETPOINT,
                                   lambda m: self.sp.append((time.monotonic(), m)), QOS_STREAM)
        self.h.create_subscription(SolverStats, T.MPC_STATS, self.stats.append, QOS_STREAM)
        assert ros.spin_until(lambda: self.odom_pub.get_subscription_count() > 0
                              and self.h.count_publishers(T.ATTITUDE_SETPOINT) > 0, 10.0)

    def now(self) -> float:
        return self.h.get_clock().now().nanoseconds * 1e-9

    def odom(self, r, q=quat.IDENTITY, v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> None:
        m = Odometry()
        fill_odometry(m, s_to_stamp(self.now()), np.asarray(r, float), np.asarray(q, float),
                      np.asarray(v, float), np.asarray(w, float))
        m.header.frame_id = T.WORLD_FRAME
        self.odom_pub.publish(m)

    def hover_ref(self, r, yaw=0.0) -> None:
        n = 51
        ref = Reference(self.now(), 0.05, np.tile(np.asarray(r, float), (n, 1)), np.zeros((n, 3)),
                        np.zeros((n, 3)), np.full(n, yaw), np.zeros(n))
        self.ref_pub.publish(reference_msg(ref, s_to_stamp(self.now())))

    def fly(self, seconds: float, r, period: float = 0.005, ref_every: int = 10, **kw) -> None:
        """Odometry at 1/period (wall clock), the hover reference every ref_every samples."""
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            if k % ref_every == 0:
                self.hover_ref(r)
            self.odom(r, **kw)
            k += 1
            t_next = time.monotonic() + period
            while time.monotonic() < t_next:
                self.ros.executor.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))


def test_hover_gives_a_level_attitude_and_weight_thrust_and_survives_nan(ros):
    rig = Rig(ros, rate_hz=20.0, output_rate_hz=100.0)
    m_kg = rig.node.p.vehicle.mass_kg
    r = [0.3, -0.2, 1.5]
    rig.fly(1.5, r)
    assert len(rig.sp) >= 60, f"only {len(rig.sp)} setpoints in 1.5 s at 100 Hz"
    assert 20 <= len(rig.stats) <= 40, f"{len(rig.stats)} solves in 1.5 s at 20 Hz"
    last = rig.sp[-1][1]
    q = np.array([last.q_wb.x, last.q_wb.y, last.q_wb.z, last.q_wb.w])
    roll, pitch, yaw = quat.to_euler(q)
    assert abs(math.degrees(roll)) < 0.5 and abs(math.degrees(pitch)) < 0.5 and abs(math.degrees(yaw)) < 0.5
    assert last.thrust_n == pytest.approx(m_kg * G, rel=0.02)
    assert math.isnan(last.thrust_normalized)       # newtons only: the link converts them (mavlink.thrust)
    assert last.header.frame_id == T.WORLD_FRAME and not last.use_rates
    assert all(s.status == "ok" and not s.fallback for s in rig.stats)
    assert rig.stats[-1].solver == "mpc/aabm"

    # the vehicle 20 cm east of the reference: the MPC tilts towards -x (positive pitch is nose down,
    # thrust forward in FLU/ENU) and keeps the thrust near the weight
    rig.fly(0.5, r)
    n0 = len(rig.sp)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        rig.hover_ref(r)
        rig.odom([r[0] + 0.2, r[1], r[2]])
        ros.spin_for(0.005)
    assert len(rig.sp) > n0
    lean = [quat.to_matrix(np.array([m.q_wb.x, m.q_wb.y, m.q_wb.z, m.q_wb.w]))[:, 2] for _, m in rig.sp[n0:]]
    assert min(z[0] for z in lean) < -0.02           # thrust axis leans to -x
    assert max(abs(z[1]) for z in lean) < 0.01       # and not sideways
    assert all(m.thrust_n == pytest.approx(m_kg * G, rel=0.1) for _, m in rig.sp[n0:])

    # NaN state: rejected and counted, nothing computed from it, the node keeps running
    n_sp, n_solves = len(rig.sp), len(rig.stats)
    for _ in range(20):
        rig.odom([math.nan, 0.0, 1.0])
        ros.spin_for(0.005)
    ros.spin_for(0.05)
    assert rig.node.diag.counters.get("rejected_odometry", 0) >= 20
    # no solve from it (at most one already in flight); what went out meanwhile is the last good command
    # repeated by the 100 Hz output until the state goes stale (how many depends on the machine's speed)
    assert len(rig.stats) - n_solves <= 1
    assert all(np.all(np.isfinite([m.q_wb.w, m.thrust_n])) for _, m in rig.sp[n_sp:])
    rig.fly(0.5, r)
    assert len(rig.sp) - n_sp >= 20                    # back to commanding on good odometry
    q = rig.sp[-1][1].q_wb
    assert np.all(np.isfinite([q.x, q.y, q.z, q.w, rig.sp[-1][1].thrust_n]))


def test_stale_state_stops_commanding_and_bad_reference_is_rejected(ros):
    rig = Rig(ros)
    r = [0.0, 0.0, 1.0]
    rig.fly(0.6, r)
    assert rig.sp
    # a reference with NaN is rejected; the last good one stays in force
    bad = MultiDOFJointTrajectory()
    rig.hover_ref([math.nan, 0.0, 1.0])
    rig.ref_pub.publish(bad)              # no points
    ros.spin_for(0.1)
    assert rig.node.diag.counters.get("rejected_reference", 0) >= 2
    assert np.all(np.isfinite(rig.node.ref[1]))
    # odometry stops: no setpoint after the node has seen it go stale
    rig.fly(0.3, r)
    t_stop = time.monotonic()
    ros.spin_for(0.5)
    late = [t for t, _ in rig.sp if t > t_stop + 0.05]
    assert not late, f"{len(late)} setpoints without a state"
    assert rig.node.diag.counters.get("stale_state_checks", 0) > 0
    # odometry that is old on arrival is stale too
    n = len(rig.sp)
    for _ in range(20):
        m = Odometry()
        fill_odometry(m, s_to_stamp(rig.now() - 1.0), np.array(r), quat.IDENTITY, np.zeros(3), np.zeros(3))
        rig.odom_pub.publish(m)
        ros.spin_for(0.005)
    ros.spin_for(0.05)
    assert len(rig.sp) == n and rig.node.diag.counters.get("stale_odometry", 0) >= 20
