"""Control allocation with reversible motors (thesis 4.5.3, eq 4.6-4.8, Table 4.2).

u = [Mx, My, Mz, T] (N m, N, body frame B, FLU) is mapped to signed motor thrusts f (N) by

    f*, d* = argmin_{f, d} |A(d) f - u|_W^2 + lambda |f|^2                       (4.7a)
             s.t. f_min(d_i) <= f_i <= f_max(d_i)                                  (4.7b)

solving one box QP per allowed direction pattern d (bit i of the pattern index = motor i
reversed, 0-based motors) and taking the cheapest one that honours the t_hyst hysteresis:
a motor that changed direction less than t_hyst ago may not change again, unless no such
pattern is within ``hyst_eps`` (weighted error) of the global optimum; the threshold is then
halved ``hyst_levels`` times and finally dropped (thesis: "t_hyst can be iteratively
decreased until a good solution is found").  After t_hyst a reversal is still only taken if it
lowers the cost by more than ``switch_margin`` (a band against needless reversals).

Motor failures (``set_failed``) pin f_i = 0 and apply a strategy (thesis 4.6):
  * ``reverse_opposite`` (thesis default): only the motor opposite each failed one may reverse;
  * ``all_bidirectional``: every working motor may reverse;
  * ``drop_yaw``: no reversal, the yaw moment weight becomes ``drop_yaw_weight`` (free heading).
If reversal is not allowed at all (``allow_reversal`` false, or the ESCs are unidirectional)
any failure is handled as ``drop_yaw``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from safemav.common import vehicle as veh
from safemav.common.params import param, section
from safemav.common.vehicle import N_MOTORS, Vehicle

from . import qp

STRATEGIES = ("reverse_opposite", "drop_yaw", "all_bidirectional")
N_PATTERNS = 1 << N_MOTORS
# dirs[p, i] = motor i reversed in pattern p
PATTERN_DIRS = ((np.arange(N_PATTERNS)[:, None] >> np.arange(N_MOTORS)[None, :]) & 1).astype(np.bool_)


_GEOMETRY: dict = {}


def _pattern_geometry(arm_length_m: float, prop) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A(d) (64, 4, 6) of eq 4.8 and the eq 4.7b bounds (64, 6) of every direction pattern; they depend
    on the geometry and the propulsion only (not on the weights or the failures), so they are made once
    per vehicle. Shared: callers copy what they change (not flagged read-only, which numba would compile
    the kernels for again)."""
    key = (float(arm_length_m), float(prop.k_M_pos), float(prop.k_M_neg), float(prop.f_min_pos),
           float(prop.f_max_pos), float(prop.f_min_neg), float(prop.f_max_neg))
    g = _GEOMETRY.get(key)
    if g is None:
        As = np.stack([veh.allocation_matrix(arm_length_m, prop, PATTERN_DIRS[k]) for k in range(N_PATTERNS)])
        bounds = [prop.bounds(PATTERN_DIRS[k]) for k in range(N_PATTERNS)]
        lo = np.stack([b[0] for b in bounds]).astype(float)
        hi = np.stack([b[1] for b in bounds]).astype(float)
        g = _GEOMETRY[key] = (As, lo, hi)
    return g


