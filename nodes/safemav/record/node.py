"""Recorder node: every topic (or a selection) into chunked, compressed MCAP (ROS 2 profile).

Subscriptions are raw (the CDR bytes go to the file untouched); topics are discovered every
``discovery_period_s``; the subscription QoS follows the publishers' (reliable if they all are,
transient-local if they all are).  ``log_time`` is the receive time on the node clock,
``publish_time`` the header stamp when the type starts with a ``std_msgs/Header`` (else the
receive time).  The writing is :class:`safemav.record.bag.BagWriter` (pure core).

Run: ``python -m safemav.record.node --ros-args -p path:=out/flight1.mcap -p topics:="/imu /odometry"``
(``safemav record`` in the launcher).
"""
from __future__ import annotations

import importlib
import re
import threading
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from safemav.common import params as P
from safemav.common.localbus import LocalSubscription
from safemav.common.rosnode import ERROR, OK, WARN, SafemavNode, now_ns, run_node

from . import schema as S
from .bag import BagWriter, WriterConfig
from .params import RecorderParams, split_list

INTERNAL_TOPICS = ("/parameter_events",)


def message_class(type_name: str):
    """``pkg/msg/Type`` → the generated Python class."""
    pkg, name = S.normalize_type(type_name)
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _dur(d) -> tuple[int, int]:
    ns = int(d.nanoseconds)
    return ns // 1_000_000_000, ns % 1_000_000_000


def qos_dict(q) -> dict:
    """rclpy QoSProfile → the plain dict of :func:`safemav.record.schema.qos_profiles_yaml`."""
    inf = (2147483647, 4294967295)

    def d(x):
        s = _dur(x)
        return inf if s == (0, 0) or x.nanoseconds >= 2**62 else s
    return {"history": int(q.history), "depth": int(q.depth), "reliability": int(q.reliability),
            "durability": int(q.durability), "liveliness": int(q.liveliness),
            "deadline": d(q.deadline), "lifespan": d(q.lifespan),
            "liveliness_lease_duration": d(q.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)}


def default_output() -> str:
    return str(Path("out") / "recordings" / time.strftime("rec_%Y%m%d_%H%M%S.mcap", time.gmtime()))


