"""In-process delivery of the 400 Hz chain of a composed process (the only place that decides it).

Why: on this class of machine (2 cores, rclpy 7.1.6 + Fast DDS) every message that wakes an
executor costs 0.3–1 ms of CPU (DESIGN.md, real-time budget), so the IMU → estimation → NMPC →
allocation → MAVLink chain cost about two cores when each 400 Hz hop went through DDS
(issue 18). rclpy has no intra-process communication (rclcpp has); this module is that piece.

A process built by the launcher may declare ``local_topics``.  For such a topic, the nodes of the
process that subscribe get the message object straight from the publishing node of the same
process, in the publisher's call, on the executor thread: one wake-up per IMU sample for the whole
chain.  The publisher still publishes on DDS, so the recorder, the bridge and every other process
see the topic as before; subscribers of the process create no DDS subscription for it (that is the
point).  Consequences, enforced or reported:

- a local topic needs its publisher in the process (checked once the nodes are built:
  :meth:`LocalBus.check` names the topic); a *second* publisher of a local topic in another process
  would not reach the local subscribers: :meth:`LocalBus.foreign_publishers` counts them, and the
  process reports them on /diagnostics;
- a subscriber must not keep the message object past its callback (copy what it keeps): the
  publisher may reuse it for its next message;
- a publish from another thread (the MAVLink receive thread) is queued and delivered on the executor
  thread, in order, so a node's callbacks never run concurrently; a drain task takes at most
  ``drain_batch`` messages and queues the rest behind the executor's other events (see ``drain``);
- ``mode="inline"`` (SAFEMAV_LOCALBUS=inline) instead delivers such a publish in the publishing
  thread at once, under the bus's process-wide callback lock (``lock``), which the executor's
  callbacks of the process's nodes then hold too (safemav.common.rosnode wraps them). Measured and
  left off: with the whole 400 Hz chain on the MAVLink receive thread, the two threads fought for
  the GIL and the IMU reached the recorder 0.4 s late (p99; hover --realtime crashed once, 0.08 m
  RMSE with a 0.5 ms switch interval, against 0.003-0.03 m queued);
- an exception in one subscriber is counted and logged, and the others still get the message.

Without ``local_topics`` (``ros2 run``, ``--layout split``, tests) nothing changes: plain DDS.
"""
from __future__ import annotations

import queue
import threading
import time
import traceback
from typing import Callable, Iterable

from .cdr import serialize

_CURRENT: "LocalBus | None" = None


def install(bus: "LocalBus | None") -> None:
    """Make ``bus`` the bus of the nodes built from now on in this process (None: no bus)."""
    global _CURRENT
    _CURRENT = bus


def current() -> "LocalBus | None":
    return _CURRENT


class LocalSubscription:
    """What ``create_subscription`` returns for a local topic (no DDS entity behind it).

    ``kind``: ``msg`` (the callback takes the ROS message), ``raw`` (CDR bytes: recorder, bridge) or
    ``adapted`` (the callback takes the topic's native type, ``adapt(msg)`` converts a ROS message to
    it: type adaptation as in REP 2007, e.g. /reference as arrays instead of 100 point messages)."""

    def __init__(self, bus: "LocalBus", topic: str, callback: Callable, node_name: str, kind: str = "msg",
                 adapt: Callable | None = None, msg_type=None):
        self.bus, self.topic_name, self.callback, self.node_name = bus, topic, callback, node_name
        self.kind, self.adapt, self.msg_type = kind, adapt, msg_type

    def take_msg(self, msg, cdr: Callable[[], bytes] | None = None) -> None:
        if self.kind == "msg":
            self.callback(msg)
        elif self.kind == "raw":
            if cdr is None:
                self.callback(serialize(msg))
            else:
                self.callback(cdr())
        else:
            self.callback(self.adapt(msg))

    def take_native(self, native, cdr: Callable[[], bytes]) -> None:
        if self.kind == "adapted":
            self.callback(native)
        elif self.kind == "raw":
            self.callback(cdr())
        else:
            from rclpy.serialization import deserialize_message
            self.callback(deserialize_message(cdr(), self.msg_type))

    def destroy(self) -> None:
        self.bus.unsubscribe(self)


