"""Baseline for the benchmark: the same NMPC problem solved to convergence by CasADi + IPOPT.

Same model (RK4 of eq 4.1, 13-D state with the quaternion), same cost (eq 4.3–4.5), same input
box and the same orientation-lead limit; multiple shooting, warm-started from the shifted previous
solution.  Interface mirrors ``Nmpc.solve`` (returns an NmpcSolution) so the closed-loop harness
can drive it.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .core import (I_DT, I_J, I_MASS, I_Q, I_R, I_U, I_V, I_W, I_WQ, I_WR, I_WU, I_WV, I_WW, NP, NU,
                   NX, NmpcReference, NmpcSolution, build_problem, limit_lead)
from .params import NmpcParams


class IpoptNmpc:
    def __init__(self, params: NmpcParams, ipopt_options: dict | None = None):
        self.p = params
        N = self.N = params.horizon_steps
        dyn, stage, term, _, _ = build_problem()
        X = ca.MX.sym("X", NX, N + 1)
        U = ca.MX.sym("U", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        x0 = ca.MX.sym("x0", NX)
        Fm = dyn.map(N)
        Sm = stage.map(N)
        Xn = Fm(X[:, :N], U, P[:, :N])
        g = ca.vertcat(ca.vec(X[:, 0] - x0), ca.vec(Xn - X[:, 1:]))
        y, w = Sm(X[:, :N], U, P[:, :N])
        yN, wN = term(X[:, N], P[:, N])
        J = ca.sum1(ca.sum2(w * y * y)) + ca.sum1(wN * yN * yN)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "expand": True,
                "ipopt.max_iter": 200, "ipopt.tol": 1e-6, "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-2, "ipopt.mu_strategy": "adaptive"}
        opts.update(ipopt_options or {})
        self.solver = ca.nlpsol("ipopt_nmpc", "ipopt",
                                {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": J, "g": g,
                                 "p": ca.vertcat(ca.vec(P), x0)}, opts)
        self.nz = NX * (N + 1) + NU * N
        self.lbx = np.full(self.nz, -np.inf)
        self.ubx = np.full(self.nz, np.inf)
        self.lbx[NX * (N + 1):] = np.tile(params.u_min, N)
        self.ubx[NX * (N + 1):] = np.tile(params.u_max, N)
        w_ = params.weights
        Pm = np.zeros((N + 1, NP))
        Pm[:N, I_WR], Pm[:N, I_WQ], Pm[:N, I_WV], Pm[:N, I_WW], Pm[:N, I_WU] = w_.q_r, w_.q_q, w_.q_v, w_.q_w, w_.r_u
        Pm[N, I_WR], Pm[N, I_WQ], Pm[N, I_WV], Pm[N, I_WW] = w_.qN_r, w_.qN_q, w_.qN_v, w_.qN_w
        Pm[:N, I_DT] = params.time_steps()
        Pm[:, I_MASS] = params.vehicle.mass_kg
        Pm[:, I_J] = params.vehicle.inertia_kgm2
        self.P = Pm
        self.u_min, self.u_max = np.array(params.u_min), np.array(params.u_max)
        self.z = None
        self.lam_g = None
        self.lam_x = None

    def reset(self):
        self.z = None

    def solve(self, x0, ref: NmpcReference) -> NmpcSolution:
        t0 = time.perf_counter()
        N = self.N
        x0 = np.asarray(x0, dtype=float)
        P = self.P
        P[:, I_R], P[:, I_V], P[:, I_W] = ref.r, ref.v, ref.w
        P[:, I_Q] = limit_lead(x0[3:7], ref.q, self.p.max_q_lead_rad)
        P[:-1, I_U] = ref.u_ff
        if self.z is None:
            Xg = np.tile(x0, (N + 1, 1))
            Ug = np.clip(ref.u_ff, self.u_min, self.u_max)
            kw = {}
        else:
            Xp = self.z[:NX * (N + 1)].reshape(N + 1, NX)
            Up = self.z[NX * (N + 1):].reshape(N, NU)
            Xg = np.vstack([Xp[1:], Xp[-1:]])
            Ug = np.vstack([Up[1:], Up[-1:]])
            kw = {"lam_g0": self.lam_g, "lam_x0": self.lam_x}
        zg = np.concatenate([Xg.ravel(), Ug.ravel()])
        r = self.solver(x0=zg, p=np.concatenate([P.ravel(), x0]),   # stage-wise = casadi vec(P)
                        lbx=self.lbx, ubx=self.ubx, lbg=0, ubg=0, **kw)
        st = self.solver.stats()
        z = np.array(r["x"]).ravel()
        self.z = z
        self.lam_g = np.array(r["lam_g"]).ravel()
        self.lam_x = np.array(r["lam_x"]).ravel()
        X = z[:NX * (N + 1)].reshape(N + 1, NX)
        U = z[NX * (N + 1):].reshape(N, NU)
        return NmpcSolution(u0=np.clip(U[0], self.u_min, self.u_max), X=X, U=U,
                            status=str(st.get("return_status", "")),
                            solve_time_ms=(time.perf_counter() - t0) * 1e3,
                            qp_iterations=int(st.get("iter_count", 0)), cost=float(r["f"]),
                            fallback=not st.get("success", False))
