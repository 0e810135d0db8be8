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


# ---------------------------------------------------------------- a flight with known errors
T0, DT, N_TICKS = 10.0, 0.01, 300           # 3 s of 10 ms ticks, stamps 10.00 .. 12.99 s
REF_FROM, REF_EVERY = 10, 2                 # the reference starts at tick 10 and comes every 2nd tick
X_OFFSET, YAW_OFFSET_DEG = 0.03, 2.0        # truth = held reference + 3 cm in x, yaw + 2 deg
SPIKE_TICK, SPIKE_Z = 200, 0.10             # one sample 10 cm off in z as well (t = 12.00 s)
FAILED_MOTOR, DROP_TICK, DECLARED_TICK = 3, 100, 125   # L(h) of motor 3 drops at 11.00 s, declared 11.25 s
HEALTHY = [1.02, 1.01, 1.02, 1.00, 0.99, 1.03]
REVERSED_MOTOR, REV_FROM, REV_TO = 5, 150, 200          # motor 5 reversed for ticks 150..199
SLOW_TICKS, FALLBACK_TICKS = (50, 150, 250), (150, 250)  # NMPC ticks over the deadline / on the fallback
STATES = [(0, "Idle"), (50, "Idle"), (50, "TakeOff"), (100, "TakeOff"), (130, "Hover"), (150, "Hover"),
          (200, "Hover"), (240, "Land"), (250, "Land")]   # 2 Hz + on change: (tick, state)


def _ref_pose(k):
    """Reference of tick k: a circle, yaw through +-180 deg (at tick 125) so that wrapping matters."""
    t = T0 + k * DT
    return np.array([math.cos(t), math.sin(t), 1.0 + 0.1 * (t - T0)]), math.pi - 0.5 + 0.4 * (t - T0)


def _write(w, topic, msg, k, log_delay_ns):
    ns = int(round((T0 + k * DT) * 1e9))
    _stamp(msg, T0 + k * DT)
    w.write(topic, serialize_message(msg), ns + log_delay_ns, ns)