class LocalPublisher:
    """Wraps the node's DDS publisher: publish = DDS publish (when someone outside listens) + delivery
    to this process's subscribers."""

    def __init__(self, bus: "LocalBus", topic: str, dds_publisher):
        self.bus, self.topic_name, self.dds = bus, topic, dds_publisher

    def publish(self, msg) -> None:
        """DDS (when someone outside listens: a DDS write costs 0.1-0.3 ms here) and the local
        subscribers; the message is serialized at most once, for DDS and the raw subscribers
        (recorder, bridge) together."""
        cache: list = []

        def cdr() -> bytes:
            if not cache:
                cache.append(serialize(msg))     # the fast types without rclpy's serializer
            return cache[0]
        if self.dds.get_subscription_count() > 0:
            self.dds.publish(cdr())
        self.bus.deliver(self.topic_name, msg, cdr=cdr)

    def publish_adapted(self, native, to_cdr: Callable[[], bytes]) -> None:
        """Publish the topic's native type: local ``adapted`` subscribers get it as it is, everyone
        else the CDR bytes ``to_cdr()`` makes (once, and only if someone needs them)."""
        cache: list = []

        def cdr() -> bytes:
            if not cache:
                cache.append(to_cdr())
            return cache[0]
        if self.dds.get_subscription_count() > 0:
            self.dds.publish(cdr())
        self.bus.deliver(self.topic_name, (native, cdr), adapted=True)

    def __getattr__(self, name):            # get_subscription_count, handle, destroy, qos_profile, ...
        return getattr(self.dds, name)


def publish_adapted(publisher, native, to_cdr: Callable[[], bytes]) -> None:
    """``publisher.publish_adapted`` for a local topic, else the CDR bytes on DDS (rclpy publishes
    serialized messages as they are)."""
    if isinstance(publisher, LocalPublisher):
        publisher.publish_adapted(native, to_cdr)
    else:
        publisher.publish(to_cdr())


