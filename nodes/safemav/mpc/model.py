"""Linear model of eq 3.1-3.10 / 3.26 in frame N and the condensed soft-constrained QP (3.15-3.19).

The model is block diagonal (eq 3.6): longitudinal (x, theta), lateral (y, phi) and altitude
(z).  With diagonal weights the condensed QP of eq 3.19 is block diagonal too, so it is
solved as three independent small QPs (one input per stage each) -- the same optimum as the
monolithic QP, at a fraction of the cost.  Everything here is computed once per parameter set.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from safemav.common.vehicle import G

from .params import MpcParams
from .qp import gi_prefactor

AXES = ("lon", "lat", "alt")


def axis_continuous(p: MpcParams, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of one axis block, eq 3.7-3.9 (second order) or 3.26 (AABM).

    lon state [x, xdot, theta(, thetadot)], input theta_r; lat [y, ydot, phi(, phidot)], phi_r;
    alt [z, zdot], T^r (desired vertical acceleration, eq 3.5).
    """
    c = p.coeffs
    if axis == "alt":
        A = np.array([[0.0, 1.0], [0.0, -c.c_z]])
        B = np.array([[0.0], [1.0]])
        return A, B
    lon = axis == "lon"
    cd = c.c_x if lon else c.c_y
    gg = G if lon else -G
    if p.model == "second_order":
        b0, b1, br = ((c.b_theta_theta, c.b_theta_dtheta, c.b_theta_r) if lon
                      else (c.b_phi_phi, c.b_phi_dphi, c.b_phi_r))
        A = np.array([[0, 1, 0, 0], [0, -cd, gg, 0], [0, 0, 0, 1], [0, 0, -b0, -b1]], dtype=float)
        B = np.array([[0.0], [0.0], [0.0], [br]])
    else:
        b0, br = (c.b1_theta_theta, c.b1_theta_r) if lon else (c.b1_phi_phi, c.b1_phi_r)
        A = np.array([[0, 1, 0], [0, -cd, gg], [0, 0, -b0]], dtype=float)
        B = np.array([[0.0], [0.0], [br]])
    return A, B


