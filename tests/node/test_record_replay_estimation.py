"""Acceptance: replaying a recorded flight into the estimator reproduces its recorded /odometry."""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from safemav.common import topics as T
from safemav.common.rosnode import QOS_STREAM
from safemav.estimation.node import EstimationNode
from safemav.estimation.simdata import make_flight
from safemav.record.node import RecorderNode
from safemav.record.replay import replay
from safemav.record.series import load_series

from nodetest_support import count_core_calls, feed_flight

T0 = 100.0  # stamps start here (a zero stamp means "unset")


def _drop(ros, node):
    ros.executor.remove_node(node)
    ros.nodes.remove(node)
    close = getattr(node, "close", None)
    if close:
        close()
    node.destroy_node()


def test_replayed_flight_reproduces_the_estimator_output(ros, tmp_path):
    flight = make_flight(1.5, seed=3)
    path = tmp_path / "flight.mcap"
    # --- the "flight": sensors -> estimator A, everything recorded
    est = ros.add(EstimationNode(context=ros.context))
    calls = count_core_calls(est)
    rec = ros.add(RecorderNode(overrides={"path": str(path), "topics": f"{T.IMU} {T.MOCAP_POSE} {T.ODOMETRY}",
                                          "discovery_period_s": 0.1}, context=ros.context))
    feeder = ros.node("sensors")
    imu_pub = feeder.create_publisher(Imu, T.IMU, QOS_STREAM)
    pose_pub = feeder.create_publisher(PoseStamped, T.MOCAP_POSE, QOS_STREAM)
    live: list[Odometry] = []
    probe = ros.node("probe")
    probe.create_subscription(Odometry, T.ODOMETRY, live.append, 1000)
    assert ros.spin_until(lambda: imu_pub.get_subscription_count() >= 2 and pose_pub.get_subscription_count() >= 2
                          and {T.IMU, T.MOCAP_POSE, T.ODOMETRY} <= set(rec.subs), 15)
    ros.spin_for(0.3)
    feed_flight(ros, flight, imu_pub, pose_pub, calls, T0)
    n_live = est.n_imu
    assert ros.spin_until(lambda: rec.counts().get(T.ODOMETRY, 0) >= len(live) > 100 and
                          rec.counts().get(T.IMU, 0) == len(flight.t_imu) and
                          rec.counts().get(T.MOCAP_POSE, 0) == len(flight.t_pose), 10)
    _drop(ros, est)
    _drop(ros, feeder)
    rec_files = rec.close()
    assert rec_files == [path] and n_live > 0

    # --- the replay: recorded sensors -> a fresh estimator B (lockstep), outputs compared
    est2 = ros.add(EstimationNode(context=ros.context))
    calls2 = count_core_calls(est2)
    out: list[Odometry] = []
    probe.create_subscription(Odometry, T.ODOMETRY, out.append, 1000)

    def step(topic, log_ns, data):
        key = "imu" if topic == T.IMU else "pose"
        step.n[key] += 1
        assert ros.spin_until(lambda: calls2[key] >= step.n[key], 5)
    step.n = {"imu": 0, "pose": 0}
    res = replay(path, ros.context, topics=[T.IMU, T.MOCAP_POSE], lockstep=True, on_message=step,
                 wait_for=[T.IMU, T.MOCAP_POSE])
    assert res.published == {T.IMU: len(flight.t_imu), T.MOCAP_POSE: len(flight.t_pose)}
    recorded = load_series(path, [T.ODOMETRY])[T.ODOMETRY]
    assert ros.spin_until(lambda: len(out) >= len(recorded["t"]), 10)
    assert len(out) == len(recorded["t"]) and est2.n_imu == n_live
    pos = np.array([[o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z] for o in out])
    q = np.array([[o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z,
                   o.pose.pose.orientation.w] for o in out])
    t = np.array([o.header.stamp.sec + 1e-9 * o.header.stamp.nanosec for o in out])
    np.testing.assert_array_equal(t, recorded["t"])
    np.testing.assert_array_equal(pos, recorded["position"])  # bit-identical: same inputs, same order
    np.testing.assert_array_equal(q, recorded["orientation"])
    # and the estimate is a real one (it tracks the simulated flight)
    k = np.searchsorted(flight.t_imu + T0, t[-1] - 1e-9)
    assert np.linalg.norm(pos[-1] - flight.r_WS[k]) < 0.05
