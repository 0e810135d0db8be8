"""Quaternion NMPC core (thesis 4.5.1–4.5.2, eq 4.1–4.5, Table 4.2): pure, no ROS, no clock.

x = [r_WB (3), q_WB xyzw (4), v_WB (3), w_B (3)], u = [M_B (3) N m, T N].  World ENU, body FLU.
Scheme: multiple shooting, Gauss-Newton, one HPIPM QP per call (real-time iteration) with a
shifted warm start; the QP lives in the 12-D tangent space (q = q̄ ⊗ Exp(δθ), thesis 4.5.2).

Per tick either ``solve(x0, ref)`` (does everything, shifts the warm start itself), or the split
RTI: ``feedback(x0)`` as soon as the state arrives, then ``prepare(ref)`` for the next tick.
``shift()`` is only for skipping a tick without solving.  Gains, input box and model mass/inertia
can be changed at run time (``set_weights``, ``set_input_bounds``, ``set_model``) without
recompiling: all of them are per-stage parameters of the generated code.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numba import njit

from safemav.common import quat
from safemav.common.vehicle import G

from . import backend
from . import model as M
from .params import NmpcParams, NmpcWeights
from .rti import MultipleShootingRTI, QpOptions

NX, NU = M.NX, M.NU
# per-stage parameter vector layout
I_R, I_Q, I_V, I_W, I_U = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13), slice(13, 17)
I_WR, I_WQ, I_WV, I_WW, I_WU = slice(17, 20), slice(20, 23), slice(23, 26), slice(26, 29), slice(29, 33)
I_DT, I_MASS, I_J = 33, 34, slice(35, 38)
I_FD, I_MD = slice(38, 41), slice(41, 44)      # external force (world, N) and moment (body, N m): issue 19
NP = 44


def build_problem():
    """CasADi functions of the quaternion NMPC (independent of parameter values: those are in p)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    dx = ca.SX.sym("dx", M.NDX)
    x1 = ca.SX.sym("x1", NX)
    dyn = ca.Function("dyn", [x, u, p], [M.ca_rk4(x, u, p[I_DT], p[I_MASS], p[I_J], f_W=p[I_FD], m_B=p[I_MD])])
    q, qr = x[3:7], p[I_Q]
    e_q = ca_vec(M.ca_qmul(M.ca_qconj(qr), q))                  # eq 4.3d (vector part)
    C_BBr = M.ca_qmat(q).T @ M.ca_qmat(qr)
    e_w = x[10:13] - C_BBr @ p[I_W]                              # eq 4.3c
    e = ca.vertcat(x[0:3] - p[I_R], e_q, x[7:10] - p[I_V], e_w)  # eq 4.3a,b
    w_x = ca.vertcat(p[I_WR], p[I_WQ], p[I_WV], p[I_WW])
    stage = ca.Function("res", [x, u, p], [ca.vertcat(e, u - p[I_U]), ca.vertcat(w_x, p[I_WU])])
    term = ca.Function("resN", [x, p], [e, w_x])
    plus = ca.Function("plus", [x, dx], [M.ca_plus(x, dx)])
    minus = ca.Function("minus", [x1, x], [M.ca_minus(x1, x)])
    return dyn, stage, term, plus, minus


def ca_vec(q):
    return q[0:3]


# ------------------------------------------------------------------ references and solutions

