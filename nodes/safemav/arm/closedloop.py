"""Pure closed-loop harness of the hybrid MAV-arm NMPC writing on a wall (thesis 5.9).

Plant: eq 5.1–5.3 with the *exact* one-sided spring k_s max(0, -z_TE), a physical inertia (the
simulator's tensor of params/vehicles/mav_arm.yaml, the model keeps Table 5.1), RK4 at 2 ms; the
arm command goes through the delta arm chain (reprojection, IK, AX-18A speed limit) and a
first-order servo lag on the joint angles; the end effector actually reached is FK of the lagged
angles.  The wall: a vertical plane at x_W = wall_x with outward normal -x_W; the text lies in it.
Reported: end effector and MAV tracking errors per axis of the contact frame T during the contact
(draw) segments, contact force, solve times.  No ROS, no clock: deterministic.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from safemav.common import quat

from . import kinematics as K
from . import nmpc as AN
from . import writing as W

PLANT_INERTIA = (0.045, 0.056, 0.098)       # params/vehicles/mav_arm.yaml sim.plant (physical)


@dataclass
class Scenario:
    text: str = "RSS"
    height_m: float = 0.10
    v_max_mps: float = 0.075                  # thesis RSS
    a_max_mps2: float = 0.025
    wall_x_m: float = 2.0
    text_origin_m: tuple = (2.0, 0.15, 1.5)   # T origin on the wall (text baseline start)
    lead_in_s: float = 1.0                    # hover before the trajectory starts
    max_time_s: float | None = None           # stop early (tests)
    tick_s: float = 0.01                      # 100 Hz control (thesis)
    plant_dt_s: float = 0.002
    servo_tau_s: float = 0.03                 # ASSUMED AX-18A position loop lag
    plant_inertia: tuple = PLANT_INERTIA
    x0_offset_m: tuple = (0.0, 0.0, 0.0)      # initial MAV position error
    # disturbances and mismatch (all ASSUMED, deterministic for a seed)
    seed: int = 0
    noise_pos_m: float = 5e-4                 # state estimate noise (mocap-grade EKF)
    noise_att_rad: float = 2e-3
    noise_vel_mps: float = 5e-3
    noise_rate_radps: float = 1e-2
    thrust_scale: float = 0.97                # plant thrust / commanded (propeller/battery mismatch)
    force_sigma_n: float = 0.3                # Ornstein-Uhlenbeck force on the body (air, cable...)
    torque_sigma_nm: float = 0.02             # unmodelled torques (servo reactions, (5.9.1))
    dist_tau_s: float = 1.0
    calib_err_m: tuple = (0.001, -0.001, 0.001)   # true T_BA = model T_BA perturbed by this ...
    calib_err_rad: tuple = (0.003, -0.003, 0.0)   # ... and this rotation vector


@dataclass
class Trace:
    t: np.ndarray
    phase: np.ndarray
    e_E_T: np.ndarray          # end effector error in T axes (K, 3)
    e_B_T: np.ndarray          # MAV position error in T axes (K, 3)
    f_c: np.ndarray            # actual contact force
    f_ref: np.ndarray
    solve_ms: np.ndarray
    fallbacks: int
    projected: int
    r_TE: np.ndarray           # actual end effector in T
    summary: dict = field(default_factory=dict)


def wall_frame(sc: Scenario):
    """C_WT (right-handed): z_T = -x_W (out of the wall), y_T = +z_W (up), x_T = y_T × z_T = -y_W
    (left to right as seen from the MAV; the text origin is the baseline start, so the text runs
    towards -y_W).  (Was x_T = +y_W: det -1, a mirrored text.)"""
    C_WT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return C_WT, np.array(sc.text_origin_m, dtype=float)


def _plant_function():
    """RK4 of eq 5.1–5.3 with the exact one-sided spring plus an external force F_W and torque M_B."""
    x, u, p, h = ca.SX.sym("x", AN.NX), ca.SX.sym("u", AN.NU), ca.SX.sym("p", AN.NP), ca.SX.sym("h")
    F, Mb = ca.SX.sym("F", 3), ca.SX.sym("Mb", 3)
    m_c = p[AN.I_M] + p[AN.I_ME]

    def f(xx):
        return AN.ca_xdot(xx, u, p, hard_contact=True) + ca.vertcat(ca.DM.zeros(7), F / m_c, Mb / p[AN.I_J])
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    xn = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn = ca.vertcat(xn[0:3], xn[3:7] / ca.norm_2(xn[3:7]), xn[7:13])
    return ca.Function("plant", [x, u, p, h, F, Mb], [xn])


def run(sc: Scenario = Scenario(), params: AN.ArmNmpcParams = AN.ArmNmpcParams(),
        delta: K.DeltaParams = K.DeltaParams(), controller: AN.ArmNmpc | None = None) -> Trace:
    C_WT, r_WT = wall_frame(sc)
    nm = controller or AN.ArmNmpc(params, C_WT, r_WT, delta)
    nm.set_surface(C_WT, r_WT)
    nm.reset()
    N, dt = nm.N, nm.p.dt_s
    wp = W.WritingParams(text=sc.text, height_m=sc.height_m, v_max_mps=sc.v_max_mps, a_max_mps2=sc.a_max_mps2,
                         k_s=nm.p.model.k_s)
    traj = W.WritingTrajectory(wp)
    S = traj.sampled(sc.tick_s)
    q_ref = W.facing_attitude(C_WT, nm.r_BE0)
    R = W.mav_references(S, C_WT, r_WT, q_ref, nm.r_BE0)
    # lead-in (hover at the start) and tail (hold the end) so the horizon never runs out
    n_lead = int(round(sc.lead_in_s / sc.tick_s))
    stride = dt / sc.tick_s
    n_tail = int(math.ceil(N * stride)) + 2

    def pad(a):
        return np.concatenate([np.repeat(a[:1], n_lead, axis=0), a, np.repeat(a[-1:], n_tail, axis=0)])
    rB, vB, rE = pad(R["r_WB"]), pad(R["v_WB"]) * 0, pad(R["r_WE"])
    vB[n_lead:n_lead + len(S["t"])] = R["v_WB"]
    fR = pad(S["f_ref"])
    ph = pad(S["phase"])
    ph[:n_lead] = W.TRAVEL
    ph[n_lead + len(S["t"]):] = W.TRAVEL
    K_total = n_lead + len(S["t"])
    if sc.max_time_s is not None:
        K_total = min(K_total, int(round(sc.max_time_s / sc.tick_s)))
    qN = np.tile(q_ref, (N + 1, 1))
    wN = np.zeros((N + 1, 3))
    trk = np.ones(N + 1)
    # plant
    plant = _plant_function()
    Pp = nm.P[0].copy()
    Pp[AN.I_J] = sc.plant_inertia
    C_err = quat.to_matrix(quat.exp(np.array(sc.calib_err_rad)))
    Pp[AN.I_CBA] = (C_err @ nm.C_BA).reshape(-1)
    Pp[AN.I_RBA] = nm.r_BA + np.array(sc.calib_err_m)
    rng = np.random.default_rng(sc.seed)
    F_d, M_d = np.zeros(3), np.zeros(3)
    ou_a = math.exp(-sc.tick_s / sc.dist_tau_s)
    ou_b = math.sqrt(1 - ou_a * ou_a)
    arm = K.DeltaArm(delta)
    theta = arm.theta.copy()
    x = AN.hover_state(rB[0] + np.array(sc.x0_offset_m), q_ref)
    n_sub = max(1, int(round(sc.tick_s / sc.plant_dt_s)))
    h = sc.tick_s / n_sub
    out = {k: [] for k in ("eE", "eB", "fc", "ms", "rTE")}
    fallbacks = projected = 0
    for k in range(K_total):
        idx = np.minimum(k + np.round(np.arange(N + 1) * stride).astype(int), len(rB) - 1)
        ref = AN.ArmNmpcReference(r_B=rB[idx], q=qN, v_B=vB[idx], w=wN, r_E=rE[idx], f=fR[idx], track_E=trk)
        x_est = x.copy()
        x_est[0:3] += rng.normal(0, sc.noise_pos_m, 3)
        x_est[3:7] = quat.multiply(x[3:7], quat.exp(rng.normal(0, sc.noise_att_rad, 3)))
        x_est[7:10] += rng.normal(0, sc.noise_vel_mps, 3)
        x_est[10:13] += rng.normal(0, sc.noise_rate_radps, 3)
        t0 = time.perf_counter()
        sol = nm.solve(x_est, ref, tick_s=sc.tick_s)
        out["ms"].append((time.perf_counter() - t0) * 1e3)
        fallbacks += int(sol.fallback)
        cmd = arm.command(sol.u0[4:7], sc.tick_s)
        projected += int(cmd.projected)
        u = sol.u0.copy()
        u[3] *= sc.thrust_scale
        F_d = ou_a * F_d + ou_b * rng.normal(0, sc.force_sigma_n, 3)
        M_d = ou_a * M_d + ou_b * rng.normal(0, sc.torque_sigma_nm, 3)
        for _ in range(n_sub):
            theta = theta + (1.0 - math.exp(-h / sc.servo_tau_s)) * (cmd.theta - theta)
            u[4:7] = K.forward(theta, delta.geometry)
            x = np.array(plant(x, u, Pp, h, F_d, M_d)).ravel()
        # the true end effector (true T_BA), not the model's
        C_WB = quat.to_matrix(x[3:7])
        r_WE = x[0:3] + C_WB @ (Pp[AN.I_CBA].reshape(3, 3) @ u[4:7] + Pp[AN.I_RBA])
        r_TE = C_WT.T @ (r_WE - r_WT)
        f_c = nm.p.model.k_s * max(0.0, -r_TE[2])
        ke = min(k + 1, len(rE) - 1)                       # state after the tick vs the reference then
        out["eE"].append(C_WT.T @ (r_WE - rE[ke]))
        out["eB"].append(C_WT.T @ (x[0:3] - rB[ke]))
        out["fc"].append(f_c)
        out["rTE"].append(r_TE)
        if not np.all(np.isfinite(x)):
            break
    n = len(out["ms"])
    tr = Trace(t=(np.arange(n) + 1) * sc.tick_s, phase=ph[1:n + 1], e_E_T=np.array(out["eE"]),
               e_B_T=np.array(out["eB"]), f_c=np.array(out["fc"]), f_ref=fR[1:n + 1],
               solve_ms=np.array(out["ms"]), fallbacks=fallbacks, projected=projected, r_TE=np.array(out["rTE"]))
    tr.summary = summarise(tr)
    tr.summary.update({"text": sc.text, "duration_s": float(n * sc.tick_s), "N": N, "dt_s": dt,
                       "contact_segments": traj.n_contact_segments})
    return tr


def summarise(tr: Trace) -> dict:
    c = tr.phase == W.DRAW
    s = {"ticks": int(len(tr.t)), "contact_ticks": int(c.sum()), "fallbacks": tr.fallbacks,
         "projected": tr.projected, "solve_median_ms": float(np.median(tr.solve_ms)),
         "solve_p99_ms": float(np.percentile(tr.solve_ms, 99))}
    if c.any():
        eE, eB = np.abs(tr.e_E_T[c]), np.abs(tr.e_B_T[c])
        s.update({"ee_max_abs_mm": (1e3 * eE.max(axis=0)).round(2).tolist(),
                  "ee_p95_abs_mm": (1e3 * np.percentile(eE, 95, axis=0)).round(2).tolist(),
                  "mav_max_abs_mm": (1e3 * eB.max(axis=0)).round(1).tolist(),
                  "force_mean_n": float(tr.f_c[c].mean()), "force_ref_n": float(tr.f_ref[c].mean()),
                  "force_max_abs_err_n": float(np.abs(tr.f_c[c] - tr.f_ref[c]).max()),
                  "contact_lost_ticks": int((tr.f_c[c] <= 0).sum())})
    return s


__all__ = ["Scenario", "Trace", "run", "summarise", "wall_frame"]
