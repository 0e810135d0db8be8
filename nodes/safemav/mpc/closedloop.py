"""Pure closed-loop simulation for the linear MPC (no ROS): plant + references + runner.

Plant (deliberately not the control model): nonlinear translational dynamics with the full
rotation (ZYX Euler), thrust along body z with a first-order motor lag and a thrust-map error,
linear + quadratic drag, a constant disturbance force, a second-order closed-loop attitude
response with its own natural frequency/damping and a hover-calibration attitude bias, a
first-order yaw loop, a heavier true mass, and measurement noise on the estimate.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from safemav.common import quat
from safemav.common.vehicle import G

from .core import LinearMpc, MpcReference, MpcState


@dataclass
class PlantParams:
    mass_kg: float = 1.871 * 1.05          # 5 % heavier than the controller model
    thrust_gain: float = 0.98              # real thrust / commanded thrust
    motor_tau_s: float = 0.03
    drag_lin: tuple = (0.20, 0.20, 0.15)   # 1/s (model: 0.15, 0.15, 0.10)
    drag_quad: float = 0.05                # 1/m, a = -k |v| v
    att_wn: float = 9.0                    # rad/s (model: 8 rad/s second order / tau 0.15 s)
    att_zeta: float = 0.8
    att_bias_deg: tuple = (0.5, -0.4)      # roll, pitch offset of the attitude controller
    yaw_tau_s: float = 0.3
    force_dist_n: tuple = (0.05, -0.03, 0.0)
    noise_pos_m: float = 0.0005
    noise_vel_mps: float = 0.003
    noise_att_rad: float = math.radians(0.05)
    noise_rate_rps: float = 0.01
    substep_s: float = 0.001


@njit(cache=True)
def plant_step(s, cmd, pp, dt, nsub):
    """Advance the plant state s = [r(3), v(3), roll, pitch, yaw, droll, dpitch, T] by dt.

    cmd = [roll_c, pitch_c, yaw_c, thrust_n]; pp = packed PlantParams.
    """
    m, kT, tau_m = pp[0], pp[1], pp[2]
    cdx, cdy, cdz, kq = pp[3], pp[4], pp[5], pp[6]
    wn, zeta, broll, bpitch, tau_y = pp[7], pp[8], pp[9], pp[10], pp[11]
    fx, fy, fz = pp[12], pp[13], pp[14]
    h = dt / nsub
    for _ in range(nsub):
        roll, pitch, yaw = s[6], s[7], s[8]
        T = s[11]
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        tx = cy * sp * cr + sy * sr
        ty = sy * sp * cr - cy * sr
        tz = cp * cr
        vx, vy, vz = s[3], s[4], s[5]
        sp_ = math.sqrt(vx * vx + vy * vy + vz * vz)
        ax = (T * tx + fx) / m - cdx * vx - kq * sp_ * vx
        ay = (T * ty + fy) / m - cdy * vy - kq * sp_ * vy
        az = (T * tz + fz) / m - G - cdz * vz - kq * sp_ * vz
        # attitude loop (second order) with bias
        ddr = wn * wn * (cmd[0] + broll - roll) - 2 * zeta * wn * s[9]
        ddp = wn * wn * (cmd[1] + bpitch - pitch) - 2 * zeta * wn * s[10]
        dyaw = cmd[2] - yaw
        dyaw = (dyaw + math.pi) % (2 * math.pi) - math.pi
        s[3] += h * ax
        s[4] += h * ay
        s[5] += h * az
        s[0] += h * s[3]
        s[1] += h * s[4]
        s[2] += h * s[5]
        s[9] += h * ddr
        s[10] += h * ddp
        s[6] += h * s[9]
        s[7] += h * s[10]
        s[8] += h * dyaw / tau_y
        s[11] += h * (kT * cmd[3] - T) / tau_m


def pack(pp: PlantParams) -> np.ndarray:
    return np.array([pp.mass_kg, pp.thrust_gain, pp.motor_tau_s, *pp.drag_lin, pp.drag_quad,
                     pp.att_wn, pp.att_zeta, math.radians(pp.att_bias_deg[0]),
                     math.radians(pp.att_bias_deg[1]), pp.yaw_tau_s, *pp.force_dist_n])


def plant_hover_state(r0, yaw0: float, pp: PlantParams) -> np.ndarray:
    s = np.zeros(12)
    s[0:3] = r0
    s[8] = yaw0
    s[11] = pp.mass_kg * G / pp.thrust_gain
    return s


def measure(s: np.ndarray, pp: PlantParams, rng: np.random.Generator, dyaw: float = 0.0):
    """Noisy state estimate (r_WB, v_WB, q_WB, w_B) of the plant state."""
    r = s[0:3] + rng.normal(0.0, pp.noise_pos_m, 3)
    v = s[3:6] + rng.normal(0.0, pp.noise_vel_mps, 3)
    roll, pitch, yaw = s[6:9] + rng.normal(0.0, pp.noise_att_rad, 3)
    q = quat.from_euler(roll, pitch, yaw)
    dr, dp = s[9], s[10]
    w = np.array([dr - dyaw * math.sin(pitch),
                  dp * math.cos(roll) + dyaw * math.cos(pitch) * math.sin(roll),
                  -dp * math.sin(roll) + dyaw * math.cos(pitch) * math.cos(roll)])
    w += rng.normal(0.0, pp.noise_rate_rps, 3)
    return r, v, q, w


# ---------------------------------------------------------------------- references
def derivatives(pos_fn, t: np.ndarray, h: float = 1e-3):
    """(r, v, a) of a position function by central differences, shapes (len(t), 3)."""
    r = pos_fn(t)
    rp = pos_fn(t + h)
    rm = pos_fn(t - h)
    return r, (rp - rm) / (2 * h), (rp - 2 * r + rm) / (h * h)


def constant_ref(p):
    p = np.asarray(p, dtype=float)
    return lambda t: np.tile(p, (len(t), 1))


def wavy_print_path(center=(0.0, 0.0, 1.0), radius_m=0.4, wave_m=0.03, lobes=8, layers=10,
                    layer_h_m=0.02, v_max_mps=0.05, ramp_s=5.0, settle_s=15.0):
    """AABM-like wavy multi-layer print path (thesis 3.7.2, Fig 3.18): a circle with a radial
    wave, rising one layer height per turn, traversed with speed <= v_max after hovering
    ``settle_s`` at the start point (the integral terms settle as after take-off), with smooth
    speed ramps at both ends.  Returns (pos_fn(t) -> (n, 3), duration_s, t_print_start_s)."""
    c = np.asarray(center, dtype=float)
    dmax = math.hypot(radius_m + wave_m, wave_m * lobes) + layer_h_m / (2 * math.pi)
    wdot = 0.98 * v_max_mps / dmax
    total = 2 * math.pi * layers
    cruise_s = (total - wdot * ramp_s) / wdot      # two ramps cover wdot * ramp_s together
    duration = settle_s + 2 * ramp_s + cruise_s + 2.0

    def _ramp(x):  # integral of smoothstep 3x^2 - 2x^3 over [0, x]
        return x ** 3 - 0.5 * x ** 4

    def phase(t):
        tc = np.clip(np.asarray(t, dtype=float) - settle_s, 0.0, None)
        x1 = np.clip(tc / ramp_s, 0.0, 1.0)
        ph = ramp_s * _ramp(x1)
        ph = ph + np.clip(tc - ramp_s, 0.0, cruise_s)
        x2 = np.clip((tc - ramp_s - cruise_s) / ramp_s, 0.0, 1.0)
        ph = ph + ramp_s * (x2 - _ramp(x2))
        return np.minimum(wdot * ph, total)

    def pos(t):
        ph = phase(t)
        rad = radius_m + wave_m * np.sin(lobes * ph)
        return np.stack([c[0] + rad * np.cos(ph), c[1] + rad * np.sin(ph),
                         c[2] + layer_h_m * ph / (2 * math.pi)], axis=-1)

    return pos, duration, settle_s


@dataclass
class RunLog:
    t: np.ndarray
    r_true: np.ndarray
    r_ref: np.ndarray
    v_true: np.ndarray
    att_true: np.ndarray         # roll, pitch, yaw
    u_cmd: np.ndarray            # roll_cmd, pitch_cmd, yaw_cmd, thrust_n
    slack_max: np.ndarray
    status: np.ndarray
    qp_status: np.ndarray
    iterations: np.ndarray
    solve_ms: np.ndarray          # wall time of LinearMpc.solve()
    solve_cpu_ms: np.ndarray      # thread CPU time of the same call
    plant: PlantParams = field(default_factory=PlantParams)

    def errors(self, t_from: float = 0.0) -> np.ndarray:
        sel = self.t >= t_from
        return self.r_true[sel] - self.r_ref[sel]


def run(mpc: LinearMpc, pos_fn, duration_s: float, plant: PlantParams | None = None,
        control_period_s: float | None = None, seed: int = 0, r0=None, yaw_fn=None,
        qp_hook=None) -> RunLog:
    """Fly ``pos_fn`` (a function of time -> (n, 3) positions) with the MPC against the plant.

    The MPC receives position, velocity and acceleration references sampled at t + k dt.
    ``qp_hook(mpc)`` (optional) is called after every solve (benchmarks use it).
    """
    pp = plant or PlantParams()
    ppk = pack(pp)
    rng = np.random.default_rng(seed)
    Tc = control_period_s or mpc.p.dt_s
    nsub = max(1, int(round(Tc / pp.substep_s)))
    N = mpc.N
    ks = np.arange(N + 1) * mpc.p.dt_s
    if r0 is None:
        r0 = pos_fn(np.array([0.0]))[0]
    s = plant_hover_state(np.asarray(r0, float), 0.0, pp)
    mpc.reset()
    n = int(math.floor(duration_s / Tc)) + 1
    log = {k: [] for k in ("t", "r_true", "r_ref", "v_true", "att", "u", "slack", "status", "qps",
                           "it", "ms", "cpu")}
    cmd = np.array([0.0, 0.0, 0.0, pp.mass_kg * G])
    for i in range(n):
        t = i * Tc
        r, v, a = derivatives(pos_fn, t + ks)
        yaw_r = 0.0 if yaw_fn is None else float(yaw_fn(t))
        rm, vm, qm, wm = measure(s, pp, rng, dyaw=(cmd[2] - s[8]) / pp.yaw_tau_s)
        st_, ref_ = MpcState(rm, vm, qm, wm, stamp_s=t), MpcReference(r, v, a, yaw_rad=yaw_r)
        c0 = time.thread_time()
        out = mpc.solve(st_, ref_)
        log["cpu"].append((time.thread_time() - c0) * 1e3)
        if qp_hook is not None:
            qp_hook(mpc)
        log["t"].append(t)
        log["r_true"].append(s[0:3].copy())
        log["r_ref"].append(r[0])
        log["v_true"].append(s[3:6].copy())
        log["att"].append(s[6:9].copy())
        cmd = np.array([out.roll_cmd_rad, out.pitch_cmd_rad, out.yaw_cmd_rad, out.thrust_n])
        log["u"].append(cmd)
        log["slack"].append(out.slack_max)
        log["status"].append(out.status)
        log["qps"].append(max(out.qp_status) if out.qp_status else -1)
        log["it"].append(out.iterations)
        log["ms"].append(out.solve_time_ms)
        plant_step(s, cmd, ppk, Tc, nsub)
    A = {k: np.asarray(v) for k, v in log.items()}
    return RunLog(t=A["t"], r_true=A["r_true"], r_ref=A["r_ref"], v_true=A["v_true"],
                  att_true=A["att"], u_cmd=A["u"], slack_max=A["slack"], status=A["status"],
                  qp_status=A["qps"], iterations=A["it"], solve_ms=A["ms"],
                  solve_cpu_ms=A["cpu"], plant=pp)