@dataclass(frozen=True)
class AllocationParams:
    vehicle: Vehicle = section(Vehicle)
    weights: tuple[float, ...] = param(
        [10.0, 10.0, 1.0, 1.0], length=4, gt=0, assumed=True,
        doc="diag of W for [Mx, My, Mz, T] errors (1/(N m)^2, 1/N^2); roll/pitch and thrust over yaw")
    lam: float = param(1e-6, gt=0, hi=1.0, assumed=True, unit="1/N^2",
                       doc="lambda of eq 4.6a: prefers small thrusts, makes every QP strictly convex")
    failure_strategy: str = param("reverse_opposite", choices=STRATEGIES,
                                  doc="motor-failure handling (thesis 4.6; reverse_opposite in 4.8.2)")
    allow_reversal: bool = param(True, doc="motor reversal allowed at all (false on the aerial-writing MAV)")
    healthy_bidirectional: bool = param(
        True, assumed=True, doc="all 64 patterns with no failure (4.5.3); false = positive thrust until a failure")
    hyst_levels: int = param(3, lo=0, hi=10, assumed=True,
                             doc="how many times t_hyst is halved before it is dropped")
    hyst_eps: float = param(1e-3, lo=0, assumed=True,
                            doc="accepted extra weighted error |Af-u|_W^2 of a hysteresis-held pattern")
    switch_margin: float = param(1e-3, lo=0, assumed=True,
                                 doc="cost a reversal must save once t_hyst has passed (hysteresis band)")
    drop_yaw_weight: float = param(1e-4, lo=0, assumed=True, doc="yaw weight once yaw is dropped")
    saturation_tol: float = param(1e-6, gt=0, assumed=True,
                                  doc="weighted error above which the result is flagged saturated")
    zero_thrust_n: float = param(1e-6, gt=0, hi=0.1, assumed=True, unit="N",
                                 doc="|f| below this counts as stopped (no direction needed)")

    def validate(self):
        p = self.vehicle.propulsion
        if not (p.f_min_neg <= p.f_max_neg <= 0.0 <= p.f_min_pos <= p.f_max_pos):
            raise ValueError("need f_min_neg <= f_max_neg <= 0 <= f_min_pos <= f_max_pos")


@dataclass(frozen=True)
class AllocationResult:
    f: np.ndarray              # (6,) signed thrust per motor, N (negative = reversed rotation)
    reversed: np.ndarray       # (6,) bool, commanded direction (a stopped motor keeps its last one)
    pattern: int               # sum(reversed[i] << i)
    cost: float                # |A f - u|_W^2 + lambda |f|^2
    error_w: float             # |A f - u|_W^2
    u_achieved: np.ndarray     # (4,) A(d) f = [Mx, My, Mz, T]
    saturated: bool            # error_w > saturation_tol (u not achievable)
    rejected: bool = False     # input was invalid: this is the previous result
    hysteresis_level: int = 0  # 0 = full t_hyst honoured, hyst_levels+1 = dropped
    hysteresis_held: bool = False  # a cheaper pattern was refused because of the hysteresis
    converged: bool = True
    t: float = float("nan")


def pattern_index(reversed_) -> int:
    return int(sum(int(bool(b)) << i for i, b in enumerate(reversed_)))


