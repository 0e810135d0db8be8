"""Mapping the flight controller's sensor timestamps into the graph's clock (pure).

PX4 stamps HIGHRES_IMU with its own boot time (``time_usec``).  Stamping at receive time makes the
400 Hz samples jitter with the link and, under a simulator's coarse ``/clock``, collide.  Modes:

* ``receive``    — the graph time at reception (no FCU time used);
* ``fcu``        — ``time_usec`` is the graph time (simulation: the emulator runs on the sim clock,
                   as PX4 SITL in lockstep does);
* ``fcu_offset`` — ``time_usec + offset``, the offset being the smallest ``rx_time - time_usec``
                   over a sliding window (the least-delayed sample bounds the transport delay), so
                   stamps stay monotonic and jitter-free; a jump of the FCU clock (reboot) resets it.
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
        self.resets = 0

    def stamp(self, fcu_time_s: float, rx_time_s: float) -> float:
        if self.mode == "receive":
            return rx_time_s
        if self.mode == "fcu":
            return fcu_time_s
        if self._last_fcu is not None and abs(fcu_time_s - self._last_fcu) > self.reset_jump_s:
            self.window.clear()
            self.resets += 1
        self._last_fcu = fcu_time_s
        self.window.append(rx_time_s - fcu_time_s)
        return fcu_time_s + min(self.window)
