"""Reference trajectories for the mission: waypoint segments with a trapezoidal speed profile and
rate-limited yaw, plus steps (the thesis 4.8.1 jump) — sampled over the controllers' horizon."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Segment:
    """Straight line p0 → p1 starting at t0, trapezoidal speed (v_max, a_max), yaw0 → yaw1 at yaw_rate."""
    t0: float
    p0: np.ndarray
    p1: np.ndarray
    yaw0: float
    yaw1: float
    v_max: float
    a_max: float
    yaw_rate: float
    step: bool = False          # jump at t0 (no smoothing)

    def __post_init__(self):
        self.p0 = np.asarray(self.p0, float)
        self.p1 = np.asarray(self.p1, float)
        d = self.p1 - self.p0
        self.length = float(np.linalg.norm(d))
        self.dir = d / self.length if self.length > 1e-9 else np.zeros(3)
        self.dyaw = wrap(self.yaw1 - self.yaw0)
        L, v, a = self.length, self.v_max, self.a_max
        if self.step or L < 1e-9:
            self.t_acc, self.t_cruise, self.v_peak = 0.0, 0.0, 0.0
        elif L < v * v / a:               # triangular profile
            self.t_acc = math.sqrt(L / a)
            self.t_cruise = 0.0
            self.v_peak = a * self.t_acc
        else:
            self.t_acc = v / a
            self.t_cruise = (L - v * v / a) / v
            self.v_peak = v
        t_pos = 2 * self.t_acc + self.t_cruise
        t_yaw = 0.0 if self.step else abs(self.dyaw) / max(self.yaw_rate, 1e-6)
        self.duration = max(t_pos, t_yaw)
        self.t_pos = t_pos

    def _s(self, tau: float) -> tuple[float, float, float]:
        """Arc length, speed, acceleration at time tau since t0."""
        if self.step:
            return (self.length, 0.0, 0.0) if tau >= 0 else (0.0, 0.0, 0.0)
        a, ta, tc, vp = self.a_max, self.t_acc, self.t_cruise, self.v_peak
        if tau <= 0:
            return 0.0, 0.0, 0.0
        if tau < ta:
            return 0.5 * a * tau * tau, a * tau, a
        if tau < ta + tc:
            return 0.5 * a * ta * ta + vp * (tau - ta), vp, 0.0
        if tau < 2 * ta + tc:
            td = tau - ta - tc
            return 0.5 * a * ta * ta + vp * tc + vp * td - 0.5 * a * td * td, vp - a * td, -a
        return self.length, 0.0, 0.0

    def sample(self, t: float):
        tau = t - self.t0
        s, v, acc = self._s(tau)
        p = self.p0 + self.dir * s
        if self.step:
            yaw = self.yaw1 if tau >= 0 else self.yaw0
            yaw_rate = 0.0
        else:
            frac_t = min(max(tau, 0.0) * self.yaw_rate, abs(self.dyaw))
            yaw = wrap(self.yaw0 + math.copysign(frac_t, self.dyaw))
            yaw_rate = math.copysign(self.yaw_rate, self.dyaw) if 0 < tau and frac_t < abs(self.dyaw) else 0.0
        return p, self.dir * v, self.dir * acc, yaw, yaw_rate

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration


class Trajectory:
    """A sequence of segments; before the first / after the last it holds the end points."""

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise ValueError("a trajectory needs at least one segment")
        self.segments = segments

    @classmethod
    def hold(cls, t0: float, p, yaw: float) -> "Trajectory":
        return cls([Segment(t0, p, p, yaw, yaw, 1.0, 1.0, 1.0)])

    @property
    def t_end(self) -> float:
        return self.segments[-1].t_end

    def sample(self, t: float):
        for seg in self.segments:
            if t < seg.t_end:
                return seg.sample(t)
        return self.segments[-1].sample(t)

    def sample_horizon(self, t0: float, n: int, dt: float):
        """Arrays over t0 + k dt, k = 0..n-1: positions (n,3), velocities, accelerations, yaw (n,), yaw rate (n,)."""
        P = np.empty((n, 3)); V = np.empty((n, 3)); A = np.empty((n, 3)); Y = np.empty(n); W = np.empty(n)
        for k in range(n):
            P[k], V[k], A[k], Y[k], W[k] = self.sample(t0 + k * dt)
        return P, V, A, Y, W


def waypoint_trajectory(t0: float, start, start_yaw: float, waypoints, v_max: float, a_max: float,
                        yaw_rate: float, hold_s: float) -> tuple[Trajectory, list[float]]:
    """Segments start → wp1 → wp2 …, holding hold_s at each; returns the trajectory and the arrival times."""
    segs, arrivals = [], []
    t, p, yaw = t0, np.asarray(start, float), start_yaw
    for wp in waypoints:
        seg = Segment(t, p, wp[:3], yaw, wp[3], v_max, a_max, yaw_rate)
        segs.append(seg)
        arrivals.append(seg.t_end)
        t = seg.t_end + hold_s
        p, yaw = np.asarray(wp[:3], float), wp[3]
        segs.append(Segment(seg.t_end, p, p, yaw, yaw, v_max, a_max, yaw_rate))
        segs[-1].duration = hold_s
    return Trajectory(segs), arrivals
