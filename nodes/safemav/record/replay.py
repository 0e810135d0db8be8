"""Replay an MCAP recording onto a ROS graph (``safemav replay FILE``).

The messages are published as recorded bytes (``Publisher.publish(bytes)``: no deserialisation)
with the recorded types and QoS, with the original timing scaled by ``rate`` (or in lockstep: as
fast as possible, in order), and ``/clock`` follows the replay time so nodes with
``use_sim_time`` follow it.  The timing decisions are :class:`safemav.record.timing.ReplayTiming`.

In-process use (e.g. replaying a flight into the estimator in a test)::

    from safemav.record.replay import replay
    def step(topic, log_ns, data):          # after each message
        ros.spin_until(lambda: estimator.handled >= expected, 1.0)
    replay("flight.mcap", context=ros.context, lockstep=True, on_message=step,
           topics=["/imu", "/mocap/pose"], wait_for=["/imu"])
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from safemav.common import params as P

from .params import split_list
from .timing import ReplayOptions, ReplayTiming


@dataclass
class ReplayResult:
    published: dict = field(default_factory=dict)   # topic -> messages published
    clock_ticks: int = 0
    passes: int = 0
    wall_s: float = 0.0
    skipped_topics: dict = field(default_factory=dict)  # topic -> reason

    @property
    def total(self) -> int:
        return sum(self.published.values())


def _options(**kw) -> ReplayOptions:
    flat = {}
    for k, v in kw.items():
        if v is None:
            continue
        if k in ("topics", "exclude") and not isinstance(v, str):
            v = ",".join(v)
        flat[k] = (v, "replay()")
    return P.build(ReplayOptions, flat)


def _qos(channel_meta: dict, lockstep: bool):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from .schema import parse_qos_profiles
    profs = parse_qos_profiles(channel_meta.get("offered_qos_profiles", ""))
    reliable = not profs or all(p.get("reliability", 1) == 1 for p in profs)
    latched = bool(profs) and all(p.get("durability", 2) == 1 for p in profs)
    depth = max([p.get("depth", 0) for p in profs] + [100 if not lockstep else 1000])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def replay(path: str | Path, context=None, *, node=None, topics=None, exclude=None, rate: float = 1.0,
           loop: bool = False, loops: int = 0, start_offset_s: float = 0.0, duration_s: float = 0.0,
           clock: bool = True, clock_period_s: float = 0.01, lockstep: bool = False,
           on_message: Callable[[str, int, bytes], None] | None = None,
           wait_for: list[str] | None = None, wait_timeout_s: float = 10.0,
           stop: Callable[[], bool] | None = None) -> ReplayResult:
    """Publish the messages of ``path`` (an MCAP file or a bag directory) on ``context`` (or
    through an existing ``node``).

    ``on_message(topic, log_time_ns, data)`` is called after each message is published (in
    lockstep the caller typically spins its nodes there until they processed it).  ``wait_for``:
    topics whose publishers must have a subscriber before the replay starts.  ``stop()``: polled
    between messages; True ends the replay.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from .node import message_class
    opts = _options(rate=rate, loop=loop, loops=loops, start_offset_s=start_offset_s, duration_s=duration_s,
                    clock=clock, clock_period_s=clock_period_s, lockstep=lockstep, topics=topics,
                    exclude=exclude)
    want = set(split_list(opts.topics))
    never = set(split_list(opts.exclude))
    own_node = node is None
    if own_node:
        node = Node("replay", context=context)
    res = ReplayResult()
    t_wall0 = time.monotonic()
    created = []
    files = []
    try:
        from .series import bag_files
        paths = bag_files(path)
        if not paths:
            raise ValueError(f"{path}: no .mcap files")
        readers, summaries = [], []
        for fp in paths:
            f = open(fp, "rb")
            files.append(f)
            reader = make_reader(f)
            try:
                summary = reader.get_summary()
            except McapError as e:
                raise ValueError(f"{fp}: unreadable summary ({e}) — run `safemav mcap recover {fp}` first") from None
            if summary is None or summary.statistics is None:
                raise ValueError(f"{fp}: no summary (truncated?) — run `safemav mcap recover {fp}` first")
            readers.append(reader)
            summaries.append(summary)
        stats = [sm.statistics for sm in summaries if sm.statistics.message_count]
        if not stats:
            return res
        timing = ReplayTiming(opts, min(x.message_start_time for x in stats), max(x.message_end_time for x in stats))
        pubs: dict[str, object] = {}         # topic -> publisher
        topic_of: list[dict[int, str]] = []  # per file: channel id -> topic
        for summary in summaries:
            ids = {}
            for ch in summary.channels.values():
                if (want and ch.topic not in want) or ch.topic in never:
                    continue
                if ch.topic == "/clock" and opts.clock:
                    res.skipped_topics[ch.topic] = "recorded clock replaced by the replay's /clock (use clock=False to replay it)"
                    continue
                if ch.topic not in pubs:
                    sch = summary.schemas.get(ch.schema_id)
                    if ch.message_encoding != "cdr" or sch is None:
                        res.skipped_topics[ch.topic] = f"encoding {ch.message_encoding!r} not replayable"
                        continue
                    try:
                        cls = message_class(sch.name)
                    except Exception as e:
                        res.skipped_topics[ch.topic] = f"type {sch.name} unavailable: {e}"
                        continue
                    pubs[ch.topic] = node.create_publisher(cls, ch.topic, _qos(ch.metadata, opts.lockstep))
                    created.append(pubs[ch.topic])
                    res.published.setdefault(ch.topic, 0)
                ids[ch.id] = ch.topic
            topic_of.append(ids)
        clock_pub = node.create_publisher(Clock, "/clock", 10) if opts.clock else None
        if clock_pub is not None:
            created.append(clock_pub)
        if wait_for:
            end = time.monotonic() + wait_timeout_s
            waiting = [pubs[t] for t in wait_for if t in pubs]
            while time.monotonic() < end and not all(p.get_subscription_count() > 0 for p in waiting):
                time.sleep(0.02)
            time.sleep(0.2)  # the graph sees the reader before the reliable writer has matched it
        topic_names = sorted(pubs)
        t_wall0 = time.monotonic()

        def publish_clock(ns: int):
            _sleep_until(t_wall0 + timing.wall_offset_s(ns))
            m = Clock()
            m.clock.sec, m.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            clock_pub.publish(m)
            res.clock_ticks += 1

        i = 0
        while (timing.passes is None or i < timing.passes) and topic_names:
            for reader, ids in zip(readers, topic_of):
                for _, ch, msg in reader.iter_messages(topics=topic_names, start_time=timing.start_ns,
                                                       end_time=timing.end_ns + 1, log_time_order=True):
                    if stop is not None and stop():
                        return res
                    topic = ids.get(ch.id)
                    if topic is None:
                        continue
                    rt = timing.replay_ns(msg.log_time, i)
                    for ns in timing.clock_ticks(rt):
                        publish_clock(ns)
                    _sleep_until(t_wall0 + timing.wall_offset_s(rt))
                    pubs[topic].publish(msg.data)
                    res.published[topic] += 1
                    if on_message is not None:
                        on_message(topic, msg.log_time, msg.data)
            i += 1
            res.passes = i
    finally:
        for f in files:
            f.close()
        res.wall_s = time.monotonic() - t_wall0
        if own_node:
            node.destroy_node()
        else:  # leave the caller's node as it was
            for p in created:
                node.destroy_publisher(p)
    return res


