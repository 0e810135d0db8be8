"""load_series and the flight report on a synthetic flight written with the bag core."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Transform, Twist
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from safemav.common import quat
from safemav.record import schema as S
from safemav.record.bag import BagWriter
from safemav.record.loadgen import make_message
from safemav.record.report import euler_zyx, hold_previous, metrics, report
from safemav.record.series import load_series

OFFSET = np.array([0.1, -0.2, 0.05])  # the vehicle flies this far from the reference


def _stamp(m, t):
    m.header.stamp.sec = int(t)
    m.header.stamp.nanosec = int(round((t - int(t)) * 1e9))


def _flight(path, with_health=True):
    w = BagWriter(path)
    types = {"/odometry": "nav_msgs/msg/Odometry", "/reference": "trajectory_msgs/msg/MultiDOFJointTrajectory",
             "/nmpc/predicted_path": "nav_msgs/msg/Path"}
    if with_health:
        types.update({"/motor_health": "safemav_interfaces/msg/MotorHealth",
                      "/motor_commands": "safemav_interfaces/msg/MotorCommands"})
    for t, ty in types.items():
        w.add_topic(t, ty, S.ros2msg_schema(ty))
    for k in range(400):  # 2 s at 200 Hz
        t = 10.0 + k * 0.005
        ns = int(round(t * 1e9))
        ref_p = np.array([math.cos(t), math.sin(t), 1.0])
        yaw = 0.3 * t
        if k % 4 == 0:
            r = MultiDOFJointTrajectory()
            _stamp(r, t)
            pt = MultiDOFJointTrajectoryPoint()
            tr = Transform()
            tr.translation.x, tr.translation.y, tr.translation.z = ref_p
            tr.rotation.z, tr.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            pt.transforms, pt.velocities = [tr], [Twist()]
            r.points = [pt]
            w.write("/reference", serialize_message(r), ns, ns)
            # the odometry sample at the same instant: reference + constant offset, yaw + 5 deg
            o = Odometry()
            _stamp(o, t)
            o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z = ref_p + OFFSET
            q = quat.from_yaw(yaw + math.radians(5.0))
            (o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z,
             o.pose.pose.orientation.w) = q
            w.write("/odometry", serialize_message(o), ns + 1, ns)
        if k % 20 == 0:
            p = Path()
            _stamp(p, t)
            for j in range(10):
                ps = PoseStamped()
                _stamp(ps, t + 0.1 * j)
                ps.pose.position.x = math.cos(t + 0.1 * j)
                p.poses.append(ps)
            w.write("/nmpc/predicted_path", serialize_message(p), ns + 2, ns)
        if with_health and k % 2 == 0:
            w.write("/motor_health", serialize_message(make_message("/motor_health", k)), ns + 3, ns)
            w.write("/motor_commands", serialize_message(make_message("/motor_commands", k)), ns + 4, ns)
    return w.close()[0]


def test_load_series_arrays(tmp_path):
    f = _flight(tmp_path / "f.mcap")
    s = load_series(f, ["/odometry", "/reference", "/nmpc/predicted_path", "/motor_health", "/absent"])
    assert set(s) == {"/odometry", "/reference", "/nmpc/predicted_path", "/motor_health"}
    od, ref = s["/odometry"], s["/reference"]
    assert od["position"].shape == (100, 3) and od["orientation"].shape == (100, 4)
    np.testing.assert_allclose(od["t"], 10.0 + 0.02 * np.arange(100), atol=1e-9)
    np.testing.assert_allclose(od["position"] - ref["position"], np.tile(OFFSET, (100, 1)), atol=1e-12)
    assert s["/nmpc/predicted_path"]["paths"][0].shape == (10, 3)
    mh = s["/motor_health"]
    assert mh["health"].shape == (200, 6) and mh["failed"].dtype == bool
    np.testing.assert_allclose(mh["health"][5], make_message("/motor_health", 10).health)


def test_tracking_metrics_match_the_constructed_errors(tmp_path):
    f = _flight(tmp_path / "f.mcap")
    m = metrics(load_series(f))
    tr = m["tracking"]
    np.testing.assert_allclose(tr["rmse_m"], np.abs(OFFSET), atol=1e-9)
    assert tr["rmse_norm_m"] == pytest.approx(np.linalg.norm(OFFSET), abs=1e-9)
    assert tr["rmse_yaw_deg"] == pytest.approx(5.0, abs=1e-6)
    assert m["topics"]["/odometry"]["messages"] == 100
    assert m["topics"]["/odometry"]["rate_hz"] == pytest.approx(50.0, rel=1e-6)


def test_report_writes_figures_and_skips_absent_topics(tmp_path):
    f = _flight(tmp_path / "f.mcap")
    m = report(f, tmp_path / "rep")
    names = sorted(p.rsplit("/", 1)[-1] for p in m["figures"])
    assert names == ["attitude.png", "motor_commands.png", "motor_health.png", "position.png", "tracking_error.png"]
    assert all((tmp_path / "rep" / n).stat().st_size > 10_000 for n in names)
    assert json.loads((tmp_path / "rep" / "metrics.json").read_text())["tracking"]["samples"] == 100
    f2 = _flight(tmp_path / "g.mcap", with_health=False)
    m2 = report(f2, tmp_path / "rep2")
    assert set(m2["skipped_figures"]) == {"motor_health", "motor_commands"}
    assert not (tmp_path / "rep2" / "motor_health.png").exists()


def test_helpers():
    q = np.array([quat.from_euler(0.1, -0.2, 2.5), quat.from_euler(-0.3, 0.4, -1.0)])
    np.testing.assert_allclose(euler_zyx(q), [quat.to_euler(x) for x in q], atol=1e-12)
    v, ok = hold_previous(np.array([1.0, 2.0]), np.array([10.0, 20.0]), np.array([0.5, 1.0, 1.5, 3.0]))
    assert ok.tolist() == [False, True, True, True] and v[1:].tolist() == [10.0, 10.0, 20.0]


def test_foreign_clock_stamps_are_left_out():
    from safemav.record.report import clean_stamps, robust_limits
    t_log = np.arange(10) * 0.1
    t = t_log + 5.0  # stamps on sim time 5 s ahead of the receive clock: a consistent offset is fine
    t[3] = 1.797e9   # one wall-clock stamp
    tc, bad = clean_stamps(t, t_log)
    assert bad.tolist() == [i == 3 for i in range(10)]
    assert tc[3] == pytest.approx(5.3) and tc[4] == t[4]
    lo, hi = robust_limits(np.r_[np.zeros(999), 1e17], q=0.5)
    assert hi < 1.0  # one diverged sample does not set the axis


def test_report_drops_foreign_stamps_and_sorts(tmp_path):
    w = BagWriter(tmp_path / "x.mcap")
    w.add_topic("/odometry", "nav_msgs/msg/Odometry", S.ros2msg_schema("nav_msgs/msg/Odometry"))
    w.add_topic("/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory",
                S.ros2msg_schema("trajectory_msgs/msg/MultiDOFJointTrajectory"))
    r = MultiDOFJointTrajectory()
    _stamp(r, 1.0)
    pt = MultiDOFJointTrajectoryPoint()
    tr = Transform()
    tr.rotation.w = 1.0
    pt.transforms = [tr]
    r.points = [pt]
    w.write("/reference", serialize_message(r), 10**9)
    for k, (ts, x) in enumerate([(2.0, 0.1), (1.8e9, 1e17), (1.5, 0.1), (3.0, 0.1)]):
        o = Odometry()
        _stamp(o, ts)
        o.pose.pose.position.x = x
        o.pose.pose.orientation.w = 1.0
        w.write("/odometry", serialize_message(o), 2 * 10**9 + k * 10**8)
    (f,) = w.close()
    m = report(f, tmp_path / "r")
    assert m["stamp_outliers"] == {"/odometry": 1}
    assert m["tracking"]["samples"] == 3 and m["tracking"]["max_norm_m"] == pytest.approx(0.1)


def test_load_series_reads_a_split_bag_directory(tmp_path):
    from safemav.record.bag import WriterConfig
    w = BagWriter(tmp_path / "bag", WriterConfig(split_bytes=20_000, chunk_size_bytes=4096))
    w.add_topic("/odometry", "nav_msgs/msg/Odometry", S.ros2msg_schema("nav_msgs/msg/Odometry"))
    for k in range(300):
        w.write("/odometry", serialize_message(make_message("/odometry", k)), 10**9 + k * 10**7)
    files = w.close()
    assert len(files) >= 2
    s = load_series(tmp_path / "bag", ["/odometry"])["/odometry"]
    np.testing.assert_allclose(s["position"][:, 0], [make_message("/odometry", k).pose.pose.position.x
                                                     for k in range(300)])
    assert np.all(np.diff(s["t_log"]) > 0)
