"""Node-side helpers shared by every safemav node (imports rclpy: never use from a core).

- :class:`SafemavNode` declares the node's parameter schema as ROS parameters, reads them back and
  validates them into the typed schema object ``self.p`` (a bad value stops the node with one line).
- :class:`Diagnostics` counts rejected inputs and events and publishes ``/diagnostics`` at 1 Hz.
- :func:`run_node` is the ``main()`` of every ``ros2 run safemav <node>`` executable.
"""
from __future__ import annotations

import inspect
import os
import signal
import sys
import threading
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

from . import localbus, trace
from . import params as P
from . import topics

# Control and sensor streams: reliable (lockstep simulation relies on no silent drops). A reliable
# KEEP_LAST writer drops what a starved reader has not acknowledged once its history is full: 100
# samples are 0.25 s at 400 Hz (20 lost IMU/odometry samples of a recorder starved for 25 ms on an
# overloaded machine). Callbacks on these topics are cheap (they keep the latest value or integrate).
QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Camera images (361 kB, 20 Hz): a short history, a slow tracker must not work through a backlog.
QOS_IMAGE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Latched state (mission state, FCU state): late joiners get the last value.
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

OK, WARN, ERROR, STALE = 0, 1, 2, 3      # diagnostic_msgs/DiagnosticStatus levels


def _level(level) -> bytes:
    """DiagnosticStatus.level is a ROS byte (Python bytes of length 1)."""
    if isinstance(level, (bytes, bytearray)):
        return bytes(level[:1])
    return bytes([int(level)])


def _level_int(level) -> int:
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def stamp_to_s(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def s_to_stamp(t: float) -> Time:
    ns = int(round(t * 1e9))            # round once, then split: 2.9999999997 s is 3 s, not 2 s
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def finite(*arrays) -> bool:
    return all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)


def _ros_value(v: Any):
    """Schema default → a value rclpy can declare (typed lists; empty lists need a type)."""
    if isinstance(v, tuple):
        v = list(v)
    if isinstance(v, list):
        if all(isinstance(x, bool) for x in v) and v:
            return v
        if all(isinstance(x, int) and not isinstance(x, bool) for x in v) and v:
            return v
        return [float(x) for x in v]
    return v


class _TracedPublisher:
    """SAFEMAV_TRACE_DIR set: records (topic, header stamp, monotonic time) of each publish."""

    def __init__(self, pub, topic: str):
        self._pub, self._topic = pub, topic

    def publish(self, msg) -> None:
        st = msg.header.stamp
        trace.record(self._topic, st.sec * 1_000_000_000 + st.nanosec)
        self._pub.publish(msg)

    def __getattr__(self, name):
        return getattr(self._pub, name)


