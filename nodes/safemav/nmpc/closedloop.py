"""Pure-numpy closed-loop harness: RK4 plant of eq 4.1 at 1 kHz, NMPC at 100 Hz (zero-order hold).

The plant can differ from the controller model (mass, full inertia tensor, constant disturbance
force/moment, per-tick input delay); commands are clipped to the plant's input box, and every
command the NMPC issued is recorded so tests can check it against the NMPC bounds.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from safemav.common import quat

from . import model as M
from .core import Nmpc, NmpcReference, hover_state


@dataclass
class Plant:
    mass_kg: float = 1.871
    # physical tensor close to Table 4.2 (Jx + Jy >= Jz): the thesis Jz = 0.070 is not physical
    J: np.ndarray = field(default_factory=lambda: np.diag([0.032, 0.034, 0.062]))
    f_dist_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    m_dist_B: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dt_s: float = 0.001
    tau_u_s: float = 0.0      # first-order lag of the produced [M, T] (motor dynamics), 0 = none
    thrust_scale: float = 1.0  # produced [M_x, M_y, T] / commanded: a uniform thrust-coefficient error (k_T)
    _u_act: np.ndarray | None = None

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One RK4 step; disturbances enter as extra force (world) / moment (body)."""
        u_eff = np.array(u, dtype=float)
        if self.tau_u_s > 0:
            if self._u_act is None:
                self._u_act = u_eff.copy()
            self._u_act += (u_eff - self._u_act) * (1.0 - np.exp(-self.dt_s / self.tau_u_s))
            u_eff = self._u_act.copy()
        u_eff[[0, 1, 3]] *= self.thrust_scale      # roll/pitch moments are thrust differences: they scale too
        u_eff[0:3] += self.m_dist_B
        m = self.mass_kg
        if np.any(self.f_dist_W):
            # a world force: add it through the thrust-free acceleration (exact for constant force)
            xn = M.rk4(x, u_eff, self.dt_s, m, self.J)
            a = self.f_dist_W / m
            xn[0:3] += 0.5 * a * self.dt_s ** 2
            xn[7:10] += a * self.dt_s
            return xn
        return M.rk4(x, u_eff, self.dt_s, m, self.J)


@dataclass
class Scenario:
    """Hover at r_start/yaw_start, then at t_step the reference jumps to r_goal/yaw_goal."""
    r_start: tuple = (1.0, 0.0, 3.0)
    yaw_start: float = 0.0
    r_goal: tuple = (-1.0, 0.0, 1.0)
    yaw_goal: float = math.pi
    t_step_s: float = 0.2
    duration_s: float = 3.2
    control_dt_s: float = 0.01


@dataclass
class Trace:
    t: np.ndarray             # (K,) control tick times
    x: np.ndarray             # (K, 13) state at each tick
    u: np.ndarray             # (K, 4) commanded inputs
    solve_ms: np.ndarray      # (K,) wall time reported by the solver
    solve_cpu_ms: np.ndarray  # (K,) CPU time of this thread during solve() (robust to machine load)
    qp_iter: np.ndarray       # (K,)
    fallback: np.ndarray      # (K,) bool
    status: list
    pos_err: np.ndarray       # (K,) |r - r_ref| m
    ang_err: np.ndarray       # (K,) orientation error rad
    settle_time_s: float      # after the step, last time the error left the (10 cm, 10 deg) band
    settled: bool


def settle_time(t, pos_err, ang_err, t_step, pos_tol=0.10, ang_tol=math.radians(10.0)) -> tuple[float, bool]:
    after = t >= t_step
    bad = after & ((pos_err > pos_tol) | (ang_err > ang_tol))
    if not np.any(after):
        return float("nan"), False
    if not np.any(bad):
        return 0.0, True
    last_bad = int(np.nonzero(bad)[0][-1])
    if last_bad == len(t) - 1:
        return float("nan"), False
    return float(t[last_bad + 1] - t_step), True


def run(nmpc: Nmpc, scenario: Scenario = Scenario(), plant: Plant | None = None, x0=None,
        observer=None) -> Trace:
    """``observer``: a safemav.nmpc.disturbance.DisturbanceObserver whose estimate goes into the NMPC
    model before each solve (offset-free NMPC), or None (the thesis NMPC)."""
    plant = plant or Plant()
    p = nmpc.p
    sub = int(round(scenario.control_dt_s / plant.dt_s))
    K = int(round(scenario.duration_s / scenario.control_dt_s))
    x = hover_state(scenario.r_start, scenario.yaw_start) if x0 is None else np.array(x0, dtype=float)
    ref_a = NmpcReference.hover(scenario.r_start, scenario.yaw_start, p)
    ref_b = NmpcReference.hover(scenario.r_goal, scenario.yaw_goal, p)
    qa, qb = quat.from_yaw(scenario.yaw_start), quat.from_yaw(scenario.yaw_goal)
    T = np.zeros(K); X = np.zeros((K, 13)); Uc = np.zeros((K, 4)); S = np.zeros(K); Sc = np.zeros(K)
    It = np.zeros(K, dtype=int); F = np.zeros(K, dtype=bool); st = []
    pe = np.zeros(K); ae = np.zeros(K)
    u_prev = np.array([0.0, 0.0, 0.0, p.vehicle.hover_thrust_n])
    for k in range(K):
        t = k * scenario.control_dt_s
        stepped = t >= scenario.t_step_s
        ref = ref_b if stepped else ref_a
        if observer is not None:
            f_W, m_B = observer.update(t, x[7:10], x[10:13], x[3:7], u_prev)
            nmpc.set_disturbance(f_W, m_B)
        c0 = time.thread_time_ns()
        sol = nmpc.solve(x, ref)
        Sc[k] = (time.thread_time_ns() - c0) * 1e-6
        T[k], X[k], Uc[k], S[k] = t, x, sol.u0, sol.solve_time_ms
        It[k], F[k] = sol.qp_iterations, sol.fallback
        st.append(sol.status)
        rg = np.asarray(scenario.r_goal if stepped else scenario.r_start)
        pe[k] = float(np.linalg.norm(x[0:3] - rg))
        ae[k] = quat.angle_between(x[3:7], qb if stepped else qa)
        u = np.clip(sol.u0, nmpc.u_min, nmpc.u_max)
        u_prev = u
        for _ in range(sub):
            x = plant.step(x, u)
    ts, ok = settle_time(T, pe, ae, scenario.t_step_s)
    return Trace(T, X, Uc, S, Sc, It, F, st, pe, ae, ts, ok)
