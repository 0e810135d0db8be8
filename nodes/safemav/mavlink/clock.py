"""Mapping the flight controller's sensor timestamps into the graph's clock (pure).

PX4 stamps HIGHRES_IMU with its own boot time (``time_usec``).  Stamping at receive time makes the
400 Hz samples jitter with the link and, under a simulator's coarse ``/clock``, collide.  Modes:

* ``receive``    — the graph time at reception (no FCU time used);
* ``fcu``        — ``time_usec`` is the graph time (simulation: the emulator runs on the sim clock,
                   as PX4 SITL in lockstep does);
* ``fcu_offset`` — ``time_usec + offset``, the offset being the smallest ``rx_time - time_usec``
                   over a sliding window (the least-delayed sample bounds the transport delay), so
                   stamps stay monotonic and jitter-free; a jump of the FCU clock (reboot) or of the
                   graph clock (sim time starting) by more than ``reset_jump_s`` resets it.
"""
from __future__ import annotations

from collections import deque

MODES = ("receive", "fcu", "fcu_offset")


class FcuClock:
    def __init__(self, mode: str = "fcu_offset", window: int = 2000, reset_jump_s: float = 1.0):
        if mode not in MODES:
            raise ValueError(f"unknown stamp mode {mode!r} ({', '.join(MODES)})")
        self.mode = mode
        self.window = deque(maxlen=window)
        self.reset_jump_s = reset_jump_s
        self._last_fcu = None
        self._min = 0.0
        self._n_since_min_scan = 0
        self.resets = 0
        self._last: dict[str, tuple[float, float]] = {}   # stream -> (FCU time, stamp) of its last sample

    def stamp(self, fcu_time_s: float, rx_time_s: float, stream: str = "imu") -> float:
        if self.mode == "receive":
            return rx_time_s
        if self.mode == "fcu":
            return fcu_time_s
        offset = rx_time_s - fcu_time_s
        fcu_jump = self._last_fcu is not None and abs(fcu_time_s - self._last_fcu) > self.reset_jump_s
        # the graph clock jumped (sim time started, /clock reset) or the FCU rebooted: start again
        graph_jump = bool(self.window) and abs(offset - self._min) > self.reset_jump_s
        if fcu_jump or graph_jump:
            self.window.clear()
            self.resets += 1
        self._last_fcu = fcu_time_s
        self.window.append(offset)
        self._min = offset if len(self.window) == 1 or offset < self._min else self._min
        if len(self.window) == self.window.maxlen and self._n_since_min_scan >= self.window.maxlen // 4:
            self._min = min(self.window)          # let the oldest minimum age out of the window
            self._n_since_min_scan = 0
        self._n_since_min_scan += 1
        out = fcu_time_s + self._min
        # a newly found smaller delay moves the offset down: a later sample of the same stream never
        # gets a stamp behind an earlier one's (the first samples after start: the first ones waited
        # longest), it gets the earlier one's until the stream's own time has caught up
        last = self._last.get(stream)
        if not (fcu_jump or graph_jump) and last is not None and fcu_time_s >= last[0] and out < last[1]:
            out = last[1]
        self._last[stream] = (fcu_time_s, out)
        return out