class RecorderNode(SafemavNode):
    schema = RecorderParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("recorder", overrides=overrides, **kwargs)
        p = self.p
        self.want = set(split_list(p.topics))
        ex = split_list(p.exclude)
        self.exclude = {t for t in ex if not t.startswith("~")}
        try:
            self.exclude_re = [re.compile(t[1:]) for t in ex if t.startswith("~")]
        except re.error as e:
            err = P.ParamError(f"parameters of node {self.get_name()}", "exclude", p.exclude,
                               f"~pattern must be a valid regular expression ({e})")
            self.get_logger().fatal(str(err))
            raise err from None
        self.output = p.path or default_output()
        self.bag = BagWriter(self.output, WriterConfig.from_params(p))
        self._lock = threading.Lock()  # the writer is not thread-safe (multi-threaded executors)
        self.subs: dict[str, object] = {}
        self._drains: dict = {}
        self.failed: dict[str, str] = {}  # topic -> why it is not recorded
        self.closed = False
        self.diag.set("output", self.output)
        self.diag.status(OK, "recording")
        self.get_logger().info(f"recording into {self.bag.path}")
        self.discover()
        # discovery and chunk ageing run on the steady clock: under use_sim_time a simulation that
        # has not started (no /clock yet) or is paused must neither hide topics nor hold data back
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.discovery_timer = self.create_timer(p.discovery_period_s, self.discover, clock=steady)
        self.flush_timer = self.create_timer(min(0.1, p.chunk_max_age_s / 2), self._tick, clock=steady)

    # ------------------------------------------------------------------ topics
    def selected(self, topic: str) -> bool:
        if topic in self.exclude or any(r.search(topic) for r in self.exclude_re):
            return False
        if self.want:
            return topic in self.want
        if not self.p.include_hidden and (topic in INTERNAL_TOPICS or "/_" in topic):
            return False
        return True

    def discover(self) -> None:
        if self.closed:
            return
        try:
            found = self.get_topic_names_and_types()
        except Exception as e:  # graph query failed: try next period
            self.diag.count("discovery_errors")
            self.get_logger().warning(f"topic discovery failed: {e!r}")
            return
        for topic, types in found:
            if topic in self.subs or topic in self.failed or not self.selected(topic):
                continue
            try:
                self._subscribe(topic, types)
            except _NotYet:
                continue
            except Exception as e:
                self.failed[topic] = f"{type(e).__name__}: {e}"
                self.diag.count("topics_not_recorded")
                self.diag.event(WARN, f"not recording {topic}: {self.failed[topic]}")
        self.diag.set("topics", len(self.subs))
        missing = sorted(self.want - set(self.subs)) if self.want else []
        self.diag.set("topics_missing", ",".join(missing))

    def _subscribe(self, topic: str, types: list[str]) -> None:
        if len(types) != 1:
            raise ValueError(f"topic has several types {types}")
        type_name = types[0]
        pubs = self.get_publishers_info_by_topic(topic)
        if not pubs:
            raise _NotYet()
        offered = [qos_dict(i.qos_profile) for i in pubs]
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in pubs)
        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in pubs)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.p.queue_depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        cls = message_class(type_name)
        text = S.ros2msg_schema(type_name)
        stamped = S.has_header_first(type_name)
        self.bag.add_topic(topic, S.schema_name(type_name), text, S.qos_profiles_yaml(offered))
        clock = self.get_clock()
        bag = self.bag
        stamp = S.header_stamp_ns

        batch = self.p.drain_batch
        holder: list = []

        steady = time.monotonic_ns
        lock = self._lock

        def on_message(data: bytes, topic=topic):
            try:
                with lock:
                    if not self.closed:
                        write(data, topic)
            except Exception as e:  # a bad message or a full disk must not kill the node
                self.diag.count("write_errors")
                if self.diag.counters["write_errors"] == 1:
                    self.diag.event(ERROR, f"write failed on {topic}: {e!r}")
                    self.diag.status(ERROR, f"write failed: {e!r}")

        def write(data: bytes, topic: str):
            pub_ns = (stamp(data) if stamped else None) or None
            # before the first /clock a sim-time node reads 0: use the stamp then
            log_ns = now_ns(clock) or pub_ns or 0
            bag.write(topic, data, log_ns, pub_ns, steady())
            # take what else is queued on this subscription now: one executor round trip per
            # burst instead of per message (the executor's per-message overhead dominates)
            if batch and holder:
                sub = holder[0]
                with sub.handle:
                    for _ in range(batch):
                        got = sub.handle.take_message(cls, True)
                        if got is None:
                            break
                        data = got[0]
                        pub_ns = (stamp(data) if stamped else None) or None
                        bag.write(topic, data, now_ns(clock) or pub_ns or 0, pub_ns, steady())

        self.subs[topic] = self.create_serialized_subscription(cls, topic, on_message, qos)
        if isinstance(self.subs[topic], LocalSubscription):   # in-process (composed): nothing queued, no burst
            self.get_logger().info(f"recording {topic} [{type_name}] (in-process)")
            return
        holder.append(self.subs[topic])

        def drain() -> int:
            """Write everything still queued on this subscription (at close)."""
            n = 0
            sub = holder[0]
            with sub.handle:
                while True:
                    got = sub.handle.take_message(cls, True)
                    if got is None:
                        return n
                    data = got[0]
                    pub_ns = (stamp(data) if stamped else None) or None
                    bag.write(topic, data, now_ns(clock) or pub_ns or 0, pub_ns, steady())
                    n += 1
        self._drains[topic] = drain
        self.get_logger().info(f"recording {topic} [{type_name}]")

    # ------------------------------------------------------------------ periodic
    def _tick(self) -> None:
        if self.closed:
            return
        try:
            with self._lock:
                if self.bag.tick(time.monotonic_ns()):
                    self.diag.set("chunks", self.bag.chunks)
        except Exception as e:
            self.diag.count("write_errors")
            self.diag.status(ERROR, f"flush failed: {e!r}")
        self.diag.set("messages", self.bag.messages)
        self.diag.set("file", self.bag.path)

    def counts(self) -> dict[str, int]:
        return {t: i.count for t, i in self.bag.topics.items()}

    def close(self) -> list[Path]:
        """Stop recording and finish the files (summary, indexes, footer). Idempotent."""
        with self._lock:
            if self.closed:
                return list(self.bag.files)
            self.closed = True
            drained = 0
            for topic, drain in self._drains.items():  # what arrived but was not taken yet
                try:
                    drained += drain()
                except Exception as e:
                    self.diag.count("write_errors")
                    self.get_logger().error(f"draining {topic} at close failed: {e!r}")
            self.drained_at_close = drained
            files = self.bag.close()
        for sub in self.subs.values():
            try:
                sub.destroy() if isinstance(sub, LocalSubscription) else self.destroy_subscription(sub)
            except Exception:
                pass
        self.get_logger().info(f"recorded {self.bag.messages} messages on {len(self.bag.topics)} topics "
                               f"into {', '.join(map(str, files))}")
        return files


