"""Recorder node in-process: what independent readers get back is what was published; replay."""
from __future__ import annotations


from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.record import loadgen
from safemav.record.node import RecorderNode, message_class
from safemav.record.replay import replay

from nodetest_support import same_message

N_PER_TOPIC = 25


def _wire(m):
    return deserialize_message(serialize_message(m), type(m))


def _from_loadgen(topic: str, dec) -> bool:
    """The recorder records its own /diagnostics too: only the published ones are compared."""
    return topic != "/diagnostics" or all(s.hardware_id == loadgen.DIAG_HARDWARE_ID for s in dec.status)


def _record_graph(ros, path, late_topic="/late/odometry"):
    """Record N_PER_TOPIC messages of every graph topic, a latched topic published before the
    recorder started and a topic that appears while recording.  Returns {topic: [messages]}."""
    pub_node = ros.node("publisher")
    from std_msgs.msg import String
    latched = pub_node.create_publisher(String, "/latched/info", QOS_LATCHED)
    latched.publish(String(data="published before the recorder existed"))
    rec = ros.add(RecorderNode(overrides={"path": str(path), "discovery_period_s": 0.1,
                                          "chunk_size_bytes": 8192}, context=ros.context))
    pubs = {t: pub_node.create_publisher(message_class(ty), t, QOS_STREAM) for t, (ty, _) in loadgen.GRAPH.items()}
    assert ros.spin_until(lambda: all(t in rec.subs for t in pubs) and "/latched/info" in rec.subs
                          and all(p.get_subscription_count() for p in pubs.values()), 15)
    sent: dict[str, list] = {"/latched/info": [String(data="published before the recorder existed")]}
    for k in range(N_PER_TOPIC):
        for t, p in pubs.items():
            m = loadgen.make_message(t, k)
            p.publish(m)
            sent.setdefault(t, []).append(_wire(m))
        ros.spin_for(0.002)
    # a topic that appears while recording is picked up by the periodic discovery
    from nav_msgs.msg import Odometry
    late = pub_node.create_publisher(Odometry, late_topic, QOS_STREAM)
    assert ros.spin_until(lambda: late_topic in rec.subs and late.get_subscription_count() > 0, 10)
    for k in range(5):
        m = loadgen.make_message("/odometry", 1000 + k)
        late.publish(m)
        sent.setdefault(late_topic, []).append(_wire(m))
    assert ros.spin_until(lambda: all(rec.counts().get(t, 0) >= len(v) for t, v in sent.items()), 10)
    files = rec.close()
    assert len(files) == 1
    return sent, files[0]