def tilt_for_force(q: np.ndarray, T: np.ndarray, f_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orientations (K, 4) and thrusts (K,) that produce T z_B(q) - f_W: the thrust vector that balances
    an external force f_W (N, world) too. Each q is turned by the smallest rotation (about z_B x n) that
    takes its z_B onto the new thrust direction n, so the yaw reference is kept.

    A numba kernel (row by row): in numpy, on the horizon's 21-51 rows, it took 100 µs of every 100 Hz
    tick (issue 18); ``tests/unit/test_nmpc_disturbance.py`` keeps it equal to the array form."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    T = np.ascontiguousarray(T, dtype=np.float64)
    f = np.ascontiguousarray(f_W, dtype=np.float64).reshape(3)
    q_out = np.empty_like(q)
    T_out = np.empty_like(T)
    _tilt_rows(q, T, f, q_out, T_out)
    return q_out, T_out


@njit(cache=True)
def _tilt_rows(q, T, f, q_out, T_out):
    for i in range(q.shape[0]):
        qx, qy, qz, qw = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        zx, zy, zz = 2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)
        tx, ty, tz = T[i] * zx - f[0], T[i] * zy - f[1], T[i] * zz - f[2]
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        inv = 1.0 / max(tn, 1e-9)
        nx, ny, nz = tx * inv, ty * inv, tz * inv
        ax, ay, az = zy * nz - zz * ny, zz * nx - zx * nz, zx * ny - zy * nx     # z x n
        sn = math.sqrt(ax * ax + ay * ay + az * az)
        half = 0.5 * math.atan2(sn, zx * nx + zy * ny + zz * nz)
        k = math.sin(half) / max(sn, 1e-12) if sn > 1e-12 else 0.5
        px, py, pz, pw = ax * k, ay * k, az * k, math.cos(half)                   # dq, then dq * q
        q_out[i, 0] = pw * qx + px * qw + py * qz - pz * qy
        q_out[i, 1] = pw * qy - px * qz + py * qw + pz * qx
        q_out[i, 2] = pw * qz + px * qy - py * qx + pz * qw
        q_out[i, 3] = pw * qw - px * qx - py * qy - pz * qz
        T_out[i] = tn


def warmup() -> None:
    """Compile (or load from numba's cache) the kernels of the on-line path now, not in a tick."""
    tilt_for_force(np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([1.0]), np.zeros(3))


def limit_lead(q0: np.ndarray, q_ref: np.ndarray, max_lead_rad: float) -> np.ndarray:
    """Rows of q_ref moved towards q0 so that no row is more than max_lead_rad from q0."""
    # fast path: cos(angle/2) = |q0 · q_k|
    if np.min(np.abs(q_ref @ q0)) >= math.cos(0.5 * max_lead_rad):
        return q_ref
    q0c = np.array([-q0[0], -q0[1], -q0[2], q0[3]])
    d = quat.multiply_rows(np.broadcast_to(q0c, q_ref.shape), q_ref)
    d = np.where(d[:, 3:4] < 0, -d, d)
    n = np.linalg.norm(d[:, :3], axis=1)
    ang = 2.0 * np.arctan2(n, d[:, 3])
    over = ang > max_lead_rad
    if not np.any(over):
        return q_ref
    out = q_ref.copy()
    axis = d[over, :3] / n[over, None]
    h = 0.5 * max_lead_rad
    dl = np.concatenate([axis * math.sin(h), np.full((axis.shape[0], 1), math.cos(h))], axis=1)
    out[over] = quat.multiply_rows(np.broadcast_to(q0, dl.shape), dl)
    return out