def _known_flight(path, topics=None):
    """/ground_truth/odometry against a held /reference with the errors above, motor health with
    one failure, motor commands with one reversed interval, NMPC stats, mission states."""
    from safemav_interfaces.msg import MissionState, MotorCommands, MotorHealth, SolverStats
    types = {"/ground_truth/odometry": "nav_msgs/msg/Odometry",
             "/reference": "trajectory_msgs/msg/MultiDOFJointTrajectory",
             "/nmpc/predicted_path": "nav_msgs/msg/Path",
             "/motor_health": "safemav_interfaces/msg/MotorHealth",
             "/motor_commands": "safemav_interfaces/msg/MotorCommands",
             "/nmpc/stats": "safemav_interfaces/msg/SolverStats",
             "/mission/state": "safemav_interfaces/msg/MissionState",
             "/battery": "sensor_msgs/msg/BatteryState"}
    topics = list(types) if topics is None else topics
    w = BagWriter(path)
    for t in topics:
        w.add_topic(t, types[t], S.ros2msg_schema(types[t]))
    held = None
    for k in range(N_TICKS):
        t = T0 + k * DT
        if k >= REF_FROM and (k - REF_FROM) % REF_EVERY == 0:
            held = _ref_pose(k)
            if "/reference" in topics:
                r = MultiDOFJointTrajectory()
                pt = MultiDOFJointTrajectoryPoint()
                tr = Transform()
                tr.translation.x, tr.translation.y, tr.translation.z = held[0]
                tr.rotation.z, tr.rotation.w = math.sin(held[1] / 2), math.cos(held[1] / 2)
                pt.transforms, pt.velocities = [tr], [Twist()]
                r.points = [pt]
                _write(w, "/reference", r, k, 0)
        if "/ground_truth/odometry" in topics:
            # before the first reference the truth flies anywhere (those samples are not compared)
            p, yaw = held if held is not None else (np.array([5.0, 5.0, 0.0]), 0.0)
            p = p + [X_OFFSET, 0.0, SPIKE_Z if k == SPIKE_TICK else 0.0]
            o = Odometry()
            o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z = p
            q = quat.from_euler(0.05, -0.03, yaw + math.radians(YAW_OFFSET_DEG))  # roll/pitch do not count
            (o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z,
             o.pose.pose.orientation.w) = q
            _write(w, "/ground_truth/odometry", o, k, 1_000_000)
        if "/nmpc/predicted_path" in topics and k % 10 == 0 and held is not None:
            pa = Path()
            for j in range(10):
                ps = PoseStamped()
                _stamp(ps, t + 0.1 * j)
                ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = _ref_pose(k + 10 * j)[0]
                pa.poses.append(ps)
            _write(w, "/nmpc/predicted_path", pa, k, 2_000_000)
        if "/motor_health" in topics:
            h = MotorHealth()
            h.health = [0.2 if (i + 1 == FAILED_MOTOR and k >= DROP_TICK) else HEALTHY[i] for i in range(6)]
            h.health_lower = [v - 0.05 for v in h.health]
            h.health_upper = [v + 0.05 for v in h.health]
            h.failed = [i + 1 == FAILED_MOTOR and k >= DECLARED_TICK for i in range(6)]
            h.thrust_est_n = [4.5] * 6
            _write(w, "/motor_health", h, k, 3_000_000)
        if "/motor_commands" in topics:
            c = MotorCommands()
            rev = [i + 1 == REVERSED_MOTOR and REV_FROM <= k < REV_TO for i in range(6)]
            c.thrust_n = [-1.0 if r else 4.5 + 0.2 * math.sin(t + i) for i, r in enumerate(rev)]
            c.reversed = rev
            _write(w, "/motor_commands", c, k, 4_000_000)
        if "/nmpc/stats" in topics:
            st = SolverStats(solver="nmpc/rti-hpipm", deadline_ms=10.0, tick=k, status="ok")
            st.solve_time_ms = 12.0 if k in SLOW_TICKS else 4.0
            st.deadline_missed = k in SLOW_TICKS
            st.fallback = k in FALLBACK_TICKS
            _write(w, "/nmpc/stats", st, k, 5_000_000)
    if "/mission/state" in topics:
        for k, state in STATES:
            _write(w, "/mission/state", MissionState(mission="square", state=state), k, 6_000_000)
    if "/battery" in topics:
        from sensor_msgs.msg import BatteryState
        for k in range(0, N_TICKS, 50):  # 2 Hz
            _write(w, "/battery", BatteryState(voltage=16.0 - 0.001 * k), k, 7_000_000)
    return w.close()[0]


def _expected_tracking():
    ticks = np.arange(REF_FROM, N_TICKS)      # truth samples with a reference at or before them
    n = len(ticks)
    e_z = np.where(ticks == SPIKE_TICK, SPIKE_Z, 0.0)
    e_norm = np.hypot(X_OFFSET, e_z)
    return {"samples": n, "rmse_m": [X_OFFSET, 0.0, SPIKE_Z / math.sqrt(n)],
            "rmse_norm_m": math.sqrt(X_OFFSET ** 2 + SPIKE_Z ** 2 / n),
            "max_norm_m": math.hypot(X_OFFSET, SPIKE_Z), "mean_norm_m": float(np.mean(e_norm)),
            "rmse_yaw_deg": YAW_OFFSET_DEG, "max_yaw_deg": YAW_OFFSET_DEG}