def full_continuous(p: MpcParams) -> tuple[np.ndarray, np.ndarray]:
    """A, B of eq 3.6 with x = [x, xd, th, (thd), y, yd, ph, (phd), z, zd], u = [th_r, ph_r, T_r]."""
    blocks = [axis_continuous(p, a) for a in AXES]
    n = sum(A.shape[0] for A, _ in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    i = 0
    for j, (Aa, Ba) in enumerate(blocks):
        na = Aa.shape[0]
        A[i:i + na, i:i + na] = Aa
        B[i:i + na, j] = Ba[:, 0]
        i += na
    return A, B


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold, eq 3.10: A_d = e^{A dt}, B_d = int_0^dt e^{A tau} d tau B."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def condense(Ad: np.ndarray, Bd: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Phi (N n x n) and Gamma (N n x N m) of eq 3.15 (x_1..x_N)."""
    n, m = Bd.shape
    Phi = np.zeros((N * n, n))
    Gam = np.zeros((N * n, N * m))
    Ak = np.eye(n)
    powers = []
    for k in range(N):
        powers.append(Ak)            # A^k
        Ak = Ad @ Ak
        Phi[k * n:(k + 1) * n] = Ak  # A^{k+1}
    for k in range(N):
        for j in range(k + 1):
            Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = powers[k - j] @ Bd
    return Phi, Gam


@dataclass
class AxisQp:
    """Precomputed condensed QP of one axis.  Decision vector t = [U (N), S (ns)].

    Cost 1/2 t'Ht + g't with g[:N] = Fx x0 - FxrT Xr - r Ur - rd u_prev e_0, g[N:] = lambda.
    Constraints C t >= b with b = b0 + Bx x0 and the input rows replaced by the (integral
    shifted) bounds: rows [0, N): U >= lo - u_I; [N, 2N): -U >= -(hi - u_I); then the
    soft rows (2 per soft state and stage); then S >= 0 (the initial active set).
    """
    name: str
    na: int
    N: int
    ns: int
    Ad: np.ndarray
    Bd: np.ndarray
    Phi: np.ndarray
    Gam: np.ndarray
    Qd: np.ndarray        # (N, na) diagonal state weights per stage
    r: float
    rd: float
    lo: float
    hi: float
    H: np.ndarray
    Fx: np.ndarray
    FxrT: np.ndarray
    C: np.ndarray
    b0: np.ndarray
    Bx: np.ndarray
    slack_lambda: np.ndarray
    init_rows: np.ndarray
    J1: np.ndarray
    R1: np.ndarray
    soft_states: tuple
    soft_rows: np.ndarray  # index of first soft row
    n_slack_rows: int

    @property
    def n(self) -> int:
        return self.N + self.ns

    @property
    def m(self) -> int:
        return self.C.shape[0]


def build_axis(p: MpcParams, axis: str) -> AxisQp:
    A, B = axis_continuous(p, axis)
    Ad, Bd = discretize(A, B, p.dt_s)
    N = p.horizon_steps
    na = A.shape[0]
    Phi, Gam = condense(Ad, Bd, N)
    w, e = p.weights, p.envelope
    if axis == "alt":
        q = [w.q_pos_z, w.q_vel_z]
        r, rd = w.r_thrust, w.rd_thrust
        lo, hi = e.vert_acc_min, e.vert_acc_max
        soft = ((1, e.vel_z_soft_max),)
    else:
        q = [w.q_pos_xy, w.q_vel_xy, w.q_att] + ([w.q_att_rate] if p.n_att == 2 else [])
        r, rd = w.r_att, w.rd_att
        lo, hi = -np.radians(e.tilt_cmd_max_deg), np.radians(e.tilt_cmd_max_deg)
        soft = ((2, np.radians(e.tilt_soft_max_deg)), (1, e.vel_xy_soft_max))
    Qd = np.tile(np.asarray(q, float), (N, 1))
    Qd[-1] *= w.terminal_factor
    Qbar = np.diag(Qd.ravel())
    D = np.eye(N) - np.eye(N, k=-1)
    Hu = Gam.T @ Qbar @ Gam + r * np.eye(N) + rd * D.T @ D
    Hu = 0.5 * (Hu + Hu.T)
    Fx = Gam.T @ Qbar @ Phi
    FxrT = Gam.T @ Qbar
    nsoft = len(soft)
    ns = nsoft * N if e.slack_mode == "stage" else nsoft
    n = N + ns
    H = np.zeros((n, n))
    H[:N, :N] = Hu
    H[N:, N:] = e.slack_quadratic * np.eye(ns)
    m = 2 * N + 2 * nsoft * N + ns
    C = np.zeros((m, n))
    b0 = np.zeros(m)
    Bx = np.zeros((m, na))
    C[:N, :N] = np.eye(N)
    C[N:2 * N, :N] = -np.eye(N)
    row = 2 * N
    for j, (si, h) in enumerate(soft):
        for k in range(N):
            a = Gam[k * na + si]
            ph = Phi[k * na + si]
            sl = N + (j * N + k if e.slack_mode == "stage" else j)
            # a U + c <= h + s   ->  -a U + s >= c - h
            C[row, :N] = -a
            C[row, sl] = 1.0
            b0[row] = -h
            Bx[row] = ph
            row += 1
            # -(a U + c) <= h + s ->  a U + s >= -h - c
            C[row, :N] = a
            C[row, sl] = 1.0
            b0[row] = -h
            Bx[row] = -ph
            row += 1
    first_slack_row = row
    for i in range(ns):
        C[row, N + i] = 1.0
        row += 1
    assert row == m
    L = np.linalg.cholesky(H)
    J0 = np.linalg.inv(L)          # L^-T, stored transposed (see qp._givens_cols)
    init_rows = np.arange(first_slack_row, m, dtype=np.int64)
    J1, R1 = gi_prefactor(J0, C, init_rows)
    return AxisQp(name=axis, na=na, N=N, ns=ns, Ad=Ad, Bd=Bd, Phi=Phi, Gam=Gam, Qd=Qd, r=r, rd=rd,
                  lo=lo, hi=hi, H=H, Fx=Fx, FxrT=FxrT, C=C, b0=b0, Bx=Bx,
                  slack_lambda=np.full(ns, e.slack_linear), init_rows=init_rows, J1=J1, R1=R1,
                  soft_states=soft, soft_rows=np.array([2 * N]), n_slack_rows=ns)


def monolithic_qp(axes: list[AxisQp], gs: list[np.ndarray], bs: list[np.ndarray]):
    """The block-diagonal monolithic QP of eq 3.19 (all axes in one), for baselines/tests.

    Returns H, g, C, b for C t >= b with t = [t_lon, t_lat, t_alt].
    """
    n = sum(a.n for a in axes)
    m = sum(a.m for a in axes)
    H = np.zeros((n, n))
    C = np.zeros((m, n))
    i = j = 0
    for a in axes:
        H[i:i + a.n, i:i + a.n] = a.H
        C[j:j + a.m, i:i + a.n] = a.C
        i += a.n
        j += a.m
    return H, np.concatenate(gs), C, np.concatenate(bs)
