"""In-process delivery of a composed process's local topics (safemav.common.localbus) with real rclpy
nodes: the message object reaches the subscribers of the process in the publisher's call, DDS carries
it only for a subscriber elsewhere, other threads' publishes run in their thread, in order, under the
process's callback lock (or, mode "queue", arrive on the executor thread),
/reference crosses as arrays, and one /clock subscription drives every composed node's clock."""
import threading
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common import localbus
from safemav.common.rosconv import ReferenceArrays, reference_cdr, reference_from_msg, reference_native
from safemav.common.rosnode import QOS_STREAM, SafemavNode, share_clock

TOPIC = "/local_test"


class Pub(SafemavNode):
    def __init__(self, **kw):
        super().__init__("pub", **kw)
        self.pub = self.create_publisher(Imu, TOPIC, QOS_STREAM)
        self.ref_pub = self.create_publisher(MultiDOFJointTrajectory, "/reference", QOS_STREAM)


class Sub(SafemavNode):
    def __init__(self, name, fail=False, **kw):
        super().__init__(name, **kw)
        self.got, self.threads, self.fail = [], [], fail
        self.create_subscription(Imu, TOPIC, self._on, QOS_STREAM)
        self.refs, self.raw = [], []
        self.create_subscription(MultiDOFJointTrajectory, "/reference", self.refs.append, QOS_STREAM,
                                 adapt=reference_from_msg)
        self.create_serialized_subscription(MultiDOFJointTrajectory, "/reference", self.raw.append, QOS_STREAM)

    def _on(self, m):
        self.threads.append(threading.get_ident())
        if self.fail:
            raise RuntimeError("a subscriber's bug")
        self.got.append(m)


@pytest.fixture
def composed(ros):
    bus = localbus.LocalBus([TOPIC, "/reference"], mode="inline")
    localbus.install(bus)
    try:
        pub = ros.add(Pub(context=ros.context))
        bad = ros.add(Sub("bad", fail=True, context=ros.context))
        sub = ros.add(Sub("sub", context=ros.context))
    finally:
        localbus.install(None)
    assert bus.check() == []
    bus.attach(lambda: ros.executor.create_task(bus.drain))
    return bus, pub, bad, sub


def test_the_object_reaches_the_process_subscribers_in_the_call_and_dds_only_when_asked(ros, composed):
    bus, pub, bad, sub = composed
    m = Imu()
    m.header.frame_id = "imu"
    pub.pub.publish(m)
    assert sub.got and sub.got[-1] is m                 # same object, no DDS, no executor round trip
    assert bus.errors == 1 and bad.got == []             # the failing subscriber is counted, the others served
    assert pub.pub.dds.get_subscription_count() == 0     # the process's subscribers made no DDS reader
    outside = []
    probe = ros.node("outside")                          # an ordinary DDS subscriber (another process's view)
    probe.create_subscription(Imu, TOPIC, outside.append, QOS_STREAM)
    assert ros.spin_until(lambda: pub.pub.dds.get_subscription_count() == 1, 10)
    m2 = Imu()
    m2.header.frame_id = "second"
    pub.pub.publish(m2)
    assert ros.spin_until(lambda: outside, 10) and outside[-1].header.frame_id == "second"
    assert sub.got[-1] is m2


def test_publishes_from_another_thread_run_there_in_order_never_beside_an_executor_callback(ros, composed):
    """The MAVLink receive thread's case: its publishes are delivered in its own call, in order, and
    under the process's callback lock, which the executor's callbacks of the composed nodes hold too:
    a node's callbacks never overlap."""
    bus, pub, _, sub = composed
    import time as _time
    inside = {"timer": False, "overlaps": 0, "ticks": 0}

    def slow_timer():                                   # an executor callback of a composed node
        inside["timer"] = True
        _time.sleep(0.002)
        inside["timer"] = False
        inside["ticks"] += 1
    sub.create_timer(0.001, slow_timer)
    orig = sub._on

    def watched(m):
        if inside["timer"]:
            inside["overlaps"] += 1
        orig(m)
    bus._subs[TOPIC][-1].callback = watched
    n0 = len(sub.got)
    done = threading.Event()

    def burst():
        for i in range(200):
            m = Imu()
            m.header.stamp = Time(sec=i)
            pub.pub.publish(m)
            _time.sleep(0.0005)
        done.set()
    th = threading.Thread(target=burst)
    th.start()
    assert ros.spin_until(done.is_set, 20)
    th.join()
    assert len(sub.got) == n0 + 200                     # delivered in the publisher's call
    assert [m.header.stamp.sec for m in sub.got[n0:]] == list(range(200))
    assert set(sub.threads[n0:]) == {th.ident}          # on the publishing thread
    assert inside["ticks"] > 5 and inside["overlaps"] == 0