def _shaded_interval(png, color="tab:purple", alpha=0.15):
    """Where motor_commands.png is shaded (a reversed interval): the panel ((row, column) of the
    3 x 2 grid) and the start and end of the shading as fractions of that panel's time axis, which
    the thrust line spans from the first sample to the last.  None when nothing is shaded."""
    import matplotlib.colors as mc
    import matplotlib.image as mi
    img = mi.imread(png)[:, :, :3]
    shade = 1.0 - alpha * (1.0 - np.array(mc.to_rgb(color)))       # the colour at 15 % over white
    band = np.all(np.abs(img - shade) < 2.5 / 255, axis=2)
    per_col = band.sum(axis=0)
    if per_col.max() < 50:
        return None
    cols = np.flatnonzero(per_col > 0.5 * per_col.max())            # full-height shading, not the legend key
    rows = np.flatnonzero(band[:, cols].any(axis=1))
    h, w = band.shape
    panel = (int(3 * (rows.min() + rows.max()) / 2 // h), int(2 * (cols.min() + cols.max()) / 2 // w))
    half = slice(0, w // 2) if panel[1] == 0 else slice(w // 2, w)
    orange = np.all(np.abs(img[rows.min():rows.max() + 1, half] - mc.to_rgb("tab:orange")) < 0.1, axis=2)
    line = np.flatnonzero(orange.any(axis=0)) + half.start
    x0, x1 = line.min(), line.max()
    return panel, (cols.min() - x0) / (x1 - x0), (cols.max() - x0) / (x1 - x0)


def test_report_metrics_of_a_flight_with_known_errors(tmp_path):
    f = _known_flight(tmp_path / "known.mcap")
    m = report(f, tmp_path / "rep")
    assert m == json.loads((tmp_path / "rep" / "metrics.json").read_text())
    # tracking: /ground_truth/odometry (no /odometry) against the held /reference
    tr, ex = m["tracking"], _expected_tracking()
    assert tr["state_topic"] == "/ground_truth/odometry" and tr["samples"] == ex["samples"] == 290
    np.testing.assert_allclose(tr["rmse_m"], ex["rmse_m"], rtol=0, atol=1e-9)
    for key in ("rmse_norm_m", "max_norm_m", "mean_norm_m"):
        assert tr[key] == pytest.approx(ex[key], abs=1e-9), key
    assert tr["rmse_yaw_deg"] == pytest.approx(YAW_OFFSET_DEG, abs=1e-6)  # not 358 across +-180 deg
    assert tr["max_yaw_deg"] == pytest.approx(YAW_OFFSET_DEG, abs=1e-6)
    # fault detection: when the failure was declared, on which motor; the lowest L(h) per motor
    declared = m["motor_health"]["failures_declared_at_s"]
    assert declared == {f"motor_{FAILED_MOTOR}": pytest.approx(T0 + DECLARED_TICK * DT, abs=1e-9)}
    expected_min = list(HEALTHY)
    expected_min[FAILED_MOTOR - 1] = 0.2
    np.testing.assert_allclose(m["motor_health"]["min_health"], expected_min, atol=1e-12)
    # solver timing
    nm = m["/nmpc/stats"]
    assert (nm["ticks"], nm["deadline_missed"], nm["fallbacks"]) == (N_TICKS, len(SLOW_TICKS), len(FALLBACK_TICKS))
    n_slow = len(SLOW_TICKS)
    assert nm["solve_time_ms"] == pytest.approx({"median": 4.0, "max": 12.0,
                                                 "mean": (4.0 * (N_TICKS - n_slow) + 12.0 * n_slow) / N_TICKS,
                                                 "p99": 4.0 + 0.01 * 8.0}, abs=1e-9)  # 99 % of 299 = 296.01
    assert "/mpc/stats" not in m and "/allocation/stats" not in m
    # mission: the sequence of states, repeats (2 Hz re-publication) collapsed
    assert m["mission_states"] == ["Idle", "TakeOff", "Hover", "Land"]
    # topic counts and rates (receive times), whole duration
    tp = m["topics"]
    assert tp["/ground_truth/odometry"] == {"messages": N_TICKS, "rate_hz": pytest.approx(100.0, rel=1e-6)}
    assert tp["/reference"] == {"messages": 145, "rate_hz": pytest.approx(50.0, rel=1e-6)}
    assert tp["/mission/state"]["messages"] == len(STATES)
    assert "/battery" not in tp  # not a topic of the report
    # receive times: the first truth sample (+1 ms) to the last NMPC stats (+5 ms)
    assert m["duration_s"] == pytest.approx((N_TICKS - 1) * DT + 0.004, abs=1e-6)
    assert m["stamp_outliers"] == {} and m["skipped_figures"] == {}
    assert m["source"] == str(f)
    # every figure written, and they are real images of the size the report draws
    import matplotlib.image as mi
    names = {p.rsplit("/", 1)[-1]: p for p in m["figures"]}
    assert set(names) == {"position.png", "attitude.png", "motor_health.png", "motor_commands.png",
                          "tracking_error.png"}
    sizes = {"position.png": (840, 960), "attitude.png": (840, 960), "motor_health.png": (840, 1080),
             "motor_commands.png": (840, 1080), "tracking_error.png": (480, 1080)}
    for n, p in names.items():
        assert mi.imread(p).shape[:2] == sizes[n], n
    # the reversed interval is shaded in motor 5's panel (row 2, column 2) over ticks 150..199
    shaded = _shaded_interval(names["motor_commands.png"])
    assert shaded is not None, "no reversed interval shaded in motor_commands.png"
    panel, start, end = shaded
    assert panel == (1, 1)
    span = (N_TICKS - 1) * DT
    assert start == pytest.approx(REV_FROM * DT / span, abs=0.01)
    assert end == pytest.approx((REV_TO - 1) * DT / span, abs=0.01)


def test_report_writes_figures_and_skips_absent_topics(tmp_path):
    f = _flight(tmp_path / "f.mcap")
    m = report(f, tmp_path / "rep")
    names = sorted(p.rsplit("/", 1)[-1] for p in m["figures"])
    assert names == ["attitude.png", "motor_commands.png", "motor_health.png", "position.png", "tracking_error.png"]
    assert all((tmp_path / "rep" / n).stat().st_size > 10_000 for n in names)
    assert json.loads((tmp_path / "rep" / "metrics.json").read_text())["tracking"]["samples"] == 100
    # the known flight without motor topics: those figures are skipped, with the reason
    f2 = _known_flight(tmp_path / "g.mcap", ["/ground_truth/odometry", "/reference"])
    m2 = report(f2, tmp_path / "rep2")
    assert m2["skipped_figures"] == {"motor_health": "no /motor_health", "motor_commands": "no /motor_commands"}
    assert sorted(p.rsplit("/", 1)[-1] for p in m2["figures"]) == ["attitude.png", "position.png",
                                                                 "tracking_error.png"]
    assert not (tmp_path / "rep2" / "motor_health.png").exists()
    assert not (tmp_path / "rep2" / "motor_commands.png").exists()
    assert "motor_health" not in m2 and m2["tracking"]["samples"] == _expected_tracking()["samples"]
    # no reference: position and attitude of the truth alone, no tracking error, no tracking metrics
    f3 = _known_flight(tmp_path / "h.mcap", ["/ground_truth/odometry", "/motor_health"])
    m3 = report(f3, tmp_path / "rep3")
    assert m3["skipped_figures"] == {"motor_commands": "no /motor_commands",
                                     "tracking_error": "needs /reference and /odometry (or /ground_truth/odometry)"}
    assert "tracking" not in m3 and "motor_health" in m3
    # nothing the report reads (a battery-only recording): every figure skipped with its reason
    f4 = _known_flight(tmp_path / "i.mcap", ["/battery"])
    m4 = report(f4, tmp_path / "rep4")
    assert m4["figures"] == [] and m4["skipped_figures"] == {
        "position": "no /odometry or /ground_truth/odometry", "attitude": "no /odometry or /ground_truth/odometry",
        "motor_health": "no /motor_health", "motor_commands": "no /motor_commands",
        "tracking_error": "needs /reference and /odometry (or /ground_truth/odometry)"}
    assert m4["topics"] == {} and not set(m4) & {"tracking", "motor_health", "mission_states", "duration_s"}
    assert sorted(p.name for p in (tmp_path / "rep4").iterdir()) == ["metrics.json"]


def test_report_cli_names_the_metrics_file(tmp_path, capsys):
    from safemav.record.report import main
    f = _known_flight(tmp_path / "bat.mcap", ["/battery"])  # no figure at all, default output directory
    assert main([str(f)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == f"metrics: {tmp_path / 'bat_report' / 'metrics.json'}"
    assert (tmp_path / "bat_report" / "metrics.json").is_file()
    assert sum(line.startswith("skipped ") for line in out) == 5
    f = _known_flight(tmp_path / "k.mcap", ["/ground_truth/odometry", "/reference"])
    assert main([str(f), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == f"metrics: {tmp_path / 'r' / 'metrics.json'}"
    rmse = math.sqrt(X_OFFSET ** 2 + SPIKE_Z ** 2 / 290)
    assert (f"tracking (/ground_truth/odometry): RMSE {rmse:.3f} m, max {math.hypot(X_OFFSET, SPIKE_Z):.3f} m, "
            f"yaw RMSE {YAW_OFFSET_DEG:.2f} deg") in out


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
