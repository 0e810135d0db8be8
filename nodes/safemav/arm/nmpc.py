"""Hybrid MAV-arm NMPC (thesis 5.5–5.6, eq 5.1–5.7, Table 5.1): pure core, no ROS, no clock.

x = [r_WB (3), q_WB xyzw (4), v_WB (3), w_B (3)] (the layout of safemav.nmpc; eq 5.5a orders
r, v, q, ω), u = [M_B (3) N m, T N, r_AE (3) m] ∈ R⁷ (eq 5.5b).  Built on the reusable
multiple-shooting RTI (Gauss-Newton + HPIPM) of safemav.nmpc.rti.

Model (eq 5.1–5.4), everything in the generated code's per-stage parameters (no recompiling when
T_BA, T_WT, masses or gains change):
* r_BE = C_BA r_AE + r_BA, r_WE = r_WB + C_WB r_BE;
* contact spring along the surface normal z_T (eq 5.4): f_c = k_s · penetration, with
  penetration = -z_TE smoothed one-sidedly: ε·softplus(-z_TE/ε) (ε = contact_smoothing_m).  The
  thesis's spring is linear; a linear spring would pull the MAV towards the wall in free flight,
  the softplus keeps the "anticipate contact, no mode switch" property and a smooth Jacobian;
* B F_e = C_BW f_c z_T, B M_e = r_BE × F_e + (r_BE - r_BE0) × C_BW m_e g (eq 5.3);
* m_c = m + m_e, J_c = J + m_e · point-mass parallel-axis diagonal of d = r_BE - r_BE0, i.e.
  diag(d_y²+d_z², d_x²+d_z², d_x²+d_y²) (the thesis writes diag(d)², which is not a rotational
  inertia of a point mass; both are < 0.3 % of J here);
* RK4 with quaternion re-normalisation (5.6).

Cost (eq 5.6/5.7), least squares with diagonal weights: e_rB, e_q (vector part of q_ref⁻¹ ⊗ q),
e_v, e_ω, e_rE expressed in the contact frame T (so normal and in-plane gains can differ), e_f,
e_u = u - u_ref with u_ref = [0, 0, 0, m_c g, r_AE0] by default.  The end effector terms are
multiplied per stage by the tracking flag of thesis 5.8 (0: free flight, gains off).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from safemav.common import quat
from safemav.common.params import param, section
from safemav.common.vehicle import G
from safemav.nmpc import backend
from safemav.nmpc import model as M
from safemav.nmpc.rti import MultipleShootingRTI, QpOptions

from . import kinematics as K

NX, NDX, NU = 13, 12, 7
# per-stage parameter layout
I_RB, I_Q, I_V, I_W, I_RE, I_F, I_U = (slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13), slice(13, 16),
                                       16, slice(17, 24))
I_WRB, I_WQ, I_WV, I_WW, I_WRE, I_WF, I_WU = (slice(24, 27), slice(27, 30), slice(30, 33), slice(33, 36),
                                              slice(36, 39), 39, slice(40, 47))
I_DT, I_M, I_J, I_ME, I_KS, I_EPS = 47, 48, slice(49, 52), 52, 53, 54
I_CBA, I_RBA, I_CWT, I_RWT, I_RBE0 = slice(55, 64), slice(64, 67), slice(67, 76), slice(76, 79), slice(79, 82)
I_FEXT, I_MEXT = slice(82, 85), slice(85, 88)      # estimated external force (W) and torque (B)
NP = 88


# ------------------------------------------------------------------ parameters

@dataclass(frozen=True)
class ArmVehicleModel:
    """Table 5.1 (controller model)."""
    mass_kg: float = param(2.6, gt=0, hi=50, unit="kg", doc="MAV mass incl. the arm in nominal position (Table 5.1)")
    m_e_kg: float = param(0.058, lo=0, hi=5, unit="kg", doc="end effector mass (Table 5.1)")
    inertia_kgm2: tuple[float, ...] = param([0.042, 0.054, 0.110], length=3, gt=0, unit="kg m^2",
                                            doc="Table 5.1 (violates the triangle inequality; model only)")
    k_s: float = param(42.95, gt=0, unit="N/m", doc="contact spring coefficient (Table 5.1)")
    contact_smoothing_m: float = param(0.001, gt=0, hi=0.02, unit="m", assumed=True,
                                       doc="softplus width of the one-sided spring (thesis: linear)")


@dataclass(frozen=True)
class ArmMount:
    """T_BA (calibrate with ``safemav calibrate arm``) — ASSUMED: arm pointing forward (+x_B)
    below the frame, base normal z_A = -x_B (C_BA = rotation about y_B by -90°)."""
    q_BA: tuple[float, ...] = param([0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)], length=4, assumed=True)
    r_BA_m: tuple[float, ...] = param([0.22, 0.0, -0.08], length=3, assumed=True, unit="m")


@dataclass(frozen=True)
class ArmNmpcWeights:
    """Diagonal gains of eq 5.7 (the thesis tuned them experimentally and gives none): ASSUMED."""
    q_rB: tuple[float, ...] = param([60.0, 60.0, 60.0], length=3, lo=0, assumed=True, doc="MAV position")
    q_q: tuple[float, ...] = param([10.0, 10.0, 10.0], length=3, lo=0, assumed=True, doc="orientation")
    q_v: tuple[float, ...] = param([6.0, 6.0, 6.0], length=3, lo=0, assumed=True, doc="velocity")
    q_w: tuple[float, ...] = param([0.3, 0.3, 0.3], length=3, lo=0, assumed=True, doc="body rate")
    q_rE: tuple[float, ...] = param([3000.0, 3000.0, 3000.0], length=3, lo=0, assumed=True,
                                    doc="end effector position in T axes (x, y in plane, z normal)")
    q_f: float = param(20.0, lo=0, assumed=True, doc="contact force (1/N^2)")
    r_u: tuple[float, ...] = param([2.0, 2.0, 2.0, 0.05, 30.0, 30.0, 30.0], length=7, lo=0, assumed=True,
                                   doc="[M, T, r_AE] deviation from u_ref (r_AE: from nominal)")
    terminal_scale: float = param(1.0, lo=0, assumed=True, doc="terminal weights = stage weights × this")


@dataclass(frozen=True)
class ArmNmpcSolver:
    qp_mode: str = param("speed_abs", choices=["speed_abs", "speed", "balance", "robust"])
    qp_iter_max: int = param(30, lo=1, hi=500)
    qp_tol: float = param(1e-4, gt=0, lt=1)
    qp_mu0: float = param(100.0, gt=0)
    n_cond: int = param(0, lo=0, hi=10000, doc="partial condensing blocks (0 = none)")
    hpipm_dir: str = param("auto", doc="see safemav.nmpc.backend")


@dataclass(frozen=True)
class DisturbanceObserverParams:
    """Extended-state observer of a constant external force/torque (offset-free tracking; not in
    the thesis, whose MAV error of ±40-50 mm is what the arm then has to absorb)."""
    enabled: bool = param(True)
    bandwidth_radps: float = param(3.0, gt=0, hi=50, assumed=True, doc="translational ESO (triple pole)")
    rot_bandwidth_radps: float = param(6.0, gt=0, hi=100, assumed=True, doc="rotational ESO (double pole)")
    f_max_n: float = param(3.0, gt=0, doc="estimated force clamp")
    m_max_nm: float = param(0.3, gt=0, doc="estimated torque clamp")


@dataclass(frozen=True)
class ArmNmpcParams:
    model: ArmVehicleModel = section(ArmVehicleModel)
    mount: ArmMount = section(ArmMount)
    weights: ArmNmpcWeights = section(ArmNmpcWeights)
    solver: ArmNmpcSolver = section(ArmNmpcSolver)
    observer: DisturbanceObserverParams = section(DisturbanceObserverParams)
    horizon_steps: int = param(50, lo=2, hi=1000, assumed=True,
                               doc="N; thesis 10 ms × 200 = 2 s, here 40 ms × 50 = 2 s (speed)")
    dt_s: float = param(0.04, gt=0, hi=0.5, unit="s", assumed=True, doc="prediction step")
    # input box: moments/thrust every corner of which six unidirectional motors (f ≤ 7.8 N, arm
    # 0.275 m) can produce; r_AE: a box around the nominal position inside the safe workspace
    u_min: tuple[float, ...] = param([-0.8, -0.8, -0.1, 8.0, -0.05, -0.05, -0.235], length=7, assumed=True)
    u_max: tuple[float, ...] = param([0.8, 0.8, 0.1, 40.0, 0.05, 0.05, -0.165], length=7, assumed=True)
    deadline_ms: float = param(20.0, gt=0, hi=1000, unit="ms", doc="overrun -> fallback")

    def validate(self):
        if any(lo >= hi for lo, hi in zip(self.u_min, self.u_max)):
            raise ValueError("u_min must be < u_max element-wise")
        mg = (self.model.mass_kg + self.model.m_e_kg) * G
        if not (self.u_min[3] < mg < self.u_max[3]):
            raise ValueError("hover thrust m_c g must lie strictly inside [u_min[3], u_max[3]]")

    @property
    def C_BA(self) -> np.ndarray:
        return quat.to_matrix(quat.normalize(np.array(self.mount.q_BA)))

    @property
    def r_BA(self) -> np.ndarray:
        return np.array(self.mount.r_BA_m)


# ------------------------------------------------------------------ model (CasADi)

def _softplus(x, eps):
    return eps * ca.log1p(ca.exp(-ca.fabs(x) / eps)) + ca.fmax(x, 0)


def ca_end_effector(x, u, p):
    """(r_BE, r_WE, r_TE, f_c) of state x, input u, stage parameters p."""
    C_WB = M.ca_qmat(x[3:7])
    C_BA = ca.reshape(p[I_CBA], 3, 3).T
    C_WT = ca.reshape(p[I_CWT], 3, 3).T
    r_BE = C_BA @ u[4:7] + p[I_RBA]
    r_WE = x[0:3] + C_WB @ r_BE
    r_TE = C_WT.T @ (r_WE - p[I_RWT])
    f_c = p[I_KS] * _softplus(-r_TE[2], p[I_EPS])
    return r_BE, r_WE, r_TE, f_c


def ca_xdot(x, u, p, hard_contact: bool = False):
    """eq 5.1–5.4.  hard_contact: exact one-sided spring k_s max(0, -z_TE) (plant)."""
    q, v, w = x[3:7], x[7:10], x[10:13]
    C_WB = M.ca_qmat(q)
    C_WT = ca.reshape(p[I_CWT], 3, 3).T
    r_BE, r_WE, r_TE, f_c = ca_end_effector(x, u, p)
    if hard_contact:
        f_c = p[I_KS] * ca.fmax(-r_TE[2], 0)
    m, m_e = p[I_M], p[I_ME]
    m_c = m + m_e
    F_e = C_WB.T @ (f_c * C_WT[:, 2])                              # eq 5.3a (E ∥ A ∥ fixed in B)
    d = r_BE - p[I_RBE0]
    g_W = ca.DM([0.0, 0.0, -G])
    M_e = ca.cross(r_BE, F_e) + ca.cross(d, C_WB.T @ (m_e * g_W))  # eq 5.3b
    J = p[I_J]
    Jc = ca.vertcat(J[0] + m_e * (d[1] ** 2 + d[2] ** 2), J[1] + m_e * (d[0] ** 2 + d[2] ** 2),
                    J[2] + m_e * (d[0] ** 2 + d[1] ** 2))
    qdot = 0.5 * M.ca_qmul(q, ca.vertcat(w, 0))                    # eq 5.1b
    vdot = C_WB @ (ca.vertcat(0, 0, u[3]) + F_e) / m_c + g_W + p[I_FEXT] / m_c      # eq 5.1c
    tau = u[0:3] + M_e - ca.cross(w, Jc * w) + p[I_MEXT]
    wdot = tau / Jc                                                # eq 5.1d
    return ca.vertcat(v, qdot, vdot, wdot)


def ca_rk4(x, u, p, dt, hard_contact: bool = False):
    k1 = ca_xdot(x, u, p, hard_contact)
    k2 = ca_xdot(x + 0.5 * dt * k1, u, p, hard_contact)
    k3 = ca_xdot(x + 0.5 * dt * k2, u, p, hard_contact)
    k4 = ca_xdot(x + dt * k3, u, p, hard_contact)
    xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.vertcat(xn[0:3], xn[3:7] / ca.sqrt(ca.dot(xn[3:7], xn[3:7])), xn[7:13])


def build_problem():
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP)
    dx, x1 = ca.SX.sym("dx", NDX), ca.SX.sym("x1", NX)
    dyn = ca.Function("dyn", [x, u, p], [ca_rk4(x, u, p, p[I_DT])])
    q, qr = x[3:7], p[I_Q]
    e_q = M.ca_qmul(M.ca_qconj(qr), q)[0:3]                       # eq 5.6e
    e_w = x[10:13] - M.ca_qmat(q).T @ M.ca_qmat(qr) @ p[I_W]      # eq 5.6d
    _, r_WE, _, f_c = ca_end_effector(x, u, p)
    C_WT = ca.reshape(p[I_CWT], 3, 3).T
    e_rE = C_WT.T @ (r_WE - p[I_RE])                               # eq 5.6b, in T axes
    e = ca.vertcat(x[0:3] - p[I_RB], e_q, x[7:10] - p[I_V], e_w, e_rE, f_c - p[I_F])
    w_x = ca.vertcat(p[I_WRB], p[I_WQ], p[I_WV], p[I_WW], p[I_WRE], p[I_WF])
    stage = ca.Function("res", [x, u, p], [ca.vertcat(e, u - p[I_U]), ca.vertcat(w_x, p[I_WU])])
    # terminal: the end effector needs an input; use u_ref's arm position (nominal) there
    uN = ca.vertcat(ca.DM.zeros(4), p[I_U][4:7])
    _, r_WEN, _, f_cN = ca_end_effector(x, uN, p)
    eN = ca.vertcat(x[0:3] - p[I_RB], e_q, x[7:10] - p[I_V], e_w, C_WT.T @ (r_WEN - p[I_RE]), f_cN - p[I_F])
    term = ca.Function("resN", [x, p], [eN, w_x])
    plus = ca.Function("plus", [x, dx], [M.ca_plus(x, dx)])
    minus = ca.Function("minus", [x1, x], [M.ca_minus(x1, x)])
    return dyn, stage, term, plus, minus


# ------------------------------------------------------------------ references and solutions

@dataclass
class ArmNmpcReference:
    """Over the horizon (N+1 rows unless noted): r_B, v_B (3) W; q (4) xyzw; w (3) B; r_E (3) W;
    f (N+1,) N reference contact force; track_E (N+1,) 0/1 end effector tracking flag (thesis 5.8);
    u_ref (N, 7) or None for [0, 0, 0, m_c g, r_AE0]."""
    r_B: np.ndarray
    q: np.ndarray
    v_B: np.ndarray
    w: np.ndarray
    r_E: np.ndarray
    f: np.ndarray
    track_E: np.ndarray
    u_ref: np.ndarray | None = None

    def check(self, N: int) -> str | None:
        for name, shp in (("r_B", (N + 1, 3)), ("q", (N + 1, 4)), ("v_B", (N + 1, 3)), ("w", (N + 1, 3)),
                          ("r_E", (N + 1, 3)), ("f", (N + 1,)), ("track_E", (N + 1,))):
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.shape != shp:
                return f"ref.{name} must have shape {shp}"
            if not np.all(np.isfinite(a)):
                return f"ref.{name} has NaN/Inf"
        if self.u_ref is not None and (not isinstance(self.u_ref, np.ndarray) or self.u_ref.shape != (N, NU)
                                       or not np.all(np.isfinite(self.u_ref))):
            return f"ref.u_ref must be a finite ({N}, {NU}) array"
        if np.any(np.linalg.norm(self.q, axis=1) < 0.5):
            return "ref.q rows must be unit quaternions"
        return None


@dataclass
class ArmNmpcSolution:
    u0: np.ndarray                # (7,) [M_B, T, r_AE]
    X: np.ndarray
    U: np.ndarray
    status: str
    solve_time_ms: float
    qp_iterations: int
    cost: float
    fallback: bool
    t_lin_ms: float = 0.0
    t_qp_ms: float = 0.0
    f_c: float = 0.0              # predicted contact force now


class ArmNmpc:
    """Hybrid MAV-arm NMPC.  ``solve`` never raises on bad numbers; the constructor validates."""

    def __init__(self, params: ArmNmpcParams = ArmNmpcParams(), C_WT=np.eye(3), r_WT=np.zeros(3),
                 delta: K.DeltaParams = K.DeltaParams()):
        params.validate()
        self.p = params
        self.N = N = params.horizon_steps
        s = params.solver
        dyn, stage, term, plus, minus = build_problem()
        hp_dir, self.backend = backend.resolve(s.hpipm_dir)
        self.rti = MultipleShootingRTI("safemav_nmpc_arm", dyn, stage, term, N, plus=plus, minus=minus,
                                       qp=QpOptions(n_cond=s.n_cond, mode=s.qp_mode, iter_max=s.qp_iter_max,
                                                    tol=s.qp_tol, mu0=s.qp_mu0, hpipm_dir=hp_dir))
        if self.rti.hpipm_prefix != hp_dir:
            self.backend = f"already loaded ({self.rti.hpipm_prefix or 'casadi-bundled'})"
        self._dyn = dyn
        xs, us, ps = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP)
        rbe, rwe, rte, fc = ca_end_effector(xs, us, ps)
        self._ee = ca.Function("ee", [xs, us, ps], [rwe, rte, fc])
        self._xdot = ca.Function("xdot", [xs, us, ps], [ca_xdot(xs, us, ps)])
        self.obs = DisturbanceObserver(params.observer)
        self._u_applied = None
        self.r_AE0 = K.nominal_position(delta)
        self.lbu = np.ascontiguousarray(np.tile(params.u_min, (N, 1)), dtype=float)
        self.ubu = np.ascontiguousarray(np.tile(params.u_max, (N, 1)), dtype=float)
        self.u_min, self.u_max = np.array(params.u_min), np.array(params.u_max)
        self.P = np.zeros((N + 1, NP))
        m = params.model
        P = self.P
        P[:N, I_DT] = params.dt_s
        P[:, I_M], P[:, I_J], P[:, I_ME], P[:, I_KS], P[:, I_EPS] = (m.mass_kg, m.inertia_kgm2, m.m_e_kg, m.k_s,
                                                                     m.contact_smoothing_m)
        self.set_mount(params.C_BA, params.r_BA)
        self.set_surface(C_WT, r_WT)
        self.set_weights(params.weights)
        self.u_hover = np.concatenate([[0.0, 0.0, 0.0, (m.mass_kg + m.m_e_kg) * G], self.r_AE0])
        self.X = np.zeros((N + 1, NX))
        self.U = np.zeros((N, NU))
        self._Xw, self._Uw = np.zeros_like(self.X), np.zeros_like(self.U)
        self.reset()

    # ------------------------------------------------------------------ run-time changes
    def set_mount(self, C_BA, r_BA) -> None:
        """T_BA (e.g. from calibration, eq 5.9); also moves r_BE0 = T_BA r_AE0."""
        C_BA, r_BA = np.asarray(C_BA, dtype=float), np.asarray(r_BA, dtype=float)
        self.C_BA, self.r_BA = C_BA, r_BA
        self.r_BE0 = C_BA @ self.r_AE0 + r_BA
        self.P[:, I_CBA] = C_BA.reshape(-1)
        self.P[:, I_RBA] = r_BA
        self.P[:, I_RBE0] = self.r_BE0

    def set_surface(self, C_WT, r_WT) -> None:
        """T_WT (eq 5.11)."""
        self.C_WT, self.r_WT = np.asarray(C_WT, dtype=float), np.asarray(r_WT, dtype=float)
        self.P[:, I_CWT] = self.C_WT.reshape(-1)
        self.P[:, I_RWT] = self.r_WT

    def set_weights(self, w: ArmNmpcWeights) -> None:
        self.w = w
        P, N = self.P, self.N
        P[:, I_WRB], P[:, I_WQ], P[:, I_WV], P[:, I_WW] = w.q_rB, w.q_q, w.q_v, w.q_w
        P[:, I_WRE], P[:, I_WF] = w.q_rE, w.q_f
        P[:N, I_WU] = w.r_u
        P[N, I_WU] = 0.0
        P[N, 24:40] *= w.terminal_scale

    def reset(self) -> None:
        self.obs.reset()
        self._u_applied = None
        self.P[:, I_FEXT] = 0.0
        self.P[:, I_MEXT] = 0.0
        self.initialized = False
        self.have_solution = False
        self.consecutive_fallbacks = 0
        self.X[:] = 0.0
        self.X[:, 6] = 1.0
        self.U[:] = self.u_hover

    def end_effector(self, x, u) -> tuple[np.ndarray, np.ndarray, float]:
        """(r_WE, r_TE, f_c) of the model at state x and input u."""
        rwe, rte, fc = self._ee(x, u, self.P[0])
        return np.array(rwe).ravel(), np.array(rte).ravel(), float(fc)

    # ------------------------------------------------------------------ tick
    def _shift(self, ticks_per_stage: float) -> None:
        """Advance the warm start by one control tick (a fraction of a stage: interpolate)."""
        a = 1.0 / ticks_per_stage
        X, U = self.X, self.U
        Xn = X.copy()
        Xn[:-1] = (1 - a) * X[:-1] + a * X[1:]
        Xn[:, 3:7] /= np.linalg.norm(Xn[:, 3:7], axis=1, keepdims=True)
        Un = U.copy()
        Un[:-1] = (1 - a) * U[:-1] + a * U[1:]
        X[:], U[:] = Xn, Un

    def _observe(self, x0: np.ndarray, dt: float) -> None:
        """Disturbance observer step with the input applied since the last tick."""
        o = self.p.observer
        if not o.enabled:
            return
        if self._u_applied is None:
            self.obs.update(x0, np.zeros(3), np.zeros(3), dt)
            return
        p0 = self.P[0].copy()
        p0[I_FEXT] = 0.0
        p0[I_MEXT] = 0.0
        xd = np.array(self._xdot(x0, self._u_applied, p0)).ravel()
        self.obs.update(x0, xd[7:10], xd[10:13], dt)
        m_c = self.p.model.mass_kg + self.p.model.m_e_kg
        F = np.clip(self.obs.d * m_c, -o.f_max_n, o.f_max_n)
        Mx = np.clip(self.obs.dw * np.array(self.p.model.inertia_kgm2), -o.m_max_nm, o.m_max_nm)
        self.P[:, I_FEXT] = F
        self.P[:, I_MEXT] = Mx

    def _fallback(self, why: str, t0: float) -> ArmNmpcSolution:
        self.consecutive_fallbacks += 1
        u0 = self.U[0].copy() if self.have_solution else self.u_hover.copy()
        self._u_applied = np.clip(u0, self.u_min, self.u_max)
        return ArmNmpcSolution(u0=np.clip(u0, self.u_min, self.u_max), X=self.X.copy(), U=self.U.copy(),
                               status=why, solve_time_ms=(time.perf_counter() - t0) * 1e3, qp_iterations=0,
                               cost=float("nan"), fallback=True)

    def solve(self, x0, ref: ArmNmpcReference, tick_s: float | None = None) -> ArmNmpcSolution:
        """One control tick (tick_s: time since the previous call, default dt_s)."""
        t0 = time.perf_counter()
        try:
            x0 = np.asarray(x0, dtype=float).reshape(NX).copy()
        except (TypeError, ValueError):
            return self._fallback("bad_x0", t0)
        if not np.all(np.isfinite(x0)) or not (0.5 < np.linalg.norm(x0[3:7]) < 1.5):
            return self._fallback("bad_x0", t0)
        x0[3:7] /= np.linalg.norm(x0[3:7])
        self._observe(x0, tick_s or self.p.dt_s)
        why = ref.check(self.N) if isinstance(ref, ArmNmpcReference) else "bad_ref_type"
        if why is not None:
            return self._fallback("bad_ref: " + why, t0)
        P, N = self.P, self.N
        P[:, I_RB], P[:, I_Q], P[:, I_V], P[:, I_W] = ref.r_B, ref.q, ref.v_B, ref.w
        P[:, I_RE], P[:, I_F] = ref.r_E, ref.f
        P[:N, I_U] = self.u_hover if ref.u_ref is None else ref.u_ref
        trk = ref.track_E.astype(float)
        P[:, I_WRE] = np.outer(trk, self.w.q_rE)
        P[:, I_WF] = trk * self.w.q_f
        P[N, I_WRE] *= self.w.terminal_scale
        P[N, I_WF] *= self.w.terminal_scale
        if self.consecutive_fallbacks >= 3:
            self.initialized = self.have_solution = False
        if not self.initialized:
            self._Xw[:] = x0
            self._Uw[:] = np.clip(P[:N, I_U], self.u_min, self.u_max)
        else:
            if self.have_solution:
                self._shift(self.p.dt_s / (tick_s or self.p.dt_s))
            self._Xw[:], self._Uw[:] = self.X, self.U
        info = self.rti.step(x0, self._Xw, self._Uw, P, self.lbu, self.ubu)
        elapsed = (time.perf_counter() - t0) * 1e3
        if not info["ok"]:
            return self._fallback(f"solver_{info['status']}", t0)
        if not (np.all(np.isfinite(self._Xw)) and np.all(np.isfinite(self._Uw))):
            return self._fallback("solution_not_finite", t0)
        if elapsed > self.p.deadline_ms:
            return self._fallback(f"deadline_overrun_{elapsed:.1f}ms", t0)
        self.X[:], self.U[:] = self._Xw, self._Uw
        self.initialized = self.have_solution = True
        self.consecutive_fallbacks = 0
        u0 = np.clip(self.U[0], self.u_min, self.u_max)
        self._u_applied = u0.copy()
        return ArmNmpcSolution(u0=u0, X=self.X.copy(), U=self.U.copy(), status=info["status"],
                               solve_time_ms=(time.perf_counter() - t0) * 1e3,
                               qp_iterations=info["qp_iterations"], cost=info["cost"], fallback=False,
                               t_lin_ms=info["t_lin_ms"], t_qp_ms=info["t_qp_ms"])


class DisturbanceObserver:
    """ESO on the measured position (states r̂, v̂, d̂ per axis, d̂ = F_ext / m_c) and body rate
    (ω̂, d̂_ω = J⁻¹ M_ext), driven by the model's known accelerations (eq 5.1c/d without F_ext)."""

    def __init__(self, p: DisturbanceObserverParams):
        self.p = p
        w, wr = p.bandwidth_radps, p.rot_bandwidth_radps
        self.l = (3 * w, 3 * w * w, w ** 3)
        self.lr = (2 * wr, wr * wr)
        self.reset()

    def reset(self):
        self.r = None
        self.v = np.zeros(3)
        self.d = np.zeros(3)
        self.w = np.zeros(3)
        self.dw = np.zeros(3)

    def update(self, x_meas: np.ndarray, acc_model: np.ndarray, wdot_model: np.ndarray, dt: float):
        """One step: x_meas the measured state now; acc_model/wdot_model the model's accelerations
        over the last tick (without disturbance)."""
        if self.r is None:
            self.r, self.v, self.w = x_meas[0:3].copy(), x_meas[7:10].copy(), x_meas[10:13].copy()
            return
        l1, l2, l3 = self.l
        self.r = self.r + dt * self.v
        self.v = self.v + dt * (acc_model + self.d)
        e = x_meas[0:3] - self.r
        self.r = self.r + dt * l1 * e
        self.v = self.v + dt * l2 * e
        self.d = self.d + dt * l3 * e
        k1, k2 = self.lr
        self.w = self.w + dt * (wdot_model + self.dw)
        ew = x_meas[10:13] - self.w
        self.w = self.w + dt * k1 * ew
        self.dw = self.dw + dt * k2 * ew


def hover_state(r=(0.0, 0.0, 0.0), q=quat.IDENTITY) -> np.ndarray:
    x = np.zeros(NX)
    x[0:3], x[3:7] = r, q
    return x


__all__ = ["ArmNmpc", "ArmNmpcParams", "ArmNmpcWeights", "ArmNmpcSolver", "ArmVehicleModel", "ArmMount",
           "ArmNmpcReference", "ArmNmpcSolution", "build_problem", "ca_xdot", "ca_rk4", "ca_end_effector",
           "hover_state", "NP", "NX", "NU"]
