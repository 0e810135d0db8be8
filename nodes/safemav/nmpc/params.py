"""Parameter schema of the quaternion NMPC (thesis 4.5.2, Table 4.2) and named gain presets.

Only the model (Table 4.2), the discretisation (10 ms × 2 s) and the orientation gain
(Q_q = 5 I "low", 65 I "high", Fig 4.12/4.13) come from the thesis; every other gain and the
input box are assumptions (``assumed=True``) tuned on the closed-loop harness.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from safemav.common import params as P
from safemav.common.params import param, section
from safemav.common.vehicle import Vehicle, allocation_matrix

from .disturbance import DisturbanceParams
from safemav.recovery.policy import RecoveryParams

import numpy as np


@dataclass(frozen=True)
class NmpcWeights:
    """Diagonal weights of eq 4.5 (stage L and terminal Φ).  Errors: eq 4.3."""
    q_r: tuple[float, ...] = param([12.0, 12.0, 15.0], length=3, lo=0, assumed=True, doc="position (1/m^2)")
    q_q: tuple[float, ...] = param([5.0, 5.0, 5.0], length=3, lo=0,
                                   doc="orientation, vector part of q_ref^-1 ⊗ q (thesis low gain 5, high 65)")
    q_v: tuple[float, ...] = param([1.0, 1.0, 1.0], length=3, lo=0, assumed=True, doc="velocity (s^2/m^2)")
    q_w: tuple[float, ...] = param([0.2, 0.2, 0.2], length=3, lo=0, assumed=True, doc="body rate (s^2/rad^2)")
    r_u: tuple[float, ...] = param([1.0, 1.0, 1.0, 0.02], length=4, lo=0, assumed=True,
                                   doc="input [Mx, My, Mz, T] deviation from u_ff (1/(N m)^2, 1/N^2)")
    qN_r: tuple[float, ...] = param([12.0, 12.0, 15.0], length=3, lo=0, assumed=True)
    qN_q: tuple[float, ...] = param([5.0, 5.0, 5.0], length=3, lo=0, assumed=True)
    qN_v: tuple[float, ...] = param([1.0, 1.0, 1.0], length=3, lo=0, assumed=True)
    qN_w: tuple[float, ...] = param([0.2, 0.2, 0.2], length=3, lo=0, assumed=True)


@dataclass(frozen=True)
class NmpcSolver:
    """Real-time iteration + HPIPM options."""
    scheme: str = param("rti_hpipm", choices=["rti_hpipm"], doc="one Gauss-Newton QP per tick")
    qp_mode: str = param("speed_abs", choices=["speed_abs", "speed", "balance", "robust"])
    qp_iter_max: int = param(30, lo=1, hi=500)
    qp_tol: float = param(1e-4, gt=0, lt=1)
    qp_mu0: float = param(100.0, gt=0, doc="initial barrier parameter (1 needs fewer IPM iterations on the step, 100 recovered more large-tilt starts)")
    n_cond: int = param(40, lo=0, hi=10000, doc="partial condensing into this many blocks (0 = none)")
    ric_alg: int = param(0, choices=[0, 1], doc="0 classical Riccati, 1 square-root")
    hpipm_dir: str = param("auto", doc="'auto' (AVX2 build if installed, see safemav.nmpc.backend), 'casadi' "
                                        "(bundled generic build) or a prefix with lib/libhpipm.so, "
                                        "lib/libblasfeo.so, include/hpipm")
    max_sqp_iter: int = param(1, lo=1, hi=50, doc="Gauss-Newton iterations per tick (1 = pure RTI)")
    sqp_step_tol: float = param(1e-2, gt=0, doc="stop the extra iterations when max |step| is below this")
    sqp_time_budget: float = param(0.5, gt=0, hi=1, doc="extra iterations only while elapsed < this × deadline")
    warm_start: str = param("shift", choices=["shift", "keep"], doc="initial guess for the next tick")


@dataclass(frozen=True)
class NmpcParams:
    vehicle: Vehicle = section(Vehicle)
    horizon_steps: int = param(200, lo=2, hi=2000, doc="N (thesis: 2 s / 10 ms)")
    dt_s: float = param(0.01, gt=0, hi=0.5, unit="s", doc="uniform step, or the first step of a geometric grid")
    time_grid: str = param("uniform", choices=["uniform", "geometric"],
                           doc="geometric: steps grow from dt_s so that they sum to horizon_s")
    horizon_s: float = param(2.0, gt=0, hi=20, unit="s", doc="used by the geometric grid only")
    weights: NmpcWeights = section(NmpcWeights)
    # 4-D box approximation of the admissible input set (thesis 4.8.1: "approximated as a 4D
    # hyperrectangle").  ASSUMED numbers; every corner of the default box is feasible for the six
    # bidirectional motors of Table 4.2 at arm length 0.26 m (checked in tests), not for
    # unidirectional ones (use the "unidirectional" preset there).
    u_min: tuple[float, ...] = param([-1.2, -1.2, -0.15, 5.0], length=4, assumed=True,
                                     unit="N m, N m, N m, N")
    u_max: tuple[float, ...] = param([1.2, 1.2, 0.15, 35.0], length=4, assumed=True,
                                     unit="N m, N m, N m, N")
    max_q_lead_rad: float = param(1.5, gt=0, hi=3.1416, unit="rad", assumed=True,
                                  doc="orientation reference may lead the current attitude by at most this "
                                      "(avoids the zero gradient of eq 4.3d at 180 deg)")
    deadline_ms: float = param(10.0, gt=0, hi=1000, unit="ms", doc="overrun -> fallback")
    solver: NmpcSolver = section(NmpcSolver)
    disturbance: DisturbanceParams = section(DisturbanceParams)   # offset-free NMPC (issue 19)

    def validate(self):
        if any(lo >= hi for lo, hi in zip(self.u_min, self.u_max)):
            raise ValueError("u_min must be < u_max element-wise")
        if not (self.u_min[3] < self.vehicle.hover_thrust_n < self.u_max[3]):
            raise ValueError("hover thrust m g must lie strictly inside [u_min[3], u_max[3]]")
        if self.time_grid == "geometric" and self.dt_s * self.horizon_steps > self.horizon_s + 1e-12:
            raise ValueError("geometric grid needs dt_s * horizon_steps <= horizon_s")

    # ------------------------------------------------------------------ helpers
    def time_steps(self) -> np.ndarray:
        """(N,) step lengths of the prediction grid."""
        N, h0 = self.horizon_steps, self.dt_s
        if self.time_grid == "uniform":
            return np.full(N, h0)
        T = self.horizon_s
        if abs(N * h0 - T) < 1e-12:
            return np.full(N, h0)
        # solve sum_{k<N} h0 g^k = T for g > 1 (bisection)
        lo, hi = 1.0, 2.0
        while h0 * (hi ** N - 1) / (hi - 1) < T:
            hi *= 2
        for _ in range(200):
            g = 0.5 * (lo + hi)
            if h0 * (g ** N - 1) / (g - 1) < T:
                lo = g
            else:
                hi = g
        g = 0.5 * (lo + hi)
        h = h0 * g ** np.arange(N)
        return h * (T / h.sum())


# ------------------------------------------------------------------ presets

# Gains decide the control mode (thesis 4.5.2 / 4.6): the same NMPC becomes a position, attitude,
# rate or mixed controller.  Values are flat overrides of NmpcParams keys.
PRESETS: dict[str, dict] = {
    # full pose: position + orientation (thesis low orientation gain Q_q = 5 I)
    "position": {},
    # thesis high orientation gain Q_q = 65 I (Fig 4.13: yaw step by a half flip)
    "position_high_q": {"weights.q_q": [65.0, 65.0, 65.0], "weights.qN_q": [65.0, 65.0, 65.0]},
    # position with free heading: zero yaw gain (thesis 4.6, motor failure without reversible motors)
    "position_free_yaw": {"weights.q_q": [5.0, 5.0, 0.0], "weights.qN_q": [5.0, 5.0, 0.0]},
    # attitude + collective thrust tracking (position/velocity free)
    "attitude": {"weights.q_r": [0.0, 0.0, 0.0], "weights.qN_r": [0.0, 0.0, 0.0],
                 "weights.q_v": [0.0, 0.0, 0.0], "weights.qN_v": [0.0, 0.0, 0.0],
                 "weights.q_q": [40.0, 40.0, 20.0], "weights.qN_q": [40.0, 40.0, 20.0],
                 "weights.r_u": [1.0, 1.0, 1.0, 1.0]},
    # body-rate + thrust tracking
    "rate": {"weights.q_r": [0.0, 0.0, 0.0], "weights.qN_r": [0.0, 0.0, 0.0],
             "weights.q_v": [0.0, 0.0, 0.0], "weights.qN_v": [0.0, 0.0, 0.0],
             "weights.q_q": [0.0, 0.0, 0.0], "weights.qN_q": [0.0, 0.0, 0.0],
             "weights.q_w": [5.0, 5.0, 5.0], "weights.qN_w": [5.0, 5.0, 5.0],
             "weights.r_u": [1.0, 1.0, 1.0, 1.0]},
    # same 2 s horizon with 40 geometrically growing steps (first 10 ms): ~1/3 of the solve time,
    # same closed-loop step response in the harness
    "position_geometric40": {"time_grid": "geometric", "horizon_steps": 40, "solver.n_cond": 0},
    # input box every corner of which six unidirectional motors (Table 4.2) can produce
    "unidirectional": {"u_min": [-0.8, -0.8, -0.1, 8.0], "u_max": [0.8, 0.8, 0.1, 36.0]},
    # mixed: altitude + attitude (horizontal position free), e.g. manual-assisted flight
    "mixed_altitude_attitude": {"weights.q_r": [0.0, 0.0, 15.0], "weights.qN_r": [0.0, 0.0, 15.0],
                                "weights.q_v": [0.0, 0.0, 1.0], "weights.qN_v": [0.0, 0.0, 1.0],
                                "weights.q_q": [40.0, 40.0, 20.0], "weights.qN_q": [40.0, 40.0, 20.0]},
}


def preset(name: str, **overrides) -> NmpcParams:
    """NmpcParams for a named preset; ``overrides`` are flat keys with '.' written as '__'."""
    if name not in PRESETS:
        raise ValueError(f"unknown NMPC preset {name!r}; known: {', '.join(PRESETS)}")
    flat = {k: (v, f"preset:{name}") for k, v in PRESETS[name].items()}
    for k, v in overrides.items():
        flat[k.replace("__", ".")] = (v, "override")
    return P.build(NmpcParams, flat)


def default_params() -> NmpcParams:
    return P.build(NmpcParams, {})


def box_corners_feasible(p: NmpcParams, bidirectional: bool | None = None) -> bool:
    """Are all 16 corners of the input box producible by the 6 motors within their thrust limits?

    Unidirectional: exact LP with A(d=0).  Bidirectional: each motor may use its normal
    ([f_min+, f_max+], k_M+) and inverted ([f_min-, f_max-], k_M-) range, an LP relaxation of the
    64 direction patterns of eq 4.7 (it also admits mixtures of the two ranges).
    """
    from scipy.optimize import linprog

    v = p.vehicle
    prop = v.propulsion
    bid = prop.bidirectional if bidirectional is None else bidirectional
    A = allocation_matrix(v.arm_length_m, prop, [False] * 6)
    bounds = [(prop.f_min_pos, prop.f_max_pos)] * 6
    if bid:
        A = np.hstack([A, allocation_matrix(v.arm_length_m, prop, [True] * 6)])
        bounds += [(prop.f_min_neg, prop.f_max_neg)] * 6
    for bits in range(16):
        u = np.array([p.u_max[i] if (bits >> i) & 1 else p.u_min[i] for i in range(4)])
        r = linprog(np.zeros(A.shape[1]), A_eq=A, b_eq=u, bounds=bounds, method="highs")
        if r.status != 0:
            return False
    return True


def derive_input_box(vehicle, t_min: float, t_max: float, mz_max: float,
                     bidirectional: bool | None = None, tol: float = 1e-3):
    """Largest symmetric roll/pitch moment bound a such that every corner of
    [-a,-a,-mz_max,t_min] .. [a,a,mz_max,t_max] is feasible (see box_corners_feasible).
    Returns (u_min, u_max) lists, or None if even a = 0 is infeasible."""
    from safemav.common.params import build

    def ok(a):
        p = build(NmpcParams, {"u_min": ([-a, -a, -mz_max, t_min], "derive"),
                               "u_max": ([a, a, mz_max, t_max], "derive")})
        p = dataclasses.replace(p, vehicle=vehicle)
        return box_corners_feasible(p, bidirectional)

    if not ok(1e-6):
        return None
    lo, hi = 1e-6, 10.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return [-lo, -lo, -mz_max, t_min], [lo, lo, mz_max, t_max]


def with_(p, **changes):
    """dataclasses.replace that re-validates (nested keys with '__')."""
    flat = {k: (v, "replace") for k, v in P.to_flat(p).items()}
    for k, v in changes.items():
        flat[k.replace("__", ".")] = (v, "replace")
    return P.build(type(p), flat)


__all__ = ["NmpcParams", "NmpcWeights", "NmpcSolver", "PRESETS", "preset", "default_params",
           "box_corners_feasible", "derive_input_box", "with_"]
_ = dataclasses


# the node's schema (what params/controllers/nmpc.yaml holds): pure, so that harnesses and other plants load
# the shipped files without ROS (issue 20)
@dataclass(frozen=True)
class NmpcNodeParams(NmpcParams):
    rate_hz: float = param(100.0, gt=0, hi=1000, unit="Hz")
    state_timeout_s: float = param(0.1, gt=0, hi=5, unit="s", doc="older odometry → stop commanding")
    path_rate_hz: float = param(10.0, gt=0, hi=100, unit="Hz")
    delay_compensation_s: float = param(0.0, lo=0, hi=0.05, unit="s", assumed=True,
                                        doc="expected time from the state's stamp until the command acts "
                                            "(link to the flight controller, its mixer step): the NMPC starts "
                                            "from the state predicted that far with the command in force")
    tick_deadline_ms: float = param(10.0, gt=0, hi=1000, unit="ms",
                                    doc="a solve longer than this is a deadline miss (counted, reported)")
    stale_skip_s: float = param(0.0, lo=0, hi=1, unit="s",
                                doc="a tick whose state is older than this on the graph clock when it is taken "
                                    "(the process fell behind the vehicle and works through a backlog) is "
                                    "skipped, at most max_stale_skips in a row: the next command comes from a "
                                    "newer state and the backlog drains; 0 (the default): never skip. Off: "
                                    "beside a busy process (ci-under-load) 0.025 s dropped 22 % of the ticks "
                                    "of realtime_square, and its own effect was not measured apart from the "
                                    "local bus's drain budget (issue 18)")
    max_stale_skips: int = param(4, lo=0, hi=50, doc="stale ticks skipped in a row at most: then a tick is "
                                                      "solved whatever its state's age")
    age_compensation_max_s: float = param(0.05, lo=0, hi=0.2, unit="s",
                                          doc="a tick's state already this old on the graph clock when the tick "
                                              "starts (the process behind the vehicle) is predicted that much "
                                              "further too, up to this; 0: delay_compensation_s only")
    recovery: RecoveryParams = section(RecoveryParams)