def test_recording_read_back_with_rosbags_and_mcap(ros, tmp_path):
    sent, path = _record_graph(ros, tmp_path / "flight.mcap")
    # independent reader 1: rosbags (its own CDR decoder and .msg parser, from our schema text)
    from rosbags.highlevel import AnyReader
    got: dict[str, list] = {}
    with AnyReader([path]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        for c, _, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            if _from_loadgen(c.topic, m):
                got.setdefault(c.topic, []).append(m)
    assert types["/motor_health"] == "safemav_interfaces/msg/MotorHealth"
    assert types["/reference"] == "trajectory_msgs/msg/MultiDOFJointTrajectory"
    for topic, msgs in sent.items():
        assert len(got.get(topic, [])) == len(msgs), topic
        for a, b in zip(msgs, got[topic]):
            same_message(a, b, topic)
    # independent reader 2: mcap + mcap_ros2; publish_time = header stamp, log_time = receive time
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    got2: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.chunk_count > 1
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            if _from_loadgen(ch.topic, dec):
                got2.setdefault(ch.topic, []).append((msg, dec))
    for topic, msgs in sent.items():
        assert len(got2[topic]) == len(msgs)
        for a, (raw, dec) in zip(msgs, got2[topic]):
            same_message(a, dec, topic)
            if hasattr(a, "header"):
                st = a.header.stamp
                assert raw.publish_time == st.sec * 10**9 + st.nanosec
            else:
                assert raw.publish_time == raw.log_time
    imu = [m for m, _ in got2["/imu"]]
    assert all(b.log_time >= a.log_time for a, b in zip(imu, imu[1:]))
    # the latched topic's QoS was recorded for replay
    ch = next(c for c in summary.channels.values() if c.topic == "/latched/info")
    assert "durability: 1" in ch.metadata["offered_qos_profiles"]


def test_topic_selection_and_exclusion(ros, tmp_path):
    from std_msgs.msg import String
    pub_node = ros.node("pubs")
    pa = pub_node.create_publisher(String, "/a", 10)
    pb = pub_node.create_publisher(String, "/b", 10)
    pc = pub_node.create_publisher(String, "/c", 10)
    rec = ros.add(RecorderNode(overrides={"path": str(tmp_path / "sel"), "topics": "/a, /b", "exclude": "/b",
                                          "discovery_period_s": 0.1}, context=ros.context))
    assert ros.spin_until(lambda: "/a" in rec.subs and pa.get_subscription_count() > 0, 10)
    ros.spin_for(0.3)
    for p in (pa, pb, pc):
        p.publish(String(data="x"))
    assert ros.spin_until(lambda: rec.counts().get("/a") == 1, 5)
    files = rec.close()
    assert files[0] == tmp_path / "sel" / "sel_0.mcap"  # rosbag2-style directory
    assert set(rec.subs) == {"/a"} and rec.counts() == {"/a": 1}


def test_replay_lockstep_reproduces_the_recording(ros, tmp_path):
    sent, path = _record_graph(ros, tmp_path / "flight.mcap")
    pub_node = next(n for n in ros.nodes if n.get_name() == "publisher")
    for p in [p for p in pub_node.publishers if p.topic_name == "/latched/info"]:
        pub_node.destroy_publisher(p)  # the original latched publisher would answer the sink too
    sink = ros.node("sink")
    from rosgraph_msgs.msg import Clock
    topics = ["/odometry", "/motor_health", "/reference", "/latched/info"]
    got: dict[str, list] = {t: [] for t in topics}
    clocks: list[int] = []
    order: list[tuple[str, int]] = []
    for t in topics:
        cls = message_class("std_msgs/msg/String") if t == "/latched/info" else type(sent[t][0])
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if t == "/latched/info"
                         else DurabilityPolicy.VOLATILE)
        sink.create_subscription(cls, t, lambda m, t=t: got[t].append(m), qos)
    sink.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)

    expected = {t: 0 for t in topics}

    def step(topic, log_ns, data):  # lockstep: let the subscriber take each message before the next
        expected[topic] += 1
        order.append((topic, log_ns))
        assert ros.spin_until(lambda: len(got[topic]) >= expected[topic], 5), (topic, expected[topic])

    res = replay(path, ros.context, topics=topics, lockstep=True, on_message=step, wait_for=topics)
    assert res.published == {t: len(sent[t]) for t in topics}
    for t in topics:
        assert len(got[t]) == len(sent[t])
        for a, b in zip(sent[t], got[t]):
            same_message(a, b, t)
    # messages went out in log-time order and /clock followed them monotonically
    assert all(b[1] >= a[1] for a, b in zip(order, order[1:]))
    assert ros.spin_until(lambda: clocks and clocks[-1] == order[-1][1], 5)
    assert all(b >= a for a, b in zip(clocks, clocks[1:]))


def test_sim_time_log_times_and_bad_topics_do_not_stop_recording(ros, tmp_path):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Int32, String
    pub_node = ros.node("simpubs")
    clock = pub_node.create_publisher(Clock, "/clock", 10)
    a = pub_node.create_publisher(String, "/a", 10)
    x1 = pub_node.create_publisher(String, "/mixed", 10)
    import rclpy
    from rclpy.node import Node
    other = rclpy.Context()  # a second participant: Fast DDS refuses two types in one
    rclpy.init(context=other, domain_id=ros.domain_id)
    other_node = Node("other_types", context=other)
    x2 = other_node.create_publisher(Int32, "/mixed", 10)  # one topic, two types: refused, counted
    assert ros.spin_until(lambda: len(dict(pub_node.get_topic_names_and_types()).get("/mixed", [])) == 2, 10)
    rec = ros.add(RecorderNode(overrides={"path": str(tmp_path / "sim.mcap"), "use_sim_time": True,
                                          "discovery_period_s": 0.1, "exclude": "/clock"}, context=ros.context))
    assert ros.spin_until(lambda: "/a" in rec.subs and a.get_subscription_count() > 0 and "/mixed" in rec.failed, 10)
    for k in range(5):
        c = Clock()
        c.clock.sec = 500 + k
        clock.publish(c)
        ros.spin_for(0.05)
        a.publish(String(data=f"m{k}"))
        x1.publish(String(data="?"))
        x2.publish(Int32(data=1))
        assert ros.spin_until(lambda: rec.counts().get("/a", 0) == k + 1, 5)
    (path,) = rec.close()
    other_node.destroy_node()
    other.try_shutdown()
    assert "several types" in rec.failed["/mixed"] and rec.diag.counters["topics_not_recorded"] == 1
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        r = make_reader(f)
        assert "/mixed" not in {c.topic for c in r.get_summary().channels.values()}
        msgs = [(c.topic, m.log_time) for _, c, m in r.iter_messages(topics=["/a"])]
    assert [t for t, _ in msgs] == ["/a"] * 5
    assert [ns for _, ns in msgs] == [(500 + k) * 10**9 for k in range(5)]  # log time = /clock time