@dataclass
class NmpcReference:
    """Full-state references over the horizon (world ENU / body FLU, SI).

    r (N+1, 3) m, q (N+1, 4) xyzw, v (N+1, 3) m/s, w (N+1, 3) rad/s in the reference body frame,
    u_ff (N, 4) feed-forward [M_B, T] (N m, N).
    """
    r: np.ndarray
    q: np.ndarray
    v: np.ndarray
    w: np.ndarray
    u_ff: np.ndarray

    @staticmethod
    def hover(r, yaw: float, params: NmpcParams) -> "NmpcReference":
        N = params.horizon_steps
        r = np.asarray(r, dtype=float).reshape(3)
        return NmpcReference(r=np.tile(r, (N + 1, 1)), q=np.tile(quat.from_yaw(yaw), (N + 1, 1)),
                             v=np.zeros((N + 1, 3)), w=np.zeros((N + 1, 3)),
                             u_ff=np.tile([0.0, 0.0, 0.0, params.vehicle.hover_thrust_n], (N, 1)))

    @staticmethod
    def from_samples(t0: float, times, r, params: NmpcParams, q=None, v=None, w=None,
                     u_ff=None) -> "NmpcReference":
        """Interpolate a sampled trajectory (times (K,), r (K,3), optional q (K,4), v, w (K,3),
        u_ff (K,4)) at the prediction grid t0 + [0, h0, h0+h1, ...]; held beyond the last sample.
        Missing v is finite-differenced from r; missing q is level with zero yaw; missing w is 0;
        missing u_ff is hover thrust tilted-free [0, 0, 0, m g].

        Every given column is interpolated in one gather (np.interp per column, as before, cost more
        than the QP in the 100 Hz tick: issue 18); the results are np.interp's."""
        times = np.asarray(times, dtype=float)
        tg = t0 + _grid_offsets(params)
        r = np.asarray(r, dtype=float)
        K = len(times)
        cols = [r]
        if v is None:
            cols.append(np.gradient(r, times, axis=0) if K > 1 else np.zeros_like(r))
        else:
            cols.append(np.asarray(v, dtype=float))
        if q is not None:
            qa = np.asarray(q, dtype=float)
            if K > 1:                            # make the samples sign-continuous (each as its predecessor)
                d = np.einsum("ij,ij->i", qa[1:], qa[:-1])
                s = np.concatenate([[1.0], np.cumprod(np.where(d < 0, -1.0, 1.0))])
                qa = qa * s[:, None]
            cols.append(qa)
        if w is not None:
            cols.append(np.asarray(w, dtype=float))
        if u_ff is not None:
            cols.append(np.asarray(u_ff, dtype=float))
        A = np.concatenate(cols, axis=1)
        if K > 1:
            i0, i1, wt = _interp_plan(times, tg)
            G = A[i0] + wt * (A[i1] - A[i0])
        else:
            G = np.repeat(A, len(tg), axis=0)
        R, V = G[:, 0:3], G[:, 3:6]
        j = 6
        if q is None:
            Q = np.tile(quat.IDENTITY, (len(tg), 1))
        else:
            Q = G[:, j:j + 4]
            Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
            j += 4
        if w is None:
            W = np.zeros_like(R)
        else:
            W = G[:, j:j + 3].copy()
            j += 3
        if u_ff is None:
            UF = np.tile([0.0, 0.0, 0.0, params.vehicle.hover_thrust_n], (len(tg) - 1, 1))
        else:
            UF = G[:-1, j:j + 4].copy()
        return NmpcReference(R.copy(), Q, V.copy(), W, UF)

    def check(self, N: int) -> str | None:
        """None if well-formed for horizon N, else a short reason."""
        for name, n, m in (("r", N + 1, 3), ("q", N + 1, 4), ("v", N + 1, 3), ("w", N + 1, 3),
                           ("u_ff", N, 4)):
            a = getattr(self, name, None)
            if not isinstance(a, np.ndarray) or a.shape != (n, m):
                return f"ref.{name} must have shape ({n}, {m})"
            if not np.all(np.isfinite(a)):
                return f"ref.{name} has NaN/Inf"
        if np.any(np.linalg.norm(self.q, axis=1) < 0.5):
            return "ref.q rows must be (near-)unit quaternions"
        return None


@dataclass
class NmpcSolution:
    u0: np.ndarray                 # (4,) [M_B, T] to apply now (inside [u_min, u_max])
    X: np.ndarray                  # (N+1, 13) predicted states
    U: np.ndarray                  # (N, 4) predicted inputs
    status: str                    # "success", "max_iter", or the fallback reason
    solve_time_ms: float           # wall time of solve() (process clock)
    qp_iterations: int
    cost: float                    # cost of eq 4.4a at the linearisation point
    fallback: bool
    t_lin_ms: float = 0.0          # stage linearisation (codegen) part
    t_qp_ms: float = 0.0           # HPIPM part (incl. partial condensing)
    consecutive_fallbacks: int = 0
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N+1,) grid times from now


