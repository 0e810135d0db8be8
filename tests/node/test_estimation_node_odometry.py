"""The estimation node's /odometry as the graph uses it: one message per IMU sample (400 Hz) stamped
with that sample's time, pose in world (ENU), twist in body (FLU), covariances that cover the errors,
against the truth of a simulated flight fed through real topics."""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from safemav.common import quat
from safemav.common import topics as T
from safemav.common.rosnode import QOS_STREAM, stamp_to_s
from safemav.estimation.node import EstimationNode
from safemav.estimation.simdata import make_flight

from nodetest_support import count_core_calls, feed_flight

T0 = 100.0


def test_odometry_rate_stamps_frames_and_covariance_against_truth(ros):
    flight = make_flight(4.0, seed=5)
    est = ros.add(EstimationNode(context=ros.context))
    n_calls = count_core_calls(est)
    feeder = ros.node("sensors")
    imu_pub = feeder.create_publisher(Imu, T.IMU, QOS_STREAM)
    pose_pub = feeder.create_publisher(PoseStamped, T.MOCAP_POSE, QOS_STREAM)
    out: list[Odometry] = []
    probe = ros.node("probe")
    probe.create_subscription(Odometry, T.ODOMETRY, out.append, 2000)
    assert ros.spin_until(lambda: imu_pub.get_subscription_count() >= 1 and pose_pub.get_subscription_count() >= 1
                          and est.count_publishers(T.ODOMETRY) >= 1 and probe.count_publishers(T.ODOMETRY) >= 1, 15)
    ros.spin_for(0.3)
    feed_flight(ros, flight, imu_pub, pose_pub, n_calls, T0)
    ros.spin_until(lambda: len(out) >= 0.9 * len(flight.t_imu), 10)
    ros.spin_for(0.3)

    t = np.array([stamp_to_s(o.header.stamp) for o in out]) - T0
    # initialised within the first poses, then one message per IMU sample: 400 Hz, each at its sample's stamp
    t_init = t[0]
    assert t_init < 0.05, t_init
    assert len(out) == int(np.sum(flight.t_imu >= t_init - 1e-9)), len(out)
    assert np.allclose(np.diff(t), 1.0 / 400.0, atol=1e-6)
    assert np.abs(t[:, None] - flight.t_imu[None, :]).min(axis=1).max() < 1e-6
    assert all(o.header.frame_id == T.WORLD_FRAME and o.child_frame_id == T.BODY_FRAME for o in out)

    k = np.searchsorted(flight.t_imu, t - 1e-9)                  # truth at the same samples (IMU frame = body)
    sel = t >= t_init + 1.0                                       # after the filter settled
    r = np.array([[o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z] for o in out])
    q = np.array([[o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z,
                   o.pose.pose.orientation.w] for o in out])
    v_B = np.array([[o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.linear.z] for o in out])
    w_B = np.array([[o.twist.twist.angular.x, o.twist.twist.angular.y, o.twist.twist.angular.z] for o in out])
    C = np.array([quat.to_matrix(qq) for qq in flight.q_WS[k]])
    v_B_true = np.einsum("kji,kj->ki", C, flight.v_WS[k])        # C' v_W
    e_r = r - flight.r_WS[k]
    rms = lambda a: float(np.sqrt(np.mean(np.sum(a[sel] ** 2, axis=1))))   # noqa: E731
    print(f"position RMSE {rms(e_r) * 1e3:.2f} mm")
    assert rms(e_r) < 0.015, rms(e_r)
    ang = np.array([np.linalg.norm(quat.boxminus(a, b)) for a, b in zip(q[sel], flight.q_WS[k][sel])])
    assert np.sqrt(np.mean(ang ** 2)) < 0.01
    # the twist is in the body frame: it matches the body velocity and not the world one (the flight turns)
    e_body = rms(v_B - v_B_true)
    e_world = rms(v_B - flight.v_WS[k])
    print(f"velocity RMSE body {e_body * 1e3:.1f} mm/s, against the world velocity {e_world * 1e3:.0f} mm/s")
    assert e_body < 0.05 and e_world > 5 * e_body, (e_body, e_world)
    # the rate is the bias-corrected gyro sample: its error is the gyro's white noise (~0.1 rad/s here)
    sigma_w = est.p.imu.gyro_noise_density * np.sqrt(400.0)          # per sample and axis
    assert rms(w_B - flight.w_S[k]) < 3.0 * np.sqrt(3.0) * sigma_w, rms(w_B - flight.w_S[k])
    # covariances: symmetric, positive, and they cover the errors (3 sigma, 95 % of the samples)
    P = np.array([np.reshape(o.pose.covariance, (6, 6)) for o in out])[sel]
    assert np.allclose(P, np.transpose(P, (0, 2, 1)))
    sig = np.sqrt(np.diagonal(P, axis1=1, axis2=2)[:, :3])
    assert (sig > 1e-5).all() and (sig < 0.02).all()
    assert np.mean(np.abs(e_r[sel]) < 3 * sig) > 0.95
    Pt = np.array([np.reshape(o.twist.covariance, (6, 6)) for o in out])[sel]
    sv = np.sqrt(np.diagonal(Pt, axis1=1, axis2=2)[:, :3])
    assert (sv > 0).all() and np.mean(np.abs((v_B - v_B_true)[sel]) < 3 * sv) > 0.95