class Diagnostics:
    """Counters and a status level, published on /diagnostics at 1 Hz (and on demand)."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self.node = node
        self.name = node.get_name()
        self.counters: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self.level = OK
        self.message = "ok"
        self.pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 50)
        self.timer = node.create_timer(period_s, self.publish)

    def count(self, key: str, n: int = 1) -> int:
        self.counters[key] = self.counters.get(key, 0) + n
        return self.counters[key]

    def set(self, key: str, value) -> None:
        self.values[key] = str(value)

    def status(self, level, message: str, publish_now: bool = False) -> None:
        changed = (level, message) != (self.level, self.message)
        self.level, self.message = level, message
        if publish_now and changed:
            self.publish()

    def event(self, level, message: str) -> None:
        """A one-off event (failure detected, strategy switched…): logged and published at once."""
        # rclpy ties a severity to each logging call site: one call site per severity
        logger = self.node.get_logger()
        level = _level_int(level)
        if level == OK:
            logger.info(message)
        elif level == WARN:
            logger.warning(message)
        else:
            logger.error(message)
        self.count("events")
        st = DiagnosticStatus(level=_level(level), name=f"{self.name}/event", message=message,
                              hardware_id="safemav")
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(arr)

    def publish(self) -> None:
        st = DiagnosticStatus(level=_level(self.level), name=self.name, message=self.message, hardware_id="safemav")
        st.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
        st.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(arr)


class SafemavNode(Node):
    """A node whose parameters are a validated schema object ``self.p``.

    ``overrides`` (dotted key → value) come from the launcher, which has already validated the
    files they came from; under ``ros2 run`` the values come from ``--ros-args --params-file``.
    """

    schema: type | None = None

    def __init__(self, name: str, overrides: dict | None = None, **kwargs):
        # kwargs go to rclpy Node (e.g. context=, namespace=)
        self._bus = localbus.current()      # in-process delivery of a composed process (or None)
        po = [Parameter(k, value=_ros_value(v)) for k, v in (overrides or {}).items()
              if not k.startswith("use_sim_time")]
        if overrides and "use_sim_time" in overrides:
            po.append(Parameter("use_sim_time", value=bool(overrides["use_sim_time"])))
        super().__init__(name, parameter_overrides=po, **kwargs)
        self.diag = Diagnostics(self)
        self.p = None
        if self.schema is not None:
            self.p = self._load_schema(self.schema)

    def _load_schema(self, cls):
        flat = {}
        dyn = ParameterDescriptor(dynamic_typing=True)
        for key, default in _defaults_or_none(cls).items():
            self.declare_parameter(key, _ros_value(default) if default is not None else None, dyn)
            value = self.get_parameter(key).value
            if value is None:
                continue
            if not isinstance(value, (str, bool, int, float)):
                value = list(value)
            flat[key] = (value, f"parameters of node {self.get_name()}")
        try:
            return P.build(cls, flat, strict=False)
        except P.ParamError as e:
            self.get_logger().fatal(str(e))
            raise

    def now_s(self) -> float:
        return now_ns(self.get_clock()) * 1e-9

    # local topics of a composed process (safemav.common.localbus): same API, no DDS hop in-process
    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        bus = getattr(self, "_bus", None)
        pub = bus.publisher(topic, pub) if bus is not None and bus.serves(topic) else pub
        return _TracedPublisher(pub, topic) if trace.enabled() and topic in trace.TRACED_TOPICS else pub

    def create_subscription(self, msg_type, topic, callback, qos_profile, adapt=None, **kwargs):
        """As rclpy's; ``adapt(msg) -> native``: the callback takes the topic's native type (a local
        publisher's ``publish_adapted`` hands it over as it is; a ROS message is converted)."""
        bus = getattr(self, "_bus", None)
        if bus is not None and bus.serves(topic):
            kind = "raw" if kwargs.get("raw") else "adapted" if adapt is not None else "msg"
            return bus.subscribe(topic, _profiled(callback, f"{self.get_name()}:local {topic}"), self.get_name(),
                                 kind, adapt, msg_type)
        if adapt is not None:
            return super().create_subscription(msg_type, topic, self._guarded(lambda m: callback(adapt(m))),
                                               qos_profile, **kwargs)
        return super().create_subscription(msg_type, topic, self._guarded(callback), qos_profile, **kwargs)

    # with a local bus in "inline" mode the callbacks the executor runs hold the composed process's
    # callback lock (safemav.common.localbus: the local 400 Hz chain then runs on the MAVLink receive thread)
    def _guarded(self, fn):
        fn = _profiled(fn, f"{self.get_name()}:{getattr(fn, '__qualname__', fn)}")
        bus = getattr(self, "_bus", None)
        if bus is None or bus.mode != "inline" or fn is None or inspect.iscoroutinefunction(fn):
            return fn
        return bus.guard(fn)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        return super().create_timer(timer_period_sec, self._guarded(callback), *args, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        return super().create_service(srv_type, srv_name, self._guarded(callback), *args, **kwargs)

    def create_serialized_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """``callback(cdr_bytes)``: a raw DDS subscription, or for a local topic of a composed process
        the message serialized here (the recorder and the bridge store and forward bytes)."""
        return self.create_subscription(msg_type, topic, callback, qos_profile, raw=True, **kwargs)

    def wake_later(self, fn) -> bool:
        """Run ``fn`` on this node's executor soon (thread-safe; any executor kind); False if the node is
        not in an executor yet. A guard condition on rclpy's wait-set executors; an executor task on
        the EventsExecutor, which has no guard conditions in rclpy 7.1.6."""
        ex = self.executor
        if ex is None:
            return False
        from rclpy.executors import Executor
        if isinstance(ex, Executor):
            # rclpy's wait-set executors: a guard condition, whose callback runs in the node's callback
            # group (a task would not: on a MultiThreadedExecutor tasks run beside everything else,
            # and each one woke all its threads)
            gcs = self.__dict__.setdefault("_wake_gcs", {})
            gc = gcs.get(fn)
            if gc is None:
                gc = gcs[fn] = self.create_guard_condition(self._guarded(fn))
            gc.trigger()
            return True
        ex.create_task(self._guarded(fn))
        return True


def _defaults_or_none(cls) -> dict:
    import dataclasses
    import typing
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out.update({f"{f.name}.{k}": v for k, v in _defaults_or_none(typ).items()})
        elif f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
        else:
            out[f.name] = None
    return out


EXECUTORS = ("events", "single")


def now_ns(clock) -> int:
    """``clock.now().nanoseconds`` without the Time object (0.6 against 3.6 µs here; the recorder asks
    per message, the controllers per sample: issue 18)."""
    return clock.handle.get_now().nanoseconds


def make_executor(kind: str = "events", context=None):
    """The executor of a safemav process. ``events``: rclpy's EventsExecutor (C++ event queue, about
    half the CPU per message of the wait-set executor here; no guard conditions and no coroutine
    callbacks in rclpy 7.1.6: safemav nodes use neither on it). ``single``: rclpy's
    SingleThreadedExecutor, the layout before issue 18 (kept as the benchmark's baseline)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor {kind!r}: must be one of {', '.join(EXECUTORS)}")


def default_executor() -> str:
    import os
    kind = os.environ.get("SAFEMAV_EXECUTOR", "events")
    if kind not in EXECUTORS:
        raise ValueError(f"SAFEMAV_EXECUTOR={kind!r}: must be one of {', '.join(EXECUTORS)}")
    return kind


def share_clock(nodes) -> int:
    """Nodes composed in one process on ``use_sim_time``: one /clock subscription (the first node's)
    drives every node's clock, instead of one per node (8 x 100 Hz wake-ups in the onboard process,
    issue 18). Uses rclpy 7.1's TimeSource (``attach_clock``); returns the subscriptions removed."""
    sim = [n for n in nodes if n.get_parameter("use_sim_time").value]
    if len(sim) < 2:
        return 0
    src = sim[0]._time_source
    removed = 0
    for n in sim[1:]:
        ts = n._time_source
        if ts._clock_sub is not None:
            n.destroy_subscription(ts._clock_sub)
            ts._clock_sub = None
            removed += 1
        src.attach_clock(n.get_clock())
    return removed


_CB_PROFILE = os.environ.get("SAFEMAV_CB_PROFILE")
_CB_MIN_S = float(os.environ.get("SAFEMAV_CB_PROFILE_MIN_MS", "1")) * 1e-3
_CB_ROWS: list = []


def _dump_cb_profile() -> None:
    with open(f"{_CB_PROFILE}-{os.getpid()}.txt", "w") as fh:
        for t0, d, c, lab in _CB_ROWS:
            fh.write(f"{t0:.6f} {d * 1e3:.3f} {c * 1e3:.3f} {lab}\n")


if _CB_PROFILE:
    import atexit
    atexit.register(_dump_cb_profile)


def _profiled(fn, label: str):
    """Developer aid (``SAFEMAV_CB_PROFILE=PATH``): the wall duration of every callback over 1 ms
    (``SAFEMAV_CB_PROFILE_MIN_MS``), with
    its start (perf_counter s) and the thread's CPU time meanwhile (less than the wall: preempted, or
    waiting for the GIL), written to ``PATH-<pid>.txt`` at exit: what holds up a composed
    process's executor. A local topic's delivery runs inside its publisher's callback, so durations
    nest. Off: the callback itself, no wrapper."""
    if not _CB_PROFILE or fn is None or inspect.iscoroutinefunction(fn):
        return fn
    import time as _t

    def run(*a, **k):
        t0, c0 = _t.perf_counter(), _t.thread_time()
        try:
            return fn(*a, **k)
        finally:
            d = _t.perf_counter() - t0
            if d > _CB_MIN_S:
                _CB_ROWS.append((t0, d, _t.thread_time() - c0, label))
    return run


def freeze_heap() -> None:
    """After the nodes are built, before spinning: move everything allocated so far (numba, CasADi and
    the solvers' Python objects) out of the cyclic garbage collector's reach, so that collections of
    the old generations in flight do not scan them again. A precaution: with it, no collector pause
    over 5 ms was seen in a real-time showcase (``SAFEMAV_GC_LOG=1``). What the callbacks allocate is
    still collected as usual."""
    import gc
    import os
    gc.collect()
    gc.freeze()
    if os.environ.get("SAFEMAV_GC_LOG"):            # developer aid: report collector pauses over 5 ms
        import time as _time
        t0 = [0.0]

        def _cb(phase, info):
            if phase == "start":
                t0[0] = _time.perf_counter()
            elif (d := _time.perf_counter() - t0[0]) > 0.005:
                print(f"gc: generation {info['generation']} pause {d * 1e3:.1f} ms "
                      f"({info['collected']} collected)", flush=True)
        gc.callbacks.append(_cb)


def spin_guarded(ex, stop: threading.Event, logger, timeout_s: float = 0.05) -> int:
    """Spin until ``stop``; an exception escaping a callback is logged (the first few in full) and
    counted instead of ending the process: no input may kill a node. Returns the error count."""
    import traceback
    errors = 0
    while not stop.is_set() and rclpy.ok():
        try:
            ex.spin_once(timeout_sec=timeout_s)
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as e:  # noqa: BLE001 - the node must survive its own bugs and bad inputs
            errors += 1
            if errors <= 5:
                logger.error(f"callback raised (kept running): {traceback.format_exc()}")
            elif errors in (10, 100, 1000) or errors % 10000 == 0:
                logger.error(f"{errors} callback errors so far; last: {e!r}")
    return errors


def run_node(node_cls, argv: list[str] | None = None) -> int:
    """``main()`` of a ``ros2 run`` executable: init, spin one node, shut down cleanly on signals."""
    argv = sys.argv if argv is None else argv
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    try:
        node = node_cls()
    except P.ParamError as e:
        print(f"safemav: {e}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    ex = make_executor(default_executor())
    ex.add_node(node)
    freeze_heap()

    def _stop(*_):
        stop.set()
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        spin_guarded(ex, stop, node.get_logger())
    finally:
        close = getattr(node, "close", None)
        if close:
            close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