def test_queue_mode_hands_other_threads_publishes_to_the_executor_thread(ros):
    bus = localbus.LocalBus([TOPIC], mode="queue", drain_batch=2, drain_budget_s=0.0)
    localbus.install(bus)
    try:
        pub = ros.add(Pub(context=ros.context))
        sub = ros.add(Sub("qsub", context=ros.context))
    finally:
        localbus.install(None)
    bus.attach(lambda: ros.executor.create_task(bus.drain))

    def burst():
        for i in range(50):
            m = Imu()
            m.header.stamp = Time(sec=i)
            pub.pub.publish(m)
    th = threading.Thread(target=burst)
    th.start()
    th.join()
    assert len(sub.got) == 0                            # queued, not run on the publishing thread
    bus.drain()
    assert len(sub.got) == 2                            # a drain takes drain_batch, and queues the rest
    assert ros.spin_until(lambda: len(sub.got) == 50, 10)
    assert [m.header.stamp.sec for m in sub.got] == list(range(50))
    assert set(sub.threads) == {threading.get_ident()}
    with pytest.raises(ValueError, match="inline or queue"):
        localbus.LocalBus([TOPIC], mode="threads")


def test_a_drain_goes_on_past_drain_batch_while_its_time_budget_lasts_and_measures_the_wait():
    """Issue 18: four messages a turn let a real-time backlog grow (each turn waits behind the executor's
    other events); a drain now also goes on while it has taken less than drain_budget_s, and reports how
    long the queued messages waited."""
    bus = localbus.LocalBus([TOPIC], mode="queue", drain_batch=2, drain_budget_s=0.02)
    got = []

    def slow(m):                                        # a 2 ms subscriber
        got.append(m.header.stamp.sec)
        time.sleep(0.002)
    bus.subscribe(TOPIC, slow, "slow")
    bus.attach(lambda: None)                            # this thread is the executor's: drains by hand

    def burst():
        for i in range(50):
            m = Imu()
            m.header.stamp = Time(sec=i)
            bus.deliver(TOPIC, m)
    th = threading.Thread(target=burst)
    th.start()
    th.join()
    time.sleep(0.03)                                    # the backlog waits 30 ms
    bus.drain()
    assert 2 < len(got) < 50, len(got)                  # past drain_batch, not the whole backlog
    assert got == list(range(len(got)))
    assert bus.age_max_s >= 0.03 and bus.late == len(got)
    while len(got) < 50:
        bus.drain()
    assert got == list(range(50))
    with pytest.raises(ValueError, match="drain_budget_s"):
        localbus.LocalBus([TOPIC], drain_budget_s=-1.0)


def test_reference_crosses_as_arrays_and_as_the_bytes_of_the_message(ros, composed):
    bus, pub, _, sub = composed
    from rclpy.serialization import deserialize_message
    K, rng = 21, np.random.default_rng(3)
    r, yaw, v, a, wz = rng.normal(size=(K, 3)), rng.normal(size=K), rng.normal(size=(K, 3)), rng.normal(size=(K, 3)), \
        rng.normal(size=K)
    stamp_ns = 7_250_000_000
    native, dur = reference_native(stamp_ns, 0.05, r, yaw, v, a, wz)
    calls = []

    def to_cdr():
        calls.append(1)
        return reference_cdr(native, stamp_ns, dur)
    localbus.publish_adapted(pub.ref_pub, native, to_cdr)
    assert sub.refs[-1] is native and isinstance(native, ReferenceArrays)     # the arrays, untouched
    assert len(calls) == 1                                                      # serialized once (raw subscriber)
    msg = deserialize_message(sub.raw[-1], MultiDOFJointTrajectory)
    back = reference_from_msg(msg)
    for x, y in zip(back, native):
        assert np.allclose(x, y, atol=1e-12)
    assert msg.header.frame_id == "world" and msg.joint_names == ["body"] and len(msg.points) == K


def test_a_local_topic_without_a_publisher_in_the_process_is_refused(ros):
    bus = localbus.LocalBus(["/nobody_publishes"])
    localbus.install(bus)
    try:
        class Lonely(SafemavNode):
            def __init__(self, **kw):
                super().__init__("lonely", **kw)
                self.create_subscription(Imu, "/nobody_publishes", lambda m: None, QOS_STREAM)
        ros.add(Lonely(context=ros.context))
    finally:
        localbus.install(None)
    (problem,) = bus.check()
    assert "/nobody_publishes" in problem and "lonely" in problem


def test_one_clock_subscription_drives_every_composed_node(ros):
    nodes = [ros.add(SafemavNode(f"clocked{i}", overrides={"use_sim_time": True}, context=ros.context))
             for i in range(3)]
    probe = ros.node("clock_source")
    assert share_clock(nodes) == 2
    assert ros.spin_until(lambda: probe.count_subscribers("/clock") == 1, 10)
    pub = probe.create_publisher(Clock, "/clock", 10)
    pub.publish(Clock(clock=Time(sec=42, nanosec=5)))
    assert ros.spin_until(lambda: all(n.get_clock().now().nanoseconds == 42_000_000_005 for n in nodes), 10)