def _sleep_until(t: float) -> None:
    while True:
        dt = t - time.monotonic()
        if dt <= 0:
            return
        time.sleep(min(dt, 0.05))


def main(argv: list[str] | None = None) -> int:
    """``safemav replay FILE [--rate R] [--loop] [--topics ...] [--start S] [--duration D] ...``"""
    import argparse
    import signal
    import threading
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="safemav replay", description="republish a recording with its timing "
                                 "and drive /clock (nodes with use_sim_time follow it)")
    ap.add_argument("file")
    ap.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--loops", type=int, default=0, help="passes with --loop (0 = forever)")
    ap.add_argument("--topics", default="", help="only these topics (comma separated)")
    ap.add_argument("--exclude", default="", help="never these topics (comma separated)")
    ap.add_argument("--start", type=float, default=0.0, help="start offset into the recording [s]")
    ap.add_argument("--duration", type=float, default=0.0, help="replay only this long [s] (0 = all)")
    ap.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    ap.add_argument("--lockstep", action="store_true", help="as fast as possible, in order")
    ap.add_argument("--wait-for", default="", help="topics that must have a subscriber before starting")
    a = ap.parse_args(argv)
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        res = replay(a.file, ctx, topics=a.topics, exclude=a.exclude, rate=a.rate, loop=a.loop, loops=a.loops,
                     start_offset_s=a.start, duration_s=a.duration, clock=not a.no_clock,
                     lockstep=a.lockstep, wait_for=split_list(a.wait_for), stop=stop.is_set)
    except (OSError, ValueError, P.ParamError) as e:
        print(f"safemav replay: {e}", file=sys.stderr)
        return 2
    finally:
        ctx.try_shutdown()
    print(f"replayed {res.total} messages on {len(res.published)} topics in {res.wall_s:.2f} s "
          f"({res.passes} pass(es), {res.clock_ticks} /clock ticks)")
    for t, r in sorted(res.skipped_topics.items()):
        print(f"  skipped {t}: {r}")
    return 0
