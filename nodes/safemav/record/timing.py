"""Replay timing — a pure core (no rclpy, no clock: the caller passes times in).

Bag time ``t`` (a message's log time, ns) maps to

* the *replay time* published on ``/clock``: ``t + loop_index * period`` (monotonic across loops,
  ``period`` = window length + one clock period), and
* the *wall offset* after the replay start at which it is due:
  ``(t - window_start + loop_index * period) / rate``.

``/clock`` is published every ``clock_period_s`` of replay time between messages (so timers of
nodes with ``use_sim_time`` keep firing through gaps) and at each message's time before the message.
"""
from __future__ import annotations

from dataclasses import dataclass

from safemav.common.params import param


@dataclass(frozen=True)
class ReplayOptions:
    rate: float = param(1.0, gt=0, hi=1000, doc="time scale: 2 = twice as fast as recorded")
    loop: bool = param(False, doc="start again at the end (replay time keeps increasing)")
    loops: int = param(0, lo=0, doc="number of passes when loop is true (0 = forever)")
    start_offset_s: float = param(0.0, lo=0, unit="s", doc="skip this much of the recording's start")
    duration_s: float = param(0.0, lo=0, unit="s", doc="replay only this long (0 = to the end)")
    clock: bool = param(True, doc="publish /clock (rosgraph_msgs/Clock) with the replay time")
    clock_period_s: float = param(0.01, gt=0, hi=10, unit="s", doc="/clock period between messages (replay time)")
    lockstep: bool = param(False, doc="as fast as possible but in order (no sleeping)")
    topics: str = param("", doc="only these topics (comma/space separated; '' = all)")
    exclude: str = param("", doc="never these topics (comma/space separated)")


class ReplayTiming:
    """Window selection and bag-time → (replay time, wall offset) mapping."""

    def __init__(self, opts: ReplayOptions, bag_start_ns: int, bag_end_ns: int):
        self.opts = opts
        self.start_ns = int(bag_start_ns + round(opts.start_offset_s * 1e9))
        end = int(bag_end_ns)
        if opts.duration_s > 0:
            end = min(end, self.start_ns + int(round(opts.duration_s * 1e9)))
        self.end_ns = max(end, self.start_ns)
        self.clock_period_ns = int(round(opts.clock_period_s * 1e9))
        self.period_ns = (self.end_ns - self.start_ns) + self.clock_period_ns
        self._last_clock: int | None = None

    @property
    def passes(self) -> int | None:
        """Number of passes over the window (None = forever)."""
        if not self.opts.loop:
            return 1
        return self.opts.loops or None

    def accept(self, log_ns: int) -> bool:
        return self.start_ns <= log_ns <= self.end_ns

    def replay_ns(self, log_ns: int, loop_index: int = 0) -> int:
        return int(log_ns) + loop_index * self.period_ns

    def wall_offset_s(self, replay_ns: int) -> float:
        """Seconds after the replay start at which replay time ``replay_ns`` is due."""
        if self.opts.lockstep:
            return 0.0
        return (replay_ns - self.start_ns) / 1e9 / self.opts.rate

    def clock_ticks(self, replay_ns: int) -> list[int]:
        """/clock values to publish before a message at ``replay_ns`` (in order, possibly empty).

        The fill-in ticks lie on the ``clock_period`` grid strictly between the last published
        clock and ``replay_ns``; the last value is ``replay_ns`` itself unless it was already sent.
        """
        if not self.opts.clock:
            return []
        last = self._last_clock
        out: list[int] = []
        if last is not None and replay_ns <= last:
            return out
        if last is not None and self.clock_period_ns > 0:
            k0 = (last - self.start_ns) // self.clock_period_ns + 1
            t = self.start_ns + k0 * self.clock_period_ns
            while t < replay_ns:
                out.append(t)
                t += self.clock_period_ns
        out.append(replay_ns)
        self._last_clock = replay_ns
        return out