_GRID: dict = {}


def _grid_offsets(params: NmpcParams) -> np.ndarray:
    """[0, h0, h0+h1, ...] of the prediction grid, computed once per parameter set (the non-uniform
    grid's bisection took 80 µs a tick)."""
    key = (params.horizon_steps, params.dt_s, params.horizon_s, params.time_grid)
    g = _GRID.get(key)
    if g is None:
        g = _GRID[key] = np.concatenate([[0.0], np.cumsum(params.time_steps())])
        g.flags.writeable = False
    return g


def _interp_plan(t: np.ndarray, t_new: np.ndarray):
    """Indices/weights so that a[i0]*(1-w) + a[i1]*w linearly interpolates rows at t_new (held at ends)."""
    tn = np.clip(t_new, t[0], t[-1])
    i1 = np.clip(np.searchsorted(t, tn, side="right"), 1, len(t) - 1)
    i0 = i1 - 1
    w = np.clip((tn - t[i0]) / (t[i1] - t[i0]), 0.0, 1.0)
    return i0, i1, w[:, None]


class Nmpc:
    """Quaternion NMPC.  ``solve`` never raises on bad numbers; the constructor validates."""

    def __init__(self, params: NmpcParams):
        if not isinstance(params, NmpcParams):
            raise TypeError("params must be an NmpcParams")
        params.validate()
        warmup()
        self.p = params
        self.N = N = params.horizon_steps
        s = params.solver
        dyn, stage, term, plus, minus = build_problem()
        hp_dir, self.backend = backend.resolve(s.hpipm_dir)
        self.rti = MultipleShootingRTI("safemav_nmpc_quat", dyn, stage, term, N, plus=plus, minus=minus,
                                       qp=QpOptions(n_cond=s.n_cond, mode=s.qp_mode, iter_max=s.qp_iter_max,
                                                    tol=s.qp_tol, mu0=s.qp_mu0, ric_alg=s.ric_alg,
                                                    hpipm_dir=hp_dir))
        self.build_info = self.rti.build
        if self.rti.hpipm_prefix != hp_dir:  # another build was already loaded in this process
            self.backend = ("casadi-bundled (blasfeo generic)" if not self.rti.hpipm_prefix
                            else f"haswell ({self.rti.hpipm_prefix}, already loaded)")
        self.h = params.time_steps()
        self.times = np.concatenate([[0.0], np.cumsum(self.h)])
        self.lbu = np.ascontiguousarray(np.tile(params.u_min, (N, 1)), dtype=float)
        self.ubu = np.ascontiguousarray(np.tile(params.u_max, (N, 1)), dtype=float)
        self.u_min = np.array(params.u_min)
        self.u_max = np.array(params.u_max)
        Pm = np.zeros((N + 1, NP))
        self.P = Pm
        # the gains are per 10 ms-step of eq 4.5b; on a non-uniform grid a stage stands for h_k of the
        # cost integral, so set_weights scales its weights by h_k / dt_s (uniform grid: unchanged)
        self.set_weights(params.weights)
        Pm[:N, I_DT] = self.h
        Pm[:, I_MASS] = params.vehicle.mass_kg
        Pm[:, I_J] = params.vehicle.inertia_kgm2
        self.u_hover = np.array([0.0, 0.0, 0.0, params.vehicle.hover_thrust_n])
        self.f_dist, self.m_dist = np.zeros(3), np.zeros(3)
        self._shift_x = _interp_plan(self.times, self.times + params.dt_s)
        self._shift_u = _interp_plan(self.times[:-1], self.times[:-1] + params.dt_s)
        self.X = np.zeros((N + 1, NX))
        self.U = np.zeros((N, NU))
        self._Xw = np.zeros_like(self.X)
        self._Uw = np.zeros_like(self.U)
        self._prepared = False
        self._prep_ref: NmpcReference | None = None
        self.reset()

    # ------------------------------------------------------------------ run-time changes (no rebuild)
    def set_weights(self, w: NmpcWeights) -> None:
        """Switch gains (e.g. to another preset's weights) without recompiling."""
        if not isinstance(w, NmpcWeights):
            raise TypeError("weights must be an NmpcWeights")
        N, Pm = self.N, self.P
        Pm[:N, I_WR], Pm[:N, I_WQ], Pm[:N, I_WV], Pm[:N, I_WW], Pm[:N, I_WU] = \
            w.q_r, w.q_q, w.q_v, w.q_w, w.r_u
        Pm[:N, 17:33] *= (self.h / self.p.dt_s)[:, None]
        Pm[N, I_WR], Pm[N, I_WQ], Pm[N, I_WV], Pm[N, I_WW] = w.qN_r, w.qN_q, w.qN_v, w.qN_w
        Pm[N, I_WU] = 0.0

    def set_input_bounds(self, u_min, u_max) -> None:
        """New 4-D input box (e.g. the reduced admissible set after a motor failure, thesis 4.6)."""
        lo, hi = np.asarray(u_min, dtype=float).reshape(4), np.asarray(u_max, dtype=float).reshape(4)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError("input bounds must be finite with u_min < u_max")
        self.u_min, self.u_max = lo, hi
        self.lbu[:] = lo
        self.ubu[:] = hi
        self.U[:] = np.clip(self.U, lo, hi)

    def set_model(self, mass_kg: float, inertia_kgm2) -> None:
        """Controller-model mass and principal inertias (e.g. payload or CoM changes)."""
        J = np.asarray(inertia_kgm2, dtype=float).reshape(3)
        if not (np.isfinite(mass_kg) and mass_kg > 0 and np.all(np.isfinite(J)) and np.all(J > 0)):
            raise ValueError("mass and inertias must be finite and positive")
        self.P[:, I_MASS] = mass_kg
        self.P[:, I_J] = J
        self.u_hover = np.array([0.0, 0.0, 0.0, mass_kg * G])

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Forget the warm start (next solve starts from x0 held constant, U = u_ff)."""
        self.initialized = False
        self.have_solution = False
        self.consecutive_fallbacks = 0
        self._prepared = False
        self.X[:] = 0.0
        self.X[:, 6] = 1.0
        self.U[:] = self.u_hover

    def shift(self) -> None:
        """Advance the stored trajectories by one control tick (dt_s) for the next warm start."""
        if self.p.solver.warm_start == "keep":
            return
        if self.p.time_grid == "uniform":
            self.X[:-1] = self.X[1:]
            self.U[:-1] = self.U[1:]
            # extend: hold the last input, propagate nothing (last state duplicated)
            return
        (ix0, ix1, ax), (iu0, iu1, au) = self._shift_x, self._shift_u
        Xn = self.X[ix0] * (1.0 - ax) + self.X[ix1] * ax
        Xn[:, 3:7] /= np.linalg.norm(Xn[:, 3:7], axis=1, keepdims=True)
        self.U[:] = self.U[iu0] * (1.0 - au) + self.U[iu1] * au
        self.X[:] = Xn

    def _fallback(self, reason: str, t_start: float) -> NmpcSolution:
        self.consecutive_fallbacks += 1
        if self.have_solution:
            self.shift()
            u0 = np.clip(self.U[0], self.u_min, self.u_max)
        else:
            u0 = np.clip(self.u_hover, self.u_min, self.u_max)
        return NmpcSolution(u0=u0.copy(), X=self.X.copy(), U=self.U.copy(), status=reason,
                            solve_time_ms=(time.perf_counter() - t_start) * 1e3, qp_iterations=0,
                            cost=float("nan"), fallback=True,
                            consecutive_fallbacks=self.consecutive_fallbacks, times=self.times.copy())

    # ------------------------------------------------------------------ main entry
    def _check_x0(self, x0):
        """(normalised x0, None) or (None, reason)."""
        try:
            x0 = np.asarray(x0, dtype=float)
        except (TypeError, ValueError):
            return None, "bad_x0_type"
        if x0.shape != (NX,):
            return None, f"bad_x0_shape_{x0.shape}"
        if not np.all(np.isfinite(x0)):
            return None, "x0_not_finite"
        nq = float(np.linalg.norm(x0[3:7]))
        if not (0.5 < nq < 1.5):
            return None, "x0_quaternion_not_unit"
        x0 = x0.copy()
        x0[3:7] /= nq
        return x0, None

    def _check_ref(self, ref):
        if not isinstance(ref, NmpcReference):
            return "bad_ref_type"
        why = ref.check(self.N)
        return None if why is None else "bad_ref: " + why

    def set_disturbance(self, f_W, m_B) -> None:
        """External force (world, N) and moment (body, N m) in the prediction model: a disturbance
        observer's estimate (safemav.nmpc.disturbance, issue 19). Each solve then also adapts the
        reference to them (thrust vector and moment feed-forward, orientation tilted to balance f_W), so
        that the reference is an equilibrium of the disturbed model: no steady offset is left to trade
        against the input cost. Zeros (the default) give the thesis NMPC unchanged."""
        f = np.asarray(f_W, dtype=float).reshape(3)
        m = np.asarray(m_B, dtype=float).reshape(3)
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(m))):
            raise ValueError("disturbance must be finite")
        self.P[:, I_FD] = f
        self.P[:, I_MD] = m
        self.f_dist, self.m_dist = f, m

    def _fill_reference(self, ref: NmpcReference, q_now: np.ndarray) -> None:
        P = self.P
        q_ref, u_ff = ref.q, ref.u_ff
        if self.f_dist.any() or self.m_dist.any():
            T = np.concatenate([u_ff[:, 3], u_ff[-1:, 3]])
            q_ref, T_new = tilt_for_force(q_ref, T, self.f_dist)
            u_ff = np.concatenate([u_ff[:, :3] - self.m_dist[None, :], T_new[:-1, None]], axis=1)
        P[:, I_R] = ref.r
        P[:, I_Q] = limit_lead(q_now, q_ref, self.p.max_q_lead_rad)
        P[:, I_V] = ref.v
        P[:, I_W] = ref.w
        P[:-1, I_U] = u_ff

    def _warm_start(self, x0: np.ndarray | None, ref: NmpcReference) -> None:
        Xw, Uw = self._Xw, self._Uw
        if self.consecutive_fallbacks >= 3:
            # the warm start may be what keeps failing: cold-start from the measured state
            self.initialized = False
            self.have_solution = False
        if not self.initialized:
            Xw[:] = x0
            Uw[:] = np.clip(ref.u_ff, self.u_min, self.u_max)
        else:
            if self.have_solution:
                self.shift()
            Xw[:] = self.X
            Uw[:] = self.U

    def solve(self, x0, ref: NmpcReference | None) -> NmpcSolution:
        """One control tick: x0 (13,) measured state, ref over the horizon -> NmpcSolution (a missing or
        malformed ref gives a fallback solution that says why, as a bad x0 does)."""
        t_start = time.perf_counter()
        self._prepared = False
        x0, why = self._check_x0(x0)
        if why is None:
            why = self._check_ref(ref)
        if why is not None or ref is None:
            return self._fallback(why or "bad_ref_type", t_start)
        self._fill_reference(ref, x0[3:7])
        self._warm_start(x0, ref)
        Xw, Uw, P = self._Xw, self._Uw, self.P
        info = self.rti.step(x0, Xw, Uw, P, self.lbu, self.ubu)
        sqp = self.p.solver
        n_sqp, qp_iters = 1, info["qp_iterations"]
        # optional extra Gauss-Newton iterations while the step is large (transients), time permitting
        while (info["ok"] and n_sqp < sqp.max_sqp_iter and info["max_step"] > sqp.sqp_step_tol
               and (time.perf_counter() - t_start) * 1e3 < sqp.sqp_time_budget * self.p.deadline_ms):
            info = self.rti.step(x0, Xw, Uw, P, self.lbu, self.ubu)
            n_sqp += 1
            qp_iters += info["qp_iterations"]
        info["qp_iterations"] = qp_iters
        return self._finish(info, t_start)

    # ------------------------------------------------------------------ split RTI (lower latency)
    def prepare(self, ref: NmpcReference) -> str | None:
        """Preparation phase, to run after publishing a command and before the next state arrives:
        shift the warm start and linearise stages 1..N (the lead limit uses the predicted attitude).
        Returns None when prepared, else why not (then ``feedback`` does a full ``solve``)."""
        self._prepared = False
        self._prep_ref = ref
        why = self._check_ref(ref)
        if why is not None:
            return why
        if not self.initialized or self.consecutive_fallbacks >= 3:
            return "not_initialised"
        q_pred = self.X[1, 3:7] if self.have_solution else self.X[0, 3:7]
        self._fill_reference(ref, q_pred / np.linalg.norm(q_pred))
        self._warm_start(None, ref)
        if not self.rti.prepare(self._Xw, self._Uw, self.P, self.lbu, self.ubu):
            return "prepare_failed"
        self._prepared = True
        return None

    def feedback(self, x0) -> NmpcSolution:
        """Feedback phase: the measured x0 → command (stage 0 linearisation + QP only)."""
        t_start = time.perf_counter()
        if not self._prepared:
            ref = getattr(self, "_prep_ref", None)
            return self.solve(x0, ref)
        self._prepared = False
        x0, why = self._check_x0(x0)
        if why is not None:
            return self._fallback_after_shift(why, t_start)
        info = self.rti.feedback(x0, self._Xw, self._Uw, self.P, self.lbu, self.ubu)
        return self._finish(info, t_start)

    def _finish(self, info: dict, t_start: float) -> NmpcSolution:
        Xw, Uw = self._Xw, self._Uw
        elapsed = (time.perf_counter() - t_start) * 1e3
        if not info["ok"]:
            return self._fallback_after_shift(f"solver_{info['status']}", t_start)
        if not (np.all(np.isfinite(Uw)) and np.all(np.isfinite(Xw))):
            return self._fallback_after_shift("solution_not_finite", t_start)
        if elapsed > self.p.deadline_ms:
            return self._fallback_after_shift(f"deadline_overrun_{elapsed:.1f}ms", t_start)
        self.X[:] = Xw
        self.U[:] = Uw
        self.initialized = True
        self.have_solution = True
        self.consecutive_fallbacks = 0
        u0 = np.clip(Uw[0], self.u_min, self.u_max)
        return NmpcSolution(u0=u0, X=Xw.copy(), U=Uw.copy(), status=info["status"],
                            solve_time_ms=(time.perf_counter() - t_start) * 1e3,
                            qp_iterations=info["qp_iterations"], cost=info["cost"], fallback=False,
                            t_lin_ms=info["t_lin_ms"], t_qp_ms=info["t_qp_ms"], times=self.times.copy())

    def _fallback_after_shift(self, reason: str, t_start: float) -> NmpcSolution:
        """The stored trajectories were already shifted for this tick: return them as they are."""
        self.consecutive_fallbacks += 1
        if self.have_solution:
            u0 = np.clip(self.U[0], self.u_min, self.u_max)
        else:
            u0 = np.clip(self.u_hover, self.u_min, self.u_max)
        return NmpcSolution(u0=u0.copy(), X=self.X.copy(), U=self.U.copy(), status=reason,
                            solve_time_ms=(time.perf_counter() - t_start) * 1e3, qp_iterations=0,
                            cost=float("nan"), fallback=True,
                            consecutive_fallbacks=self.consecutive_fallbacks, times=self.times.copy())


def hover_state(r=(0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    x = np.zeros(NX)
    x[0:3] = r
    x[3:7] = quat.from_yaw(yaw)
    return x


__all__ = ["Nmpc", "NmpcReference", "NmpcSolution", "build_problem", "limit_lead", "hover_state", "G"]
