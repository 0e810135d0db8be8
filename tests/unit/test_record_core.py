"""Pure cores of the recorder: schema builder, bag writer (chunks, splits), recovery, replay timing."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from safemav.record import schema as S
from safemav.record.bag import BagWriter, WriterConfig, recover
from safemav.record.loadgen import make_message
from safemav.record.timing import ReplayOptions, ReplayTiming


def test_schema_contains_every_nested_definition_once():
    text = S.ros2msg_schema("nav_msgs/msg/Odometry")
    blocks = text.split(S.SEPARATOR + "\n")
    names = [b.splitlines()[0] for b in blocks[1:]]
    assert all(n.startswith("MSG: ") for n in names)
    deps = sorted(n[5:] for n in names)
    assert deps == sorted(["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance",
                           "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion",
                           "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist", "geometry_msgs/Vector3"])
    assert blocks[0].lstrip().startswith("#") or "std_msgs/Header header" in blocks[0]
    # custom package, same-package short names, the legacy bare "Header"
    mh = S.ros2msg_schema("safemav_interfaces/MotorHealth")
    assert "MSG: std_msgs/Header" in mh and "MSG: builtin_interfaces/Time" in mh
    traj = S.ros2msg_schema("trajectory_msgs/msg/MultiDOFJointTrajectory")
    assert "MSG: trajectory_msgs/MultiDOFJointTrajectoryPoint" in traj  # referenced without package
    assert "MSG: builtin_interfaces/Duration" in traj


def test_schema_text_decodes_rclpy_bytes_with_an_independent_parser():
    """rosbags parses our text into its own type store and decodes the CDR rclpy produced."""
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg
    for topic, typ in (("/motor_health", "safemav_interfaces/msg/MotorHealth"),
                       ("/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory"),
                       ("/target", "safemav_interfaces/msg/TargetState")):
        store = get_typestore(Stores.EMPTY)
        types = {}
        for k, text in S.dependencies(typ):
            pkg, name = k.split("/")
            types.update(get_types_from_msg(text, f"{pkg}/msg/{name}"))
        store.register(types)
        m = make_message(topic, 17)
        dec = store.deserialize_cdr(serialize_message(m), typ)
        if topic == "/motor_health":
            np.testing.assert_array_equal(dec.health, m.health)
            assert list(dec.failed) == list(m.failed) and dec.false_alarm_count == m.false_alarm_count
        elif topic == "/reference":
            assert len(dec.points) == 3
            assert dec.points[2].transforms[0].translation.x == m.points[2].transforms[0].translation.x
            assert dec.points[2].time_from_start.nanosec == 20_000_000
        else:
            np.testing.assert_array_equal(dec.covariance, m.covariance)


def test_field_parser_handles_constants_arrays_bounds_defaults():
    text = """# comment