def test_replay_with_timing_fills_the_clock_and_filters(ros, tmp_path):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from safemav.record import schema as S
    from safemav.record.bag import BagWriter
    w = BagWriter(tmp_path / "t.mcap")
    for t in ("/a", "/b"):
        w.add_topic(t, "std_msgs/msg/String", S.ros2msg_schema("std_msgs/msg/String"))
    t0 = 7 * 10**9
    for k in range(10):  # 0.05 s apart, 0.45 s long
        w.write("/a" if k % 2 == 0 else "/b", serialize_message(String(data=str(k))), t0 + k * 50_000_000)
    (path,) = w.close()
    sink = ros.node("sink2")
    got, clocks = [], []
    sink.create_subscription(String, "/a", lambda m: got.append(m.data), 100)
    sink.create_subscription(String, "/b", lambda m: got.append("b" + m.data), 100)
    sink.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 1000)
    import threading
    res = {}
    th = threading.Thread(target=lambda: res.update(r=replay(path, ros.context, topics=["/a"], rate=4.0,
                                                              start_offset_s=0.1, clock_period_s=0.02,
                                                              wait_for=["/a"])))
    th.start()
    ros.spin_until(lambda: not th.is_alive(), 20)
    th.join()
    ros.spin_until(lambda: len(got) >= 4 and clocks and clocks[-1] == t0 + 8 * 50_000_000, 5)
    assert res["r"].published == {"/a": 4}  # k = 2, 4, 6, 8 (offset 0.1 s skips k = 0; /b filtered)
    assert got == ["2", "4", "6", "8"]
    assert clocks[0] == t0 + 100_000_000 and clocks[-1] == t0 + 400_000_000
    assert all(b - a <= 20_000_000 for a, b in zip(clocks, clocks[1:]))  # fill-in ticks every 20 ms
    # looping: two passes, the replay time keeps increasing across the restart
    got.clear()
    clocks.clear()
    r2 = replay(path, ros.context, topics=["/a"], loop=True, loops=2, lockstep=True,
                on_message=lambda *a: ros.spin_for(0.005), wait_for=["/a"])
    assert r2.published == {"/a": 10} and r2.passes == 2
    assert ros.spin_until(lambda: len(got) == 10, 5) and got == ["0", "2", "4", "6", "8"] * 2
    assert ros.spin_until(lambda: clocks and clocks[-1] > t0 + 450_000_000, 5)
    assert all(b > a for a, b in zip(clocks, clocks[1:]))


def test_cli_arguments_become_ros_parameters():
    from safemav.record.node import ros_args_from_cli
    args = ros_args_from_cli(["/imu", "/odometry", "-o", "out/x.mcap", "--compression", "lz4",
                              "--split-duration", "60", "--use-sim-time"])
    assert args[:2] == ["safemav-record", "--ros-args"]
    params = [args[i + 1] for i, a in enumerate(args) if a == "-p"]
    assert params == ["path:=out/x.mcap", "topics:=/imu,/odometry", "compression:=lz4",
                      "split_duration_s:=60.0", "use_sim_time:=true"]


def test_replayed_clock_drives_a_sim_time_node(ros, tmp_path):
    """A use_sim_time node (a second recorder) follows the replay's /clock: its receive times are
    the original receive times (to within one /clock period)."""
    from std_msgs.msg import String

    from safemav.record import schema as S
    from safemav.record.bag import BagWriter
    w = BagWriter(tmp_path / "orig.mcap")
    w.add_topic("/a", "std_msgs/msg/String", S.ros2msg_schema("std_msgs/msg/String"))
    t0 = 40 * 10**9
    times = [t0 + k * 37_000_000 for k in range(20)]
    for k, t in enumerate(times):
        w.write("/a", serialize_message(String(data=str(k))), t)
    (orig,) = w.close()
    rec = ros.add(RecorderNode(overrides={"path": str(tmp_path / "again.mcap"), "topics": "/a",
                                          "use_sim_time": True, "discovery_period_s": 0.1}, context=ros.context))
    import threading
    n = [0]
    ready = threading.Event()

    def step(topic, log_ns, data):  # runs in the replay thread once the main thread stopped spinning
        ready.wait(10)
        n[0] += 1
        assert ros.spin_until(lambda: rec.counts().get("/a", 0) >= n[0], 5)
    # the recorder subscribes once the replay's publisher exists: the main thread spins meanwhile
    # (discovery must work before any /clock: it runs on the steady clock)
    res = {}
    th = threading.Thread(target=lambda: res.update(r=replay(orig, ros.context, lockstep=True, clock_period_s=0.01,
                                                             wait_for=["/a"], on_message=step)))
    th.start()
    assert ros.spin_until(lambda: "/a" in rec.subs, 10)
    ready.set()
    th.join(30)
    (again,) = rec.close()
    from mcap.reader import make_reader
    with open(again, "rb") as f:
        got = [m.log_time for _, c, m in make_reader(f).iter_messages(topics=["/a"])]
    assert res["r"].published == {"/a": 20} and len(got) == 20
    assert max(abs(a - b) for a, b in zip(got, times)) <= 10_000_000