class _NotYet(Exception):
    """The topic has no publisher yet (its QoS is unknown): look again at the next discovery."""


def ros_args_from_cli(argv: list[str]) -> list[str]:
    """``safemav record [-o PATH] [TOPIC ...] [--exclude ...] [--compression ...]`` → ROS arguments."""
    import argparse
    ap = argparse.ArgumentParser(prog="safemav record", description="record topics into MCAP (Ctrl-C to stop)")
    ap.add_argument("topics", nargs="*", help="topics to record (default: all, new ones picked up)")
    ap.add_argument("-o", "--path", default="", help="X.mcap or a bag directory")
    ap.add_argument("--exclude", default="", help="topics not to record (comma separated, ~regex)")
    ap.add_argument("--compression", choices=("zstd", "lz4", "none"), default=None)
    ap.add_argument("--chunk-size", type=int, default=None, help="chunk size [bytes]")
    ap.add_argument("--chunk-max-age", type=float, default=None, help="max chunk age [s]")
    ap.add_argument("--split-bytes", type=int, default=None)
    ap.add_argument("--split-duration", type=float, default=None)
    ap.add_argument("--include-hidden", action="store_true")
    ap.add_argument("--use-sim-time", action="store_true")
    a = ap.parse_args(argv)
    ros = []
    for key, v in (("path", a.path), ("topics", ",".join(a.topics)), ("exclude", a.exclude),
                   ("compression", a.compression), ("chunk_size_bytes", a.chunk_size),
                   ("chunk_max_age_s", a.chunk_max_age), ("split_bytes", a.split_bytes),
                   ("split_duration_s", a.split_duration)):
        if v not in (None, ""):
            ros += ["-p", f"{key}:={v}"]
    if a.include_hidden:
        ros += ["-p", "include_hidden:=true"]
    if a.use_sim_time:
        ros += ["-p", "use_sim_time:=true"]
    return ["safemav-record", "--ros-args"] + ros if ros else ["safemav-record"]


def main(argv=None) -> int:
    """``ros2 run``/``python -m safemav.record.node [--ros-args ...]``, or ``safemav record [options]``."""
    if argv is not None and "--ros-args" not in argv:
        argv = ros_args_from_cli(list(argv))
    return run_node(RecorderNode, argv)


if __name__ == "__main__":
    import sys
    sys.exit(main())
