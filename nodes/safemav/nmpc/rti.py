"""Reusable multiple-shooting real-time-iteration (RTI) machinery: Gauss-Newton + HPIPM.

Give it a discrete dynamics function, least-squares cost residuals with weights, a state manifold
(``plus``/``minus``; Euclidean by default) and input bounds; it generates and compiles C for the
stage linearisations together with a C driver that fills and solves the HPIPM OCP QP, then exposes
one call per control tick.  Used by the quaternion NMPC (u ∈ R⁴) and meant for the hybrid MAV-arm
NMPC of thesis ch. 5 (u ∈ R⁷) as well.

Problem (per tick, p_k = per-stage parameters, e.g. references, weights and dt):

    min  Σ_k y(x_k,u_k,p_k)ᵀ diag(w_k) y(x_k,u_k,p_k) + y_N(x_N,p_N)ᵀ diag(w_N) y_N(x_N,p_N)
    s.t. x_{k+1} = F(x_k, u_k, p_k),  x_0 = x̂,  lbu_k ≤ u_k ≤ ubu_k

linearised in the tangent space dx (dim ndx) of each x̄_k: x = x̄ ⊞ dx.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from . import codegen
from .rti_driver import render

_DP = ctypes.POINTER(ctypes.c_double)
MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
INFO_LEN = 10
HPIPM_STATUS = {0: "success", 1: "max_iter", 2: "min_step", 3: "nan"}


@dataclass(frozen=True)
class QpOptions:
    n_cond: int = 0            # partial condensing to this many blocks (0 or >= N: none)
    mode: str = "speed_abs"
    iter_max: int = 30
    tol: float = 1e-4
    mu0: float = 1e2
    ric_alg: int = 0           # 0 classical Riccati, 1 square-root (needs PD Hessians)
    hpipm_dir: str = ""        # prefix with lib/lib{hpipm,blasfeo}.so + include/; "" = CasADi's bundled


def loaded_hpipm() -> Path | None:
    """Directory of the libhpipm.so already mapped into this process (None if none)."""
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                if line.rstrip().endswith("/libhpipm.so") or "/libhpipm.so." in line:
                    return Path(line.split()[-1]).resolve().parent
    except OSError:
        pass
    return None


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DP)


class MultipleShootingRTI:
    """Multiple-shooting Gauss-Newton RTI over a fixed number of stages N.

    Parameters
    ----------
    name: C symbol prefix / library name (must be a C identifier).
    dynamics: ca.Function (x[nx], u[nu], p[np]) -> x_next[nx]
    stage_residual: ca.Function (x, u, p) -> (y[ny], w[ny])   (w ≥ 0, diagonal weights)
    terminal_residual: ca.Function (x, p) -> (yN[nyN], wN[nyN])
    plus: ca.Function (x[nx], dx[ndx]) -> x ⊞ dx     (default x + dx)
    minus: ca.Function (x1, x0) -> x1 ⊟ x0  [ndx]    (default x1 - x0)
    """

    def __init__(self, name: str, dynamics: ca.Function, stage_residual: ca.Function,
                 terminal_residual: ca.Function, N: int, plus: ca.Function | None = None,
                 minus: ca.Function | None = None, qp: QpOptions = QpOptions()):
        nx = dynamics.size1_in(0)
        nu = dynamics.size1_in(1)
        npar = dynamics.size1_in(2)
        if plus is None:
            xs, ds = ca.SX.sym("x", nx), ca.SX.sym("dx", nx)
            plus = ca.Function("plus", [xs, ds], [xs + ds])
            minus = ca.Function("minus", [xs, ds], [xs - ds])
        ndx = plus.size1_in(1)
        self.name, self.N, self.nx, self.ndx, self.nu, self.np = name, int(N), nx, ndx, nu, npar
        self.qp = qp
        if qp.mode not in MODES:
            raise ValueError(f"qp mode must be one of {list(MODES)}")

        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        p = ca.SX.sym("p", npar)
        xn = ca.SX.sym("xn", nx)
        d = ca.SX.sym("d", ndx)
        du = ca.SX.sym("du", nu)
        xp = plus(x, d)
        up = u + du
        # dynamics linearised in the tangent spaces of x̄_k and x̄_{k+1}
        gap = minus(dynamics(xp, up, p), xn)
        A = ca.substitute(ca.jacobian(gap, d), ca.vertcat(d, du), ca.DM.zeros(ndx + nu))
        B = ca.substitute(ca.jacobian(gap, du), ca.vertcat(d, du), ca.DM.zeros(ndx + nu))
        b = ca.substitute(gap, ca.vertcat(d, du), ca.DM.zeros(ndx + nu))
        y, w = stage_residual(xp, up, p)
        z0 = ca.DM.zeros(ndx + nu)
        Jx = ca.substitute(ca.jacobian(y, d), ca.vertcat(d, du), z0)
        Ju = ca.substitute(ca.jacobian(y, du), ca.vertcat(d, du), z0)
        y0 = ca.substitute(y, ca.vertcat(d, du), z0)
        W = ca.diag(w)
        Q = 2 * Jx.T @ W @ Jx
        S = 2 * Ju.T @ W @ Jx
        R = 2 * Ju.T @ W @ Ju
        q = 2 * Jx.T @ (w * y0)
        r = 2 * Ju.T @ (w * y0)
        c = ca.dot(w * y0, y0)
        stage = ca.Function(f"{name}_stage", [x, u, p, xn],
                            [ca.densify(A), ca.densify(B), ca.densify(b), ca.densify(Q), ca.densify(S),
                             ca.densify(R), ca.densify(q), ca.densify(r), c])
        yN, wN = terminal_residual(plus(x, d), p)
        JN = ca.substitute(ca.jacobian(yN, d), d, ca.DM.zeros(ndx))
        yN0 = ca.substitute(yN, d, ca.DM.zeros(ndx))
        term = ca.Function(f"{name}_term", [x, p],
                           [ca.densify(2 * JN.T @ ca.diag(wN) @ JN), ca.densify(2 * JN.T @ (wN * yN0)),
                            ca.dot(wN * yN0, yN0)])
        plus_f = ca.Function(f"{name}_plus", [x, d], [plus(x, d)])
        self._stage_f, self._term_f, self._dyn = stage, term, dynamics
        lib_dir, inc = None, ()
        # Two HPIPM builds share the SONAME libhpipm.so: one process can only use one of them.
        loaded = loaded_hpipm()
        hp = qp.hpipm_dir
        if loaded is not None:
            if loaded == codegen.casadi_dir():
                hp = ""
            elif loaded.name == "lib":
                hp = str(loaded.parent)
        self.hpipm_prefix = hp
        if hp:
            qp = QpOptions(**{**qp.__dict__, "hpipm_dir": hp})
        if qp.hpipm_dir:
            pre = Path(qp.hpipm_dir)
            lib_dir = pre / "lib"
            inc = tuple(str(d) for d in (pre / "include" / "hpipm" / "include",
                                         pre / "include" / "blasfeo" / "include", pre / "include")
                        if d.is_dir())
        self.build = codegen.build(name, [stage, term, plus_f], render(name, nx, ndx, nu, npar),
                                   libs=("hpipm", "blasfeo"), include_casadi=not inc,
                                   lib_dir=lib_dir, include_dirs=inc)
        if lib_dir is not None:
            # such builds often lack an rpath from libhpipm to libblasfeo: preload both globally
            for dep in ("libblasfeo.so", "libhpipm.so"):
                ctypes.CDLL(str(Path(lib_dir) / dep), mode=ctypes.RTLD_GLOBAL)
        lib = ctypes.CDLL(str(self.build.path))
        lib.rti_create.restype = ctypes.c_void_p
        lib.rti_create.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                   ctypes.c_double, ctypes.c_double, ctypes.c_int]
        lib.rti_step.restype = ctypes.c_int
        lib.rti_step.argtypes = [ctypes.c_void_p] + [_DP] * 7
        lib.rti_free.argtypes = [ctypes.c_void_p]
        lib.rti_prepare.restype = ctypes.c_int
        lib.rti_prepare.argtypes = [ctypes.c_void_p] + [_DP] * 5
        lib.rti_feedback.restype = ctypes.c_int
        lib.rti_feedback.argtypes = [ctypes.c_void_p] + [_DP] * 7
        lib.rti_eval_stage.argtypes = [ctypes.c_void_p] + [_DP] * 13
        self._lib = lib
        self._h = lib.rti_create(self.N, int(qp.n_cond), MODES[qp.mode], int(qp.iter_max),
                                 float(qp.tol), float(qp.mu0), int(qp.ric_alg))
        if not self._h:
            raise RuntimeError("rti_create failed")
        self._info = np.zeros(INFO_LEN)
        self._x0 = np.zeros(nx)
        self._x0_ptr, self._info_ptr = _ptr(self._x0), _ptr(self._info)
        self._bound_key = None

    def __del__(self):
        h, lib = getattr(self, "_h", None), getattr(self, "_lib", None)
        if h and lib is not None:
            lib.rti_free(h)
            self._h = None

    # ------------------------------------------------------------------ per tick
    def _bind(self, X, U, P, lbu, ubu):
        for a, shp in ((X, (self.N + 1, self.nx)), (U, (self.N, self.nu)), (P, (self.N + 1, self.np)),
                       (lbu, (self.N, self.nu)), (ubu, (self.N, self.nu))):
            if a.shape != shp or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"RTI arrays must be C-contiguous float64 of shape {shp}")
        key = (id(X), id(U), id(P), id(lbu), id(ubu))
        if key != self._bound_key:     # cache the ctypes pointers of the caller's persistent buffers
            self._bound = (X, U, P, lbu, ubu)
            self._bound_ptrs = [_ptr(a) for a in self._bound]
            self._bound_key = key
        return self._bound_ptrs

    def _result(self, rc: int) -> dict:
        i = self._info
        if rc < 0:
            return {"ok": False, "status": f"casadi_eval_error_{rc}", "qp_iterations": 0,
                    "cost": float("nan"), "t_lin_ms": 0.0, "t_qp_ms": 0.0, "res": [], "max_step": 0.0}
        return {"ok": rc == 0, "status": HPIPM_STATUS.get(int(i[0]), f"hpipm_{int(i[0])}"),
                "qp_iterations": int(i[1]), "cost": float(i[2]), "t_lin_ms": float(i[3]),
                "t_qp_ms": float(i[4]), "res": i[5:9].tolist(), "max_step": float(i[9])}

    def step(self, x0: np.ndarray, X: np.ndarray, U: np.ndarray, P: np.ndarray,
             lbu: np.ndarray, ubu: np.ndarray) -> dict:
        """One RTI iteration in place on X (N+1, nx) and U (N, nu) (C-contiguous float64).

        Returns a dict: ok, status (str), qp_iterations, cost (at the linearisation point),
        t_lin_ms, t_qp_ms, res (4 HPIPM residual norms), max_step.
        """
        ptrs = self._bind(X, U, P, lbu, ubu)
        self._x0[:] = x0
        return self._result(self._lib.rti_step(self._h, self._x0_ptr, *ptrs, self._info_ptr))

    def prepare(self, X: np.ndarray, U: np.ndarray, P: np.ndarray, lbu: np.ndarray,
                ubu: np.ndarray) -> bool:
        """Preparation phase: linearise stages 1..N around (X, U) before x0 is known."""
        ptrs = self._bind(X, U, P, lbu, ubu)
        return self._lib.rti_prepare(self._h, *ptrs) == 0

    def feedback(self, x0: np.ndarray, X: np.ndarray, U: np.ndarray, P: np.ndarray,
                 lbu: np.ndarray, ubu: np.ndarray) -> dict:
        """Feedback phase after ``prepare`` on the same arrays: stage 0 with x0, QP, step."""
        ptrs = self._bind(X, U, P, lbu, ubu)
        self._x0[:] = x0
        return self._result(self._lib.rti_feedback(self._h, self._x0_ptr, *ptrs, self._info_ptr))

    def eval_stage(self, x, u, p, xn) -> dict:
        """Stage linearisation (A, B, b, Q, S, R, q, r, cost) from the compiled code (tests)."""
        nd, nu = self.ndx, self.nu
        out = {"A": np.zeros((nd, nd)), "B": np.zeros((nu, nd)), "b": np.zeros(nd),
               "Q": np.zeros((nd, nd)), "S": np.zeros((nd, nu)), "R": np.zeros((nu, nu)),
               "q": np.zeros(nd), "r": np.zeros(nu), "c": np.zeros(1)}
        args = [np.ascontiguousarray(a, dtype=float) for a in (x, u, p, xn)]
        self._lib.rti_eval_stage(self._h, *[_ptr(a) for a in args], *[_ptr(v) for v in out.values()])
        # buffers are column-major: transpose the matrices back
        return {"A": out["A"].T, "B": out["B"].T, "b": out["b"], "Q": out["Q"].T, "S": out["S"].T,
                "R": out["R"].T, "q": out["q"], "r": out["r"], "c": float(out["c"][0])}