def test_bad_exclude_pattern_stops_the_node_with_one_line(ros, tmp_path):
    import pytest

    from safemav.common.params import ParamError
    with pytest.raises(ParamError) as e:
        RecorderNode(overrides={"path": str(tmp_path / "x.mcap"), "exclude": "~[oops"}, context=ros.context)
    assert "exclude" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ParamError):
        RecorderNode(overrides={"path": str(tmp_path / "x.mcap"), "compression": "bz2"}, context=ros.context)


def test_replay_through_a_given_node_replaces_the_recorded_clock(ros, tmp_path):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from safemav.record import schema as S
    from safemav.record.bag import BagWriter
    w = BagWriter(tmp_path / "c.mcap")
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock", S.ros2msg_schema("rosgraph_msgs/msg/Clock"))
    w.add_topic("/a", "std_msgs/msg/String", S.ros2msg_schema("std_msgs/msg/String"))
    for k in range(5):
        c = Clock()
        c.clock.sec = 999  # a recorded clock that disagrees with the log times
        w.write("/clock", serialize_message(c), (10 + k) * 10**9)
        w.write("/a", serialize_message(String(data=str(k))), (10 + k) * 10**9 + 1)
    (path,) = w.close()
    host = ros.node("host")
    clocks = []
    host.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec), 100)
    n_pubs = len(list(host.publishers))
    res = replay(path, node=host, lockstep=True, on_message=lambda *a: ros.spin_for(0.01))
    assert res.published == {"/a": 5} and "/clock" in res.skipped_topics
    ros.spin_until(lambda: clocks and clocks[-1] == 14, 5)
    assert 999 not in clocks and clocks[-1] == 14
    assert len(list(host.publishers)) == n_pubs  # the replay's publishers are gone again


def test_close_writes_what_is_still_queued(ros, tmp_path):
    import time

    from std_msgs.msg import String
    pub_node = ros.node("q")
    pub = pub_node.create_publisher(String, "/queued", QOS_STREAM)
    rec = ros.add(RecorderNode(overrides={"path": str(tmp_path / "q.mcap"), "topics": "/queued",
                                          "discovery_period_s": 0.1}, context=ros.context))
    assert ros.spin_until(lambda: "/queued" in rec.subs and pub.get_subscription_count() > 0, 10)
    ros.spin_for(0.3)
    for k in range(15):  # nobody spins: the messages wait in the subscription's queue
        pub.publish(String(data=str(k)))
    time.sleep(1.0)
    (path,) = rec.close()
    assert rec.drained_at_close == 15
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        got = [d.data for _, _, _, d in make_reader(f, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages(topics=["/queued"])]
    assert got == [str(k) for k in range(15)]


def test_replay_of_a_split_bag_directory(ros, tmp_path):
    from std_msgs.msg import String

    from safemav.record import schema as S
    from safemav.record.bag import BagWriter, WriterConfig
    w = BagWriter(tmp_path / "bag", WriterConfig(split_duration_s=0.1))
    w.add_topic("/s", "std_msgs/msg/String", S.ros2msg_schema("std_msgs/msg/String"))
    for k in range(30):
        w.write("/s", serialize_message(String(data=str(k))), 10**9 + k * 10**7)
    assert len(w.close()) >= 3
    sink = ros.node("sink3")
    got = []
    sink.create_subscription(String, "/s", lambda m: got.append(m.data), 100)
    n = [0]

    def step(topic, log_ns, data):
        n[0] += 1
        assert ros.spin_until(lambda: len(got) >= n[0], 5)
    res = replay(tmp_path / "bag", ros.context, lockstep=True, wait_for=["/s"], on_message=step)
    assert res.published == {"/s": 30}
    assert got == [str(k) for k in range(30)]