uint8 MODE_A = 1   # constant
string NAME="x#y"
int32[] values
float64[3] fixed
string<=8[<=2] names
geometry_msgs/Point p  # nested
Point q
float32 gain 0.5
"""
    assert S.field_types(text) == [("int32", "values"), ("float64", "fixed"), ("string", "names"),
                                   ("geometry_msgs/Point", "p"), ("Point", "q"), ("float32", "gain")]
    assert S.resolve_type("Point", "geometry_msgs") == "geometry_msgs/Point"
    assert S.resolve_type("Header", "nav_msgs") == "std_msgs/Header"
    assert S.resolve_type("float64", "x") is None
    with pytest.raises(S.SchemaError):
        S.ros2msg_schema("no_such_pkg/msg/Nothing")
    with pytest.raises(S.SchemaError):
        S.field_types("lonely_token")


def test_header_stamp_from_raw_cdr():
    m = make_message("/odometry", 250)  # stamp 1000 + 250/400 s
    ns = S.header_stamp_ns(serialize_message(m))
    assert ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == 1000_625_000_000
    assert S.has_header_first("nav_msgs/msg/Odometry") and not S.has_header_first("rosgraph_msgs/msg/Clock")
    assert S.header_stamp_ns(b"\x00\x01\x00") is None
    assert S.header_stamp_ns(b"\x00\x07\x00\x00" + b"\x00" * 8) is None  # unknown encapsulation


def test_qos_yaml_round_trip():
    y = S.qos_profiles_yaml([{"history": 1, "depth": 1, "reliability": 1, "durability": 1}])
    assert S.parse_qos_profiles(y) == [{"history": 1, "depth": 1, "reliability": 1, "durability": 1,
                                        "liveliness": 1}]


def _writer(path, **cfg) -> BagWriter:
    w = BagWriter(path, WriterConfig(**cfg))
    for topic in ("/odometry", "/motor_health"):
        typ = {"/odometry": "nav_msgs/msg/Odometry", "/motor_health": "safemav_interfaces/msg/MotorHealth"}[topic]
        w.add_topic(topic, typ, S.ros2msg_schema(typ))
    return w


def _write(w, n, t0_ns=10**9, dt_ns=2_500_000):
    order = []
    for k in range(n):
        for topic in ("/odometry", "/motor_health"):
            w.write(topic, serialize_message(make_message(topic, k)), t0_ns + k * dt_ns)
            order.append((topic, k))
    return order


def _decoded(msgs):
    """(topic, message) of read records; compared decoded because CDR padding bytes are arbitrary."""
    cls = {"/odometry": type(make_message("/odometry", 0)), "/motor_health": type(make_message("/motor_health", 0))}
    return [(t, deserialize_message(d, cls[t])) for t, _, d in msgs]


def _expected(order):
    return [(t, deserialize_message(serialize_message(make_message(t, k)), type(make_message(t, k))))
            for t, k in order]


def _read(path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_split_by_size_and_duration_keeps_every_message(tmp_path):
    w = _writer(tmp_path / "s.mcap", chunk_size_bytes=4096, split_bytes=20_000)
    order = _write(w, 400)
    files = w.close()
    assert len(files) > 2 and files[0].name == "s.mcap" and files[1].name == "s_1.mcap"
    msgs = [m for f in files for m in _read(f)]
    assert _decoded(msgs) == _expected(order)
    w = _writer(tmp_path / "d", split_duration_s=0.25, compression="lz4")
    order = _write(w, 400)  # 1 s of data
    files = w.close()
    assert [f.name for f in files] == [f"d_{i}.mcap" for i in range(4)]
    for f in files:
        ts = [t for _, t, _ in _read(f)]
        assert ts[-1] - ts[0] < 0.25e9
    # the directory is a rosbag2 bag (metadata.yaml): rosbags reads all splits as one bag
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / "d"]) as r:
        assert r.message_count == 800
        got = [(c.topic, r.deserialize(raw, c.msgtype)) for c, _, raw in r.messages()]
    assert [t for t, _ in got] == [t for t, _ in order]
    assert [m.pose.pose.position.x for t, m in got if t == "/odometry"] == \
        [make_message("/odometry", k).pose.pose.position.x for k in range(400)]


def test_chunk_is_written_when_it_gets_old(tmp_path):
    w = _writer(tmp_path / "age.mcap", chunk_size_bytes=10**6, chunk_max_age_s=0.5)
    _write(w, 10)
    size = w.path.stat().st_size
    assert not w.tick(10**9 + int(0.4e9)) and w.path.stat().st_size == size
    assert w.tick(10**9 + int(0.5e9)) and w.path.stat().st_size > size
    assert not w.tick(10**9 + int(5e9))  # nothing open
    w.close()


def test_recover_keeps_every_complete_chunk_at_any_cut(tmp_path):
    w = _writer(tmp_path / "full.mcap", chunk_size_bytes=4096)
    order = _write(w, 300)
    (path,) = w.close()
    data = path.read_bytes()
    res = recover(path, tmp_path / "whole.mcap")
    assert res.complete and res.messages == len(order) and res.error == ""
    last = -1
    for cut in np.linspace(200, len(data) - 1, 15).astype(int):
        src = tmp_path / "cut.mcap"
        src.write_bytes(data[:cut])
        res = recover(src, tmp_path / "cut_rec.mcap")
        assert res.complete or res.error  # (a cut inside the summary still has every chunk)
        got = _read(res.output)
        assert len(got) == res.messages >= last  # more bytes never recover fewer messages
        last = res.messages
        assert _decoded(got) == _expected(order[:len(got)])
        if not res.complete and res.bytes_read < cut:
            # cut again exactly at the last whole record: nothing is unreadable, yet the file is
            # still incomplete and must say so
            src.write_bytes(data[:res.bytes_read])
            again = recover(src, tmp_path / "cut_rec2.mcap")
            assert not again.complete and "no footer" in again.error and again.messages == res.messages
    assert last > 0.9 * len(order)
    # corrupt bytes in the middle: everything before the bad chunk survives
    bad = bytearray(data)
    bad[len(data) // 2:len(data) // 2 + 64] = b"\xff" * 64
    src = tmp_path / "bad.mcap"
    src.write_bytes(bytes(bad))
    res = recover(src, tmp_path / "bad_rec.mcap")
    assert 0 < res.messages < len(order) and not res.complete
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    res = recover(tmp_path / "junk.mcap", tmp_path / "junk_rec.mcap")
    assert res.messages == 0 and "magic" in res.error


def test_replay_timing_window_rate_loop_and_clock():
    t0 = 5 * 10**9
    tm = ReplayTiming(ReplayOptions(rate=2.0, start_offset_s=1.0, duration_s=2.0), t0, t0 + 10 * 10**9)
    assert tm.start_ns == t0 + 10**9 and tm.end_ns == t0 + 3 * 10**9
    assert not tm.accept(t0) and tm.accept(t0 + 2 * 10**9) and not tm.accept(t0 + 4 * 10**9)
    assert tm.wall_offset_s(t0 + 2 * 10**9) == pytest.approx(0.5)  # 1 s of bag at rate 2
    assert tm.passes == 1
    loop = ReplayTiming(ReplayOptions(loop=True, loops=3, clock_period_s=0.1), 0, 10**9)
    assert loop.passes == 3 and loop.period_ns == 1_100_000_000
    assert loop.replay_ns(10**9, 0) < loop.replay_ns(0, 1)  # replay time keeps increasing across loops
    assert ReplayTiming(ReplayOptions(loop=True), 0, 1).passes is None
    clk = ReplayTiming(ReplayOptions(clock_period_s=0.1), 0, 10**9)
    assert clk.clock_ticks(0) == [0]
    assert clk.clock_ticks(350_000_000) == [100_000_000, 200_000_000, 300_000_000, 350_000_000]
    assert clk.clock_ticks(350_000_000) == []  # same time: no duplicate
    assert clk.clock_ticks(360_000_000) == [360_000_000]
    assert ReplayTiming(ReplayOptions(clock=False), 0, 1).clock_ticks(0) == []
    assert ReplayTiming(ReplayOptions(lockstep=True), 0, 10**9).wall_offset_s(10**9) == 0.0


def test_recover_and_info_cli(tmp_path, capsys):
    import json

    from safemav.record.cli import main
    w = _writer(tmp_path / "c.mcap", chunk_size_bytes=4096)
    _write(w, 200)
    (path,) = w.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["info", str(cut)]) == 2  # no summary: says to recover
    assert "recover" in capsys.readouterr().err
    assert main(["recover", str(cut), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert 0 < res["messages"] < 400 and not res["complete"] and res["bytes_lost"] > 0
    assert main(["info", str(tmp_path / "cut.recovered.mcap"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["messages"] == res["messages"]


def test_readable_is_the_file_itself_or_its_recovered_copy(tmp_path):
    """A killed recorder leaves a file without its footer: readers get its recovered copy, made once."""
    from safemav.record.bag import is_complete, readable
    w = _writer(tmp_path / "k.mcap", chunk_size_bytes=4096)
    order = _write(w, 300)
    (path,) = w.close()
    assert is_complete(path) and readable(path) == path
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 3 // 4])
    assert not is_complete(cut)
    rec = readable(cut)
    assert rec == tmp_path / "killed.recovered.mcap" and is_complete(rec)
    got = _read(rec)
    assert 0.5 * len(order) < len(got) < len(order)
    assert _decoded(got) == _expected(order[:len(got)])
    t0 = rec.stat().st_mtime_ns
    assert readable(cut) == rec and rec.stat().st_mtime_ns == t0        # reused, not rebuilt
