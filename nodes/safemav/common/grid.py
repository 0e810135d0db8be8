"""Control ticks on a grid of the state's stamps (pure).

The controllers tick when an odometry sample crosses the next multiple of their period: the
simulator's control ticks end on those multiples (and the IMU samples them there), so a controller
computes from the sample at a tick's end and its setpoint releases the next tick.  Stamps are
quantised to µs by MAVLink, hence the 0.1 ms tolerance.
"""
from __future__ import annotations

import math

TOL_S = 1e-4


class StampGrid:
    def __init__(self, period_s: float):
        if not period_s > 0:
            raise ValueError("period_s must be > 0")
        self.period = float(period_s)
        self.t_next: float | None = None
        self.t_last = -math.inf          # stamp of the last tick
        self.jumps = 0                   # times the clock went back (replay, reset)

    def due(self, t: float) -> bool:
        """True if a sample stamped t starts a tick (then the next one is the following multiple).
        The first sample, or one from before the last tick (the clock went back: ``jumped``), puts
        the grid on the next multiple at or after it."""
        self.jumped = self.t_next is not None and t < self.t_last - 1e-6
        if self.t_next is None or self.jumped:
            self.jumps += self.jumped
            self.t_next = math.ceil((t - TOL_S) / self.period) * self.period
        if t >= self.t_next - TOL_S:
            self.t_next = (math.floor((t + TOL_S) / self.period) + 1) * self.period
            self.t_last = t
            return True
        return False