class LocalBus:
    def __init__(self, topics: Iterable[str], log: Callable[[str], None] | None = None, mode: str = "queue",
                 drain_batch: int = 4, drain_budget_s: float = 0.004):
        if mode not in ("inline", "queue"):
            raise ValueError(f"local bus mode {mode!r}: must be inline or queue")
        if not 0.0 <= drain_budget_s <= 1.0:
            raise ValueError(f"drain_budget_s {drain_budget_s!r}: must be in [0, 1] s")
        self.mode = mode
        self.drain_batch = max(1, int(drain_batch))
        self.drain_budget_s = float(drain_budget_s)
        self.age_max_s = 0.0                      # the oldest a queued message was when delivered [s]
        self.late = 0                             # queued messages delivered more than 20 ms after their publish
        self.lock = threading.RLock()             # the process's callback lock (see the module doc)
        self.topics = frozenset(topics)
        self._subs: dict[str, list[LocalSubscription]] = {t: [] for t in self.topics}
        self._pubs: dict[str, int] = {t: 0 for t in self.topics}
        self._owner: int | None = None            # the executor thread (set by attach)
        self._wake: Callable[[], None] | None = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._wake_pending = threading.Event()
        self._log = log or (lambda s: None)
        self.delivered = 0
        self.queued = 0
        self.errors = 0

    # -------------------------------------------------------------- building
    def serves(self, topic: str) -> bool:
        return topic in self.topics

    def publisher(self, topic: str, dds_publisher) -> LocalPublisher:
        self._pubs[topic] += 1
        return LocalPublisher(self, topic, dds_publisher)

    def subscribe(self, topic: str, callback: Callable, node_name: str, kind: str = "msg",
                  adapt: Callable | None = None, msg_type=None) -> LocalSubscription:
        s = LocalSubscription(self, topic, callback, node_name, kind, adapt, msg_type)
        self._subs[topic].append(s)
        return s

    def unsubscribe(self, s: LocalSubscription) -> None:
        if s in self._subs.get(s.topic_name, []):
            self._subs[s.topic_name].remove(s)

    def check(self) -> list[str]:
        """Problems of the built process: local topics that are subscribed here but published nowhere here."""
        return [f"local topic {t} has subscribers here ({', '.join(s.node_name for s in self._subs[t])}) but no "
                f"publisher in this process: remove it from the process's local_topics"
                for t in sorted(self.topics) if self._subs[t] and not self._pubs[t]]

    def local_publishers(self, topic: str) -> int:
        return self._pubs.get(topic, 0)

    def attach(self, wake: Callable[[], None]) -> None:
        """Called on the executor thread before spinning; ``wake()`` must make the executor call
        :meth:`drain` soon (thread-safe)."""
        self._owner = threading.get_ident()
        self._wake = wake

    # -------------------------------------------------------------- delivery
    def deliver(self, topic: str, msg, adapted: bool = False, cdr: Callable[[], bytes] | None = None) -> None:
        """``msg`` to the topic's subscribers here (``(native, cdr)`` when ``adapted``); ``cdr()``, when
        given, returns the message's CDR bytes, made once for every raw subscriber."""
        subs = self._subs.get(topic)
        if not subs:
            return
        if self.mode == "queue" and self._owner is not None and threading.get_ident() != self._owner:
            self._q.put((topic, msg, adapted, cdr, time.monotonic()))
            self.queued += 1
            if not self._wake_pending.is_set():
                self._wake_pending.set()
                if self._wake is not None:
                    self._wake()
            return
        self._call(subs, msg, adapted, cdr)

    def drain(self) -> None:
        """Deliver what other threads published (executor thread): ``drain_batch`` messages, and more while
        the drain has taken less than ``drain_budget_s`` of wall time, then the rest in a new task behind
        whatever the executor has queued meanwhile.

        Why both bounds (issue 18): taking the whole backlog in one task starved the process's DDS
        inputs: the EventsExecutor runs one event per turn, first in, first out, so each DDS message
        (mocap, ground truth, clock: ~400 events a second here) waited for a whole drain, and a loaded
        machine's longer drains left them seconds late. Four messages a turn instead starved the
        queue: each new turn waited 1.4 ms (median; p90 7.6 ms) behind the other events, the turns
        carried fewer messages than the 400 Hz IMU brought, and the 400 Hz chain fell 50-500 ms
        behind the vehicle in realtime_square (a false motor declaration, a crash). A budget of a few
        milliseconds lets a backlog drain while a DDS message still waits one budget at most."""
        self._wake_pending.clear()
        t0 = time.monotonic()
        n = 0
        while n < self.drain_batch or time.monotonic() - t0 < self.drain_budget_s:
            try:
                topic, msg, adapted, cdr, t_put = self._q.get_nowait()
            except queue.Empty:
                return
            n += 1
            age = time.monotonic() - t_put
            if age > self.age_max_s:
                self.age_max_s = age
            if age > 0.02:
                self.late += 1
            self._call(self._subs.get(topic, ()), msg, adapted, cdr)
        if not self._q.empty() and not self._wake_pending.is_set():
            self._wake_pending.set()
            if self._wake is not None:
                self._wake()

    def guard(self, fn: Callable) -> Callable:
        """``fn`` run under the process's callback lock (what every executor callback of the process's
        nodes is wrapped in)."""
        lock = self.lock

        def guarded(*args, **kwargs):
            with lock:
                return fn(*args, **kwargs)
        guarded.__wrapped__ = fn
        return guarded

    def _call(self, subs, msg, adapted: bool = False, cdr: Callable[[], bytes] | None = None) -> None:
        if self.mode == "inline":          # other threads deliver too: hold the process's callback lock
            with self.lock:
                self._call_locked(subs, msg, adapted, cdr)
        else:                              # queue: every delivery is on the executor thread already
            self._call_locked(subs, msg, adapted, cdr)

    def _call_locked(self, subs, msg, adapted: bool, cdr) -> None:
        for s in list(subs):
            try:
                if adapted:
                    s.take_native(*msg)
                else:
                    s.take_msg(msg, cdr)
                self.delivered += 1
            except Exception:  # noqa: BLE001 - one subscriber's bug must not starve the others
                self.errors += 1
                if self.errors <= 5 or self.errors % 1000 == 0:
                    self._log(f"local delivery of {s.topic_name} to {s.node_name} raised "
                              f"({self.errors} so far): {traceback.format_exc()}")

    def foreign_publishers(self, count_publishers: Callable[[str], int]) -> dict[str, int]:
        """Publishers of local topics outside this process (their messages do not reach the local
        subscribers). ``count_publishers`` is a node's ``count_publishers``."""
        out = {}
        for t in sorted(self.topics):
            if self._subs[t]:
                n = count_publishers(t) - self._pubs[t]
                if n > 0:
                    out[t] = n
        return out
