"""Linear position MPC with soft state constraints (thesis 3.4-3.5, 3.7.1) -- pure core.

``LinearMpc(params).solve(state, ref) -> MpcOutput``.  Frames: world W is ENU, body B is FLU;
the model lives in N = W rotated by the current yaw and translated to the body origin
(Fig 3.2), so positions in N are relative to the vehicle.  Inputs u = [theta_r, phi_r, T_r]
(ZYX Euler pitch/roll in N, desired vertical acceleration of eq 3.5).

Never raises on bad numbers: an invalid reference is replaced by "hover at the last good
reference"; an invalid state yields a level hover command; a failed QP uses the shifted
previous solution (up to ``SHIFT_MAX`` ticks), then hover.  ``MpcOutput.status`` flags say which.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.vehicle import G, N_MOTORS

from . import kernel as _kernel
from .model import AXES, AxisQp, build_axis
from .qp import to_csr
from .params import MpcParams

# status flags (bitwise)
OK = 0
REF_INVALID = 1        # reference rejected, holding the last good reference
STATE_INVALID = 2      # state rejected: level hover command, no QP
QP_FAILED = 4          # a QP returned non-optimal
FALLBACK_SHIFTED = 8   # output from the shifted previous solution
FALLBACK_HOVER = 16    # output is the hover command
SHIFT_MAX = 5


@dataclass
class MpcState:
    """Estimated state: r_WB (3,) m, v_WB (3,) m/s in W, q_WB (4,) [x,y,z,w], w_B (3,) rad/s body rate.

    stamp_s (optional) is used only to integrate eq 3.27 between calls.
    """
    r_WB: np.ndarray
    v_WB: np.ndarray
    q_WB: np.ndarray
    w_B: np.ndarray | None = None
    stamp_s: float | None = None


@dataclass
class MpcReference:
    """Reference over the horizon, samples k = 0..N at t0 + k dt (a single (3,) row, or fewer
    than N+1 rows, is held constant after its last sample; None means zero).

    r_WB, v_WB, a_WB: (N+1, 3) or (3,) in W (a_WB is the acceleration feed-forward);
    yaw_rad: scalar or (N+1,); yaw_rate_rps: scalar feed-forward.
    """
    r_WB: np.ndarray
    v_WB: np.ndarray | None = None
    a_WB: np.ndarray | None = None
    yaw_rad: float | np.ndarray = 0.0
    yaw_rate_rps: float = 0.0


@dataclass
class MpcOutput:
    q_WB_cmd: np.ndarray            # (4,) attitude setpoint [x,y,z,w] in W
    roll_cmd_rad: float             # ZYX Euler angles of q_WB_cmd
    pitch_cmd_rad: float
    yaw_cmd_rad: float
    yaw_rate_cmd_rps: float
    thrust_n: float                 # collective thrust (N)
    u_N: np.ndarray                 # (N, 3) planned [theta_r, phi_r, T_r] incl. integral terms
    u_integral: np.ndarray          # (3,) [theta_I, phi_I, T_I] of eq 3.27
    predicted_x_N: np.ndarray       # (N+1, nx) predicted model state in N (eq 3.1a order)
    predicted_r_WB: np.ndarray      # (N+1, 3) predicted positions in W
    slack_active: bool              # a soft state constraint is violated somewhere in the plan
    slack_max: float                # largest slack (rad or m/s)
    status: int                     # OR of the flags above; 0 = nominal
    qp_status: tuple = ()           # per-axis solver status (0 optimal)
    iterations: int = 0
    solve_time_ms: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == OK


def _finite(*arrays) -> bool:
    for a in arrays:
        if a is not None and not np.all(np.isfinite(a)):
            return False
    return True


def attitude_from_thrust_dir(t_W: np.ndarray, yaw_rad: float) -> np.ndarray:
    """q_WB whose body z axis is t_W and whose ZYX yaw is yaw_rad."""
    z = t_W / np.linalg.norm(t_W)
    yc = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = np.cross(yc, z)
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        return quat.from_yaw(yaw_rad)
    x /= nx
    y = np.cross(z, x)
    return quat.from_matrix(np.stack([x, y, z], axis=1))


def _stack_axes(axes: list[AxisQp]) -> tuple:
    """Per-axis constant arrays stacked and zero padded for :func:`kernel.mpc_tick`."""
    nm = max(a.n for a in axes)
    mm = max(a.m for a in axes)
    nam = max(a.na for a in axes)
    N = axes[0].N
    k = len(axes)
    Hinvs = np.zeros((k, N, N))
    J1s = np.zeros((k, nm, nm))
    R1s = np.zeros((k, nm, nm))
    inits = np.zeros((k, nm), dtype=np.int64)
    csr = [to_csr(a.C) for a in axes]
    nnz = max(len(x[1]) for x in csr)
    Cps = np.zeros((k, mm + 1), dtype=np.int64)
    Cis = np.zeros((k, nnz), dtype=np.int64)
    Cvs = np.zeros((k, nnz))
    Fxs = np.zeros((k, N, nam))
    FxrTs = np.zeros((k, N, N * nam))
    rs = np.array([a.r for a in axes])
    rds = np.array([a.rd for a in axes])
    lams = np.zeros((k, nm))
    b0s = np.zeros((k, mm))
    Bxs = np.zeros((k, mm, nam))
    los = np.array([a.lo for a in axes])
    his = np.array([a.hi for a in axes])
    Phis = np.zeros((k, N * nam, nam))
    Gams = np.zeros((k, N * nam, N))
    dims = np.zeros((k, 5), dtype=np.int64)
    for j, a in enumerate(axes):
        n, m, na = a.n, a.m, a.na
        Hinvs[j] = np.linalg.inv(a.H[:N, :N])
        J1s[j, :n, :n] = a.J1
        R1s[j, :n, :n] = a.R1
        inits[j, :len(a.init_rows)] = a.init_rows
        Cps[j, :m + 1] = csr[j][0]
        Cis[j, :len(csr[j][1])] = csr[j][1]
        Cvs[j, :len(csr[j][2])] = csr[j][2]
        Fxs[j, :, :na] = a.Fx
        FxrTs[j, :, :N * na] = a.FxrT
        lams[j, :a.ns] = a.slack_lambda
        b0s[j, :m] = a.b0
        Bxs[j, :m, :na] = a.Bx
        Phis[j, :N * na, :na] = a.Phi
        Gams[j, :N * na, :] = a.Gam
        dims[j] = (n, m, na, a.ns, len(a.init_rows))
    return (Hinvs, J1s, R1s, inits, Cps, Cis, Cvs, Fxs, FxrTs, rs, rds, lams, b0s, Bxs, los, his, Phis, Gams, dims)


class _Buffers:
    def __init__(self, axes: list[AxisQp], N: int, nx: int):
        nm = max(a.n for a in axes)
        mm = max(a.m for a in axes)
        nam = max(a.na for a in axes)
        k = len(axes)
        self.work = (np.zeros((k, nm)), np.zeros((k, mm)), np.zeros((k, nm)),
                     np.zeros((k, nm), dtype=np.int64), np.zeros((k, nm)), np.zeros((k, nm, nm)),
                     np.zeros((k, nm, nm)), np.zeros((k, 4 * nm + mm)), np.zeros((13, N + 1)),
                     np.zeros((k, nam)), np.zeros((k, N * nam)), np.zeros((k, N)))
        self.U = np.zeros((N, 3))
        self.X = np.zeros((N + 1, nx))
        self.r_pred = np.zeros((N + 1, 3))
        self.q_cmd = np.zeros(4)
        self.info = np.zeros(12)
        self.qstat = np.zeros(3, dtype=np.int64)
        self.qprev = np.zeros(3, dtype=np.int64)     # size of each axis' last optimal active set (warm start)


class LinearMpc:
    """Position MPC of eq 3.19 on the model of eq 3.6 (second order) or 3.26 (AABM)."""

    def __init__(self, params: MpcParams | None = None):
        self.p = params if params is not None else MpcParams()
        p = self.p
        self.N = p.horizon_steps
        self.axes = [build_axis(p, a) for a in AXES]
        self.nx = sum(a.na for a in self.axes)
        c = p.coeffs
        self._lon_b = ((c.b_theta_theta, c.b_theta_dtheta, c.b_theta_r) if p.n_att == 2
                       else (c.b1_theta_theta, c.b1_theta_r))
        self._lat_b = ((c.b_phi_phi, c.b_phi_dphi, c.b_phi_r) if p.n_att == 2
                       else (c.b1_phi_phi, c.b1_phi_r))
        self._f_max = N_MOTORS * p.vehicle.propulsion.f_max_pos
        self._coef = np.array([c.c_x, c.c_y, c.c_z, *self._pad3(self._lon_b), *self._pad3(self._lat_b)])
        self._const = _stack_axes(self.axes)
        self._buf = _Buffers(self.axes, self.N, self.nx)
        self._zero3 = np.zeros(3)
        self._refbuf = [np.zeros((self.N + 1, 3)) for _ in range(3)]
        ig = p.integral
        self._integ = np.array([1.0 if ig.enabled else 0.0, ig.k_att, ig.k_thrust,
                                p.integral_att_max_rad, p.integral_thrust_max, ig.active_err_max_m,
                                p.dt_s])
        self.reset()
        # compile / warm the numba kernels once so the first real tick is not slow
        self.solve(MpcState(np.zeros(3), np.zeros(3), quat.IDENTITY.copy()), MpcReference(np.zeros(3)))
        self.reset()

    @staticmethod
    def _pad3(b):
        return (b[0], b[1], b[2]) if len(b) == 3 else (b[0], 0.0, b[1])

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self._buf.qprev[:] = 0                    # the next solve starts cold
        self.u_prev = np.zeros(3)
        self.u_I = np.zeros(3)
        self.last_stamp: float | None = None
        self.last_good_ref: tuple[np.ndarray, float] | None = None       # (r (3,), yaw)
        self.last_U: np.ndarray | None = None              # (N, 3) QP inputs of the last optimal solve
        self.shift_count = 0

    # ------------------------------------------------------------------ references
    def _expand(self, a, buf: np.ndarray) -> np.ndarray:
        """(N+1, 3) float64 view of a reference (a single (3,) row is held; None is zero)."""
        N1 = self.N + 1
        if a is None:
            buf[:] = 0.0
            return buf
        if type(a) is not np.ndarray or a.dtype != np.float64:
            a = np.asarray(a, dtype=float)
        if a.shape == (3,):
            buf[:] = a
            return buf
        if a.ndim == 2 and a.shape[1] == 3 and a.shape[0] >= N1:
            a = a[:N1]
            return a if a.flags.c_contiguous else np.ascontiguousarray(a)
        if a.ndim == 2 and a.shape[1] == 3 and a.shape[0] >= 1:   # short: hold the last sample
            buf[:a.shape[0]] = a
            buf[a.shape[0]:] = a[-1]
            return buf
        raise ValueError("bad reference shape")

    def _hold_ref(self, r_WB_now):
        N1 = self.N + 1
        r0, yaw0 = self.last_good_ref if self.last_good_ref is not None else (r_WB_now, None)
        return np.tile(r0, (N1, 1)), np.zeros((N1, 3)), np.zeros((N1, 3)), yaw0, 0.0

    # ------------------------------------------------------------------ main entry
    def solve(self, state: MpcState, ref: MpcReference) -> MpcOutput:
        t_start = time.perf_counter()
        try:
            out = self._solve(state, ref)
        except Exception:  # never raise: last resort hover
            out = self._hover_output(None, STATE_INVALID | FALLBACK_HOVER)
        out.solve_time_ms = (time.perf_counter() - t_start) * 1e3
        return out

    @staticmethod
    def _vec(a, n: int) -> np.ndarray:
        if type(a) is not np.ndarray or a.dtype != np.float64 or a.shape != (n,):
            a = np.asarray(a, dtype=float).reshape(n)
        return a if a.flags.c_contiguous else a.copy()

    def _shape_state(self, state: MpcState):
        """Arrays of the right shape and type (values are checked in the kernel), or None."""
        try:
            r = self._vec(state.r_WB, 3)
            v = self._vec(state.v_WB, 3)
            q = self._vec(state.q_WB, 4)
            w = None if state.w_B is None else self._vec(state.w_B, 3)
        except (ValueError, TypeError, AttributeError):
            return None
        return r, v, q, w

    def _shape_ref(self, ref: MpcReference):
        try:
            r = self._expand(ref.r_WB, self._refbuf[0])
            v = self._expand(ref.v_WB, self._refbuf[1])
            acc = self._expand(ref.a_WB, self._refbuf[2])
            yaw = ref.yaw_rad
            yaw0 = float(yaw) if np.ndim(yaw) == 0 else float(np.asarray(yaw, dtype=float).ravel()[0])
            yr = float(ref.yaw_rate_rps)
        except (ValueError, TypeError, IndexError, AttributeError):
            return None
        if not math.isfinite(yr):
            return None
        return r, v, acc, yaw0, yr

    def _tick(self, r_WB, v_WB, q_WB, w_B, r_ref, v_ref, a_ref, yaw0):
        b = self._buf
        has_w = w_B is not None
        _kernel.mpc_tick(self._coef, self.p.n_att, self.p.dt_s, r_WB, v_WB, q_WB,
                         w_B if has_w else self._zero3, has_w, r_ref, v_ref, a_ref, yaw0,
                         self.u_prev, self.u_I, self._integ, *self._const, self.p.max_iterations,
                         *b.work, b.U, b.X, b.r_pred, b.q_cmd, b.info, b.qstat, b.qprev,
                         self.p.warm_start and self.p.envelope.slack_mode == "stage")
        return b.info

    def _solve(self, state: MpcState, ref: MpcReference) -> MpcOutput:
        p = self.p
        N = self.N
        status = OK
        st = self._shape_state(state)
        if st is None:
            return self._hover_output(None, STATE_INVALID | FALLBACK_HOVER)
        r_WB, v_WB, q_WB, w_B = st
        # integration step of eq 3.27 from the estimate stamps (the core owns no clock)
        stamp = state.stamp_s
        dt_int = p.dt_s
        if stamp is not None:
            try:
                stamp = float(stamp)
            except (TypeError, ValueError):
                stamp = None
        if stamp is not None and math.isfinite(stamp):
            if self.last_stamp is not None:
                dt_int = min(max(stamp - self.last_stamp, 0.0), 5 * p.dt_s)
        else:
            stamp = None
        self._integ[6] = dt_int
        rr = self._shape_ref(ref)
        if rr is None:
            status |= REF_INVALID
            rr = self._hold_ref(r_WB)
        r_ref, v_ref, a_ref, yaw_ref0, yaw_rate_ref = rr
        if yaw_ref0 is None or not math.isfinite(yaw_ref0):
            if not status & REF_INVALID:
                status |= REF_INVALID
                r_ref, v_ref, a_ref, yaw_ref0, yaw_rate_ref = self._hold_ref(r_WB)
            if yaw_ref0 is None or not math.isfinite(yaw_ref0):
                yaw_ref0 = quat.yaw(q_WB)
        info = self._tick(r_WB, v_WB, q_WB, w_B, r_ref, v_ref, a_ref, yaw_ref0)
        if info[9]:
            return self._hover_output(None, STATE_INVALID | FALLBACK_HOVER)
        if info[10]:
            status |= REF_INVALID
            r_ref, v_ref, a_ref, yaw_ref0, yaw_rate_ref = self._hold_ref(r_WB)
            if yaw_ref0 is None:
                yaw_ref0 = quat.yaw(q_WB)
            info = self._tick(r_WB, v_WB, q_WB, w_B, r_ref, v_ref, a_ref, yaw_ref0)
        if info[11]:   # |pitch| > 85 deg: the Euler model is meaningless near gimbal lock
            return self._hover_output(yaw_ref0, status | STATE_INVALID | FALLBACK_HOVER)
        if stamp is not None:
            self.last_stamp = stamp
        if not status & REF_INVALID:
            self.last_good_ref = (r_ref[0].copy(), yaw_ref0)
        b = self._buf
        yaw = float(info[2])
        cy, sy = math.cos(yaw), math.sin(yaw)
        qs = (int(b.qstat[0]), int(b.qstat[1]), int(b.qstat[2]))
        U = b.U
        q_cmd = b.q_cmd.copy()
        rc, pc, yc, tz = float(info[6]), float(info[7]), float(info[8]), float(info[5])
        X = b.X.copy()
        r_pred = b.r_pred.copy()
        if qs != (0, 0, 0) or not math.isfinite(float(U.sum())):
            status |= QP_FAILED
            if self.last_U is not None and self.shift_count < SHIFT_MAX:
                self.shift_count += 1
                k = min(self.shift_count, N - 1)
                U = np.vstack([self.last_U[k:], np.repeat(self.last_U[-1:], k, axis=0)])
                status |= FALLBACK_SHIFTED
                th, ph = float(U[0, 0] + self.u_I[0]), float(U[0, 1] + self.u_I[1])
                t_N = np.array([math.cos(ph) * math.sin(th), -math.sin(ph), math.cos(ph) * math.cos(th)])
                C_WN = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
                t_W = C_WN @ t_N
                tz = float(t_W[2])
                q_cmd = attitude_from_thrust_dir(t_W, yaw_ref0)
                rc, pc, yc = quat.to_euler(q_cmd)
                X[:] = np.nan
                r_pred[:] = np.nan
            else:
                return self._hover_output(yaw_ref0, status | FALLBACK_HOVER)
        else:
            U = U.copy()
            self.last_U = U
            self.shift_count = 0
        self.u_prev = U[0].copy()
        u_cmd = U + self.u_I
        thrust = p.vehicle.mass_kg * (float(u_cmd[0, 2]) + G)
        if p.thrust.tilt_compensation:
            thrust /= max(tz, 0.3)
        thrust = min(max(thrust, 0.0), self._f_max)
        yaw_rate_cmd = yaw_rate_ref + p.yaw_rate_gain * quat.wrap_pi(yaw_ref0 - yaw)
        slack_max = float(info[3])
        return MpcOutput(q_WB_cmd=q_cmd, roll_cmd_rad=rc, pitch_cmd_rad=pc, yaw_cmd_rad=yc,
                         yaw_rate_cmd_rps=float(yaw_rate_cmd), thrust_n=thrust,
                         u_N=u_cmd, u_integral=self.u_I.copy(), predicted_x_N=X, predicted_r_WB=r_pred,
                         slack_active=slack_max > 1e-5, slack_max=slack_max, status=status,
                         qp_status=qs, iterations=int(info[4]))

    def _hover_output(self, yaw_ref, status: int) -> MpcOutput:
        p = self.p
        N = self.N
        yaw_c = 0.0 if yaw_ref is None else float(yaw_ref)
        if yaw_ref is None and self.last_good_ref is not None and self.last_good_ref[1] is not None:
            yaw_c = float(self.last_good_ref[1])
        thrust = p.vehicle.mass_kg * G
        r0 = self.last_good_ref[0] if self.last_good_ref is not None else np.full(3, np.nan)
        return MpcOutput(q_WB_cmd=quat.from_yaw(yaw_c), roll_cmd_rad=0.0, pitch_cmd_rad=0.0,
                         yaw_cmd_rad=yaw_c, yaw_rate_cmd_rps=0.0, thrust_n=thrust,
                         u_N=np.zeros((N, 3)), u_integral=self.u_I.copy(),
                         predicted_x_N=np.full((N + 1, self.nx), np.nan),
                         predicted_r_WB=np.tile(r0, (N + 1, 1)), slack_active=False, slack_max=0.0,
                         status=status)
