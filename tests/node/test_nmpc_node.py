"""The NMPC node over real topics: odometry in, /control/wrench out; ticks on stale odometry are skipped.

Issue 18: a real-time onboard process that falls behind the vehicle works through a queue of old
odometry; a solve on each of its ticks gives a command that is obsolete when it leaves and keeps the
process behind. The node skips a tick whose state is older than ``stale_skip_s`` on its clock, at most
``max_stale_skips`` in a row.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry

from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_STREAM, s_to_stamp
from safemav.common.vehicle import G
from safemav.nmpc.node import NmpcNode


def test_ticks_on_stale_odometry_are_skipped_at_most_max_stale_skips_in_a_row(ros):
    node = ros.add(NmpcNode(overrides={"max_stale_skips": 4, "stale_skip_s": 0.025}, context=ros.context))
    h = ros.node("nmpc_test_helper")
    pub = h.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
    wrenches: list[WrenchStamped] = []
    h.create_subscription(WrenchStamped, T.WRENCH_CMD, wrenches.append, QOS_STREAM)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and h.count_publishers(T.WRENCH_CMD) > 0, 10.0)
    r = np.array([0.0, 0.0, 1.5])
    m = Odometry()
    m.header.frame_id = T.WORLD_FRAME

    def fly(seconds: float, age_s: float) -> tuple[int, int, int]:
        """Odometry at 200 Hz stamped ``age_s`` before now; returns (solved, skipped, wrenches) meanwhile."""
        t0, s0, w0 = node.tick, node.stale_skips, len(wrenches)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = h.get_clock().now().nanoseconds * 1e-9
            fill_odometry(m, s_to_stamp(now - age_s), r, quat.IDENTITY, np.zeros(3), np.zeros(3))
            pub.publish(m)
            t_next = time.monotonic() + 0.005
            while time.monotonic() < t_next:
                ros.executor.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
        ros.spin_for(0.05)
        return node.tick - t0, node.stale_skips - s0, len(wrenches) - w0

    solved, skipped, n_w = fly(1.5, 0.0)                      # fresh state: every tick is solved
    assert solved >= 60 and skipped <= 0.1 * (solved + skipped), (solved, skipped)
    assert wrenches[-1].wrench.force.z == pytest.approx(node.p.vehicle.mass_kg * G, rel=0.1)
    solved, skipped, n_w = fly(1.5, 0.1)                      # 100 ms behind: 4 of every 5 ticks skipped
    due = solved + skipped
    assert due >= 60, (solved, skipped)
    assert skipped / due == pytest.approx(0.8, abs=0.05), (solved, skipped)
    assert n_w == pytest.approx(solved, abs=2), (n_w, solved)  # a skipped tick publishes no command
    solved, skipped, n_w = fly(1.0, 0.0)                      # caught up: solving every tick again
    assert skipped <= 0.1 * (solved + skipped) and solved >= 40, (solved, skipped)
