"""Reference trajectories for the mission: waypoint segments with a trapezoidal speed profile and
rate-limited yaw, plus steps (the thesis 4.8.1 jump) — sampled over the controllers' horizon."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from safemav.common.quat import wrap_pi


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
        self.dyaw = wrap_pi(self.yaw1 - self.yaw0)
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
            yaw = wrap_pi(self.yaw0 + math.copysign(frac_t, self.dyaw))
            yaw_rate = math.copysign(self.yaw_rate, self.dyaw) if 0 < tau and frac_t < abs(self.dyaw) else 0.0
        return p, self.dir * v, self.dir * acc, yaw, yaw_rate

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration


class Shifted:
    """A trajectory (or segment) played ``shift_s`` later: sample(t) = inner.sample(t - shift_s)."""

    def __init__(self, inner, shift_s: float):
        self.inner, self.shift_s = inner, float(shift_s)

    @property
    def t_end(self) -> float:
        return self.inner.t_end + self.shift_s

    def sample(self, t: float):
        return self.inner.sample(t - self.shift_s)


class Trajectory:
    """A sequence of segments; before the first / after the last it holds the end points."""

    def __init__(self, segments: Sequence[Segment | Shifted]):
        if not segments:
            raise ValueError("a trajectory needs at least one segment")
        self.segments = list(segments)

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


# ---------------------------------------------------------------------- time-parametrised paths
def _smooth_phase(t, ramp_s: float, cruise_s: float) -> np.ndarray:
    """Path parameter s(t) in [0, ramp_s + cruise_s] with unit cruise rate and smooth (smoothstep
    speed) ramps of ``ramp_s`` at both ends; s'(t) goes 0 → 1 → 0, s''(t) is continuous."""
    t = np.asarray(t, dtype=float)
    if ramp_s <= 0.0:
        return np.clip(t, 0.0, cruise_s)

    def _ramp(x):  # integral of smoothstep 3x^2 - 2x^3 over [0, x]
        return x ** 3 - 0.5 * x ** 4
    tc = np.clip(t, 0.0, None)
    x1 = np.clip(tc / ramp_s, 0.0, 1.0)
    s = ramp_s * _ramp(x1) + np.clip(tc - ramp_s, 0.0, cruise_s)
    x2 = np.clip((tc - ramp_s - cruise_s) / ramp_s, 0.0, 1.0)
    return s + ramp_s * (x2 - _ramp(x2))


class PathSegment:
    """A time-parametrised reference r(t) = f(s(t)) starting at t0: ``f`` maps the path parameter
    (0..length) to positions (n, 3), traversed at ``rate`` per second with smooth ramps of
    ``ramp_s``, after hovering ``settle_s`` at f(0).  Velocities and accelerations are central
    differences of r(t) (exact enough at the 1 ms step used).  Duck-types :class:`Segment`."""

    H = 1e-3

    def __init__(self, t0: float, f, length: float, rate: float, ramp_s: float, settle_s: float,
                 yaw: float = 0.0):
        if not (length > 0 and rate > 0):
            raise ValueError("a path needs a positive length and rate")
        self.t0, self.f, self.length, self.rate = float(t0), f, float(length), float(rate)
        self.ramp_s = max(0.0, min(float(ramp_s), length / rate))   # the ramps cover rate * ramp_s together
        self.settle_s = float(settle_s)
        self.cruise_s = length / rate - self.ramp_s
        self.yaw = float(yaw)
        self.duration = self.settle_s + 2 * self.ramp_s + self.cruise_s
        self.t_move = self.t0 + self.settle_s                        # the path starts moving here
        self.p0 = self.positions(np.array([self.t0]))[0]
        self.p1 = self.positions(np.array([self.t_end + 1.0]))[0]

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def positions(self, t) -> np.ndarray:
        s = self.rate * _smooth_phase(np.asarray(t, float) - self.t_move, self.ramp_s, self.cruise_s)
        return np.asarray(self.f(np.minimum(s, self.length)), dtype=float).reshape(-1, 3)

    def sample(self, t: float):
        h = self.H
        r = self.positions(np.array([t - h, t, t + h]))
        return r[1], (r[2] - r[0]) / (2 * h), (r[2] - 2 * r[1] + r[0]) / (h * h), self.yaw, 0.0

    def max_speed(self, dt: float = 0.02) -> float:
        t = np.arange(self.t0, self.t_end + dt, dt)
        r = self.positions(t)
        return float(np.max(np.linalg.norm(np.diff(r, axis=0), axis=1)) / dt) if len(t) > 1 else 0.0


def wavy_print_path(t0: float, center, radius_m: float = 0.4, wave_m: float = 0.03, lobes: int = 8,
                    layers: int = 10, layer_h_m: float = 0.02, v_max_mps: float = 0.05, ramp_s: float = 5.0,
                    settle_s: float = 5.0, yaw: float = 0.0) -> PathSegment:
    """AABM-like print path (thesis 3.7.2, Fig 3.18): a circle of ``radius_m`` with a radial wave of
    ``lobes`` lobes and amplitude ``wave_m``, rising ``layer_h_m`` per turn for ``layers`` turns,
    starting at center + (radius, 0, 0), speed <= ``v_max_mps`` (2 % margin)."""
    c = np.asarray(center, dtype=float)
    # |dr/dphi| <= this bound, so the angular rate below keeps the speed under v_max
    dmax = math.hypot(radius_m + wave_m, wave_m * lobes) + layer_h_m / (2 * math.pi)
    wdot = 0.98 * v_max_mps / dmax
    total = 2 * math.pi * layers

    def f(ph):
        ph = np.asarray(ph, dtype=float)
        rad = radius_m + wave_m * np.sin(lobes * ph)
        return np.stack([c[0] + rad * np.cos(ph), c[1] + rad * np.sin(ph),
                         c[2] + layer_h_m * ph / (2 * math.pi)], axis=-1)
    return PathSegment(t0, f, total, wdot, ramp_s, settle_s, yaw)


def polyline_path(t0: float, points, v_max_mps: float, ramp_s: float = 2.0, settle_s: float = 0.0,
                  yaw: float = 0.0) -> PathSegment:
    """A polyline through ``points`` (n >= 2, (n, 3)) traversed by arc length at ``v_max_mps``
    (smooth ramps at both ends only: a corner is a velocity kink, give dense points for curves)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(P) < 2:
        raise ValueError("a polyline path needs at least two points")
    d = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    if s[-1] <= 1e-9:
        raise ValueError("a polyline path needs a positive length")

    def f(u):
        u = np.atleast_1d(np.asarray(u, dtype=float))
        return np.stack([np.interp(u, s, P[:, i]) for i in range(3)], axis=-1)
    return PathSegment(t0, f, float(s[-1]), v_max_mps, ramp_s, settle_s, yaw)