class Allocator:
    """Stateful allocator (direction hysteresis, failed motors).  Never raises on bad input."""

    def __init__(self, params: AllocationParams | None = None):
        self.params = params or AllocationParams()
        self._failed = np.zeros(N_MOTORS, dtype=np.bool_)
        self.n_rejected = 0
        self.n_calls = 0
        self.n_not_converged = 0
        self.n_time_resets = 0
        self.n_transition_ticks = 0     # ticks with a motor changing direction (t_reverse_s)
        self._rebuild()
        self._F = np.zeros((N_PATTERNS, N_MOTORS))
        self._cost = np.zeros(N_PATTERNS)
        self._err = np.zeros(N_PATTERNS)
        self._iters = np.zeros(N_PATTERNS, dtype=np.int64)
        # JIT warm-up (or load from the numba cache) here, not in the first control tick
        self.reset()
        self.allocate(np.array([0.1, -0.2, 0.05, self.params.vehicle.hover_thrust_n]), 0.0)
        self.allocate(np.array([3.0, 2.0, 1.0, 60.0]), 0.001)
        qp.solve_box_qp(self._Hs[0], self._Hinvs[0], np.zeros(N_MOTORS), self._lo[0].copy(), self._hi[0].copy(),
                        np.zeros(N_MOTORS))       # the reversal-transition QP (_transition)
        self.n_calls = 0
        self.reset()

    # ------------------------------------------------------------------ configuration
    @property
    def failed(self) -> np.ndarray:
        return self._failed.copy()

    @property
    def effective_strategy(self) -> str:
        if not self._failed.any():
            return "none"
        if not self._rev_ok:
            return "drop_yaw"
        return self.params.failure_strategy

    @property
    def allowed_patterns(self) -> np.ndarray:
        return np.flatnonzero(self._allowed)

    def set_failed(self, i: int, failed: bool = True) -> None:
        """Declare motor i (0-based) failed (f_i = 0) or repaired; applies the strategy."""
        i = int(i)
        if not 0 <= i < N_MOTORS:
            raise IndexError(f"motor index {i} not in 0..{N_MOTORS - 1}")
        self._failed[i] = bool(failed)
        if failed:
            self._dir[i] = False
        self._rebuild()

    def reset(self) -> None:
        """Forget directions, hysteresis timers and the last result (failures are kept)."""
        self._dir = np.zeros(N_MOTORS, dtype=np.bool_)
        self._t_change = np.full(N_MOTORS, -np.inf)
        self._t_last = -np.inf
        self._last = AllocationResult(
            f=np.zeros(N_MOTORS), reversed=np.zeros(N_MOTORS, dtype=bool), pattern=0, cost=0.0,
            error_w=0.0, u_achieved=np.zeros(4), saturated=False, rejected=False, t=float("nan"))

    def _rebuild(self) -> None:
        p = self.params
        v = p.vehicle
        prop = v.propulsion
        self._rev_ok = bool(p.allow_reversal and prop.bidirectional)
        failed = self._failed
        if not failed.any():
            reversible = np.full(N_MOTORS, self._rev_ok and p.healthy_bidirectional)
        elif not self._rev_ok or p.failure_strategy == "drop_yaw":
            reversible = np.zeros(N_MOTORS, dtype=bool)
        elif p.failure_strategy == "reverse_opposite":
            reversible = np.zeros(N_MOTORS, dtype=bool)
            for i in np.flatnonzero(failed):
                reversible[veh.opposite_motor(int(i))] = True
            reversible &= ~failed
        else:
            reversible = ~failed
        W = np.array(p.weights, dtype=float)
        if failed.any() and self.effective_strategy == "drop_yaw":
            W[2] = p.drop_yaw_weight
        self._W = W
        allowed = np.all(~PATTERN_DIRS | reversible[None, :], axis=1)
        As, lo0, hi0 = _pattern_geometry(v.arm_length_m, prop)
        # the 64 pattern QPs at once (a reconfiguration runs in the control chain at the moment of a
        # motor failure: ~0.2 ms here, where the per-pattern loop took 2-9 ms in the real-time graph)
        AtWs = np.ascontiguousarray(np.transpose(As, (0, 2, 1)) * W[None, None, :])
        Hs = AtWs @ As + p.lam * np.eye(N_MOTORS)[None]
        Hinvs = np.linalg.inv(Hs)
        lo, hi = lo0.copy(), hi0.copy()
        lo[:, failed] = 0.0
        hi[:, failed] = 0.0
        self._As, self._Hs, self._Hinvs, self._AtWs = As, Hs, Hinvs, AtWs
        self._lo, self._hi, self._allowed = lo, hi, allowed

    def _transition(self, u: np.ndarray, pick: int, f: np.ndarray, t: float) -> np.ndarray:
        """Motors changing direction (in the last ``t_reverse_s``) give no usable thrust yet: the other
        motors of the chosen pattern make the wrench without them (its QP again with those motors pinned
        at 0), while the reversing motors keep their command in the new direction so that the ESCs do
        reverse. Changes ``f`` in place; returns the thrusts the wrench is made of (the reversing motors at
        0). Without it the allocation counts on a reversing motor from the first tick, although a reversal
        from speed takes 0.25-0.4 s on the simulated ESCs. Added against the five-motor flips of real-time
        showcases (a pitch oscillation with the opposite motor reversing); it measured neutral there and in
        lockstep, so ``hex_bidir.yaml`` leaves it off (t_reverse_s = 0)."""
        t_rev = self.params.vehicle.propulsion.t_reverse_s
        if t_rev <= 0.0:
            return f
        trans = (t - self._t_change < t_rev) & ~self._failed
        if not trans.any():
            return f
        lo, hi = self._lo[pick].copy(), self._hi[pick].copy()
        lo[trans] = hi[trans] = 0.0
        g = -(self._AtWs[pick] @ u)
        x = np.zeros(N_MOTORS)
        qp.solve_box_qp(self._Hs[pick], self._Hinvs[pick], g, lo, hi, x)
        x = np.clip(x, lo, hi)
        f[~trans] = x[~trans]
        self.n_transition_ticks += 1
        return x

    # ------------------------------------------------------------------ the tick
    def solve_all(self, u: np.ndarray):
        """All allowed patterns for u (no hysteresis, no state change): F (64,6), cost, err.

        Disallowed patterns have cost = err = inf.  Used by tests, benchmarks, the admissible set.
        """
        u = np.ascontiguousarray(u, dtype=float)
        F = np.zeros((N_PATTERNS, N_MOTORS))
        cost = np.empty(N_PATTERNS)
        err = np.empty(N_PATTERNS)
        iters = np.empty(N_PATTERNS, dtype=np.int64)
        qp.solve_patterns(u, self._W, self._Hs, self._Hinvs, self._AtWs, self._As, self.params.lam,
                          self._lo, self._hi, self._allowed, F, cost, err, iters)
        return F, cost, err

    def allocate(self, u, t) -> AllocationResult:
        """Signed motor thrusts for u = [Mx, My, Mz, T] at time t (s).

        Invalid u (not 4 finite numbers) or t (not finite) returns the previous result with
        ``rejected=True`` (before any valid call: zero thrust).
        """
        try:
            uu = np.asarray(u, dtype=float)
            tt = float(t)
            bad = uu.shape != (4,) or not math.isfinite(tt) or not np.isfinite(uu).all()
        except (TypeError, ValueError):
            bad = True
        if bad:
            self.n_rejected += 1
            return dataclasses.replace(self._last, rejected=True)
        uu = np.ascontiguousarray(uu)
        self.n_calls += 1
        if tt < self._t_last:            # clock went backwards (sim reset): forget the timers
            self._t_change[:] = -np.inf
            self.n_time_resets += 1
        self._t_last = tt
        p = self.params
        F, cost, err, iters = self._F, self._cost, self._err, self._iters
        qp.solve_patterns(uu, self._W, self._Hs, self._Hinvs, self._AtWs, self._As, p.lam,
                          self._lo, self._hi, self._allowed, F, cost, err, iters)
        age = tt - self._t_change
        pick, level = qp.select_pattern(cost, err, F, PATTERN_DIRS, self._allowed, self._dir, age,
                                        p.vehicle.propulsion.t_hyst_s, p.hyst_levels, p.hyst_eps,
                                        p.zero_thrust_n, 1e-9, p.switch_margin)
        if pick < 0:  # cannot happen (pattern 0 is always allowed); keep the last command
            self.n_rejected += 1
            return dataclasses.replace(self._last, rejected=True)
        f = np.clip(F[pick], self._lo[pick], self._hi[pick])
        moving = np.abs(f) > p.zero_thrust_n
        d = np.where(moving, PATTERN_DIRS[pick], self._dir) & ~self._failed
        changed = d != self._dir
        self._t_change[changed] = tt
        self._dir = d
        conv = bool(iters[pick] < qp.MAX_ITER)
        if not conv:
            self.n_not_converged += 1
        best = int(np.argmin(cost))
        f_model = self._transition(uu, pick, f, tt)
        ua = self._As[pick] @ f_model
        res = AllocationResult(
            f=f, reversed=d.copy(), pattern=pattern_index(d), cost=float(cost[pick]),
            error_w=float(err[pick]), u_achieved=ua, saturated=bool(err[pick] > p.saturation_tol),
            rejected=False, hysteresis_level=int(level),
            hysteresis_held=bool(cost[pick] > cost[best] + 2e-9 * (1.0 + abs(cost[best]))), converged=conv, t=tt)
        self._last = res
        return res
