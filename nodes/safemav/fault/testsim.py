"""A small rotational rigid-body + rotor simulation that produces synthetic EKF inputs.

Used by the fault tests and benchmark (no ROS, no translational dynamics: the health EKF only
sees body rates and the body-z specific force, which does not depend on attitude).  It is
deliberately *not* the EKF's model:

  * a physical inertia tensor (the Table 4.2 one violates the triangle inequality),
  * rotor speed states with a slower time constant than tau_f, a brake-and-restart reversal,
    rotor reaction torques (J_r w_dot) in yaw, per-motor k_T / k_M errors, a 2 % mass error,
  * gust-like torque disturbances (Ornstein-Uhlenbeck + random steps),
  * IMU noise and biases, an IMU 2 cm above the CoM (centripetal terms in a_z),
  * a 100 Hz rate controller + the real Allocator, the EKF at 400 Hz, physics at 2 kHz.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safemav.allocation.core import AllocationParams, Allocator
from safemav.common import vehicle as veh
from safemav.common.vehicle import N_MOTORS

from .core import FaultParams, HealthEkf


@dataclass
class SimConfig:
    seed: int = 0
    duration_s: float = 3.0
    profile: str = "hover"            # hover | aggressive
    fail_motor: int = -1              # 0-based, -1 = none
    fail_time_s: float = 1.5
    fail_min_thrust_n: float = 2.0    # the failure starts at the first tick >= fail_time_s with
                                      # f_ref >= this (a motor commanded ~0 N cannot be diagnosed)
    react: bool = True                # tell the allocator about detected failures
    strategy: str = "reverse_opposite"
    healthy_bidirectional: bool = False   # thesis 4.8.2: reversal enabled (opposite motor) on failure
    # plant
    J_true: tuple = (0.034, 0.036, 0.066)
    mass_scale: float = 1.02
    tau_motor_s: float = 0.012
    tau_reverse_s: float = 0.06
    tau_off_s: float = 0.03
    rotor_inertia: float = 2.5e-5
    kT_err: float = 0.04              # per-motor relative error (uniform +-)
    kM_err: float = 0.10
    imu_offset_m: tuple = (0.005, -0.004, 0.02)
    # disturbances and sensors
    gust_std_nm: tuple = (0.12, 0.12, 0.03)
    gust_tau_s: float = 0.4
    gust_step_nm: float = 0.3
    torque_bias_nm: tuple = (0.0, 0.0, 0.0)   # e.g. a CoM offset
    gyro_noise: float = 0.012
    gyro_bias: float = 0.004
    acc_noise: float = 0.15
    acc_bias: float = 0.05
    # aggressive profile scale
    aggressiveness: float = 1.0


@dataclass
class SimLog:
    t: np.ndarray
    L: np.ndarray
    L_hi: np.ndarray
    failed: np.ndarray
    w_true: np.ndarray
    f_ref: np.ndarray
    f_true: np.ndarray
    detections: list = field(default_factory=list)   # (time, motor)
    max_ang_acc: float = 0.0
    n_reversals: int = 0
    ekf_rejected: int = 0
    t_fail: float = float("nan")      # actual failure onset


def run(cfg: SimConfig, fault_params: FaultParams | None = None, ekf: HealthEkf | None = None,
        alloc: Allocator | None = None) -> SimLog:
    rng = np.random.default_rng(cfg.seed)
    fp = fault_params or FaultParams()
    v = fp.vehicle
    prop = v.propulsion
    ekf = ekf or HealthEkf(fp)
    ekf.reset()
    al = alloc or Allocator(AllocationParams(vehicle=v, failure_strategy=cfg.strategy,
                                             healthy_bidirectional=cfg.healthy_bidirectional))
    al.reset()
    J_model = np.array(v.inertia_kgm2)
    J = np.array(cfg.J_true)
    m = v.mass_kg * cfg.mass_scale
    pos = veh.motor_positions(v.arm_length_m)
    s = veh.spin_signs()
    kT_true_pos = prop.k_T_pos * (1 + rng.uniform(-cfg.kT_err, cfg.kT_err, N_MOTORS))
    kT_true_neg = prop.k_T_neg * (1 + rng.uniform(-cfg.kT_err, cfg.kT_err, N_MOTORS))
    kM_true_pos = prop.k_M_pos * (1 + rng.uniform(-cfg.kM_err, cfg.kM_err, N_MOTORS))
    kM_true_neg = prop.k_M_neg * (1 + rng.uniform(-cfg.kM_err, cfg.kM_err, N_MOTORS))
    r_imu = np.array(cfg.imu_offset_m)
    bg = rng.normal(0, cfg.gyro_bias, 3)
    ba = rng.normal(0, cfg.acc_bias)

    dt_phys, n_ekf, n_ctl = 0.0005, 5, 20        # 2 kHz physics, 400 Hz EKF, 100 Hz control
    n = int(round(cfg.duration_s / dt_phys))
    w = np.zeros(3)
    hover = v.hover_thrust_n / N_MOTORS
    omega = np.sqrt(hover / kT_true_pos)          # start in hover
    f_ref = np.full(N_MOTORS, hover)
    d = np.zeros(3)
    step_gust = np.zeros(3)
    step_until = -1.0
    ph = rng.uniform(0, 2 * np.pi, 8)
    logs = {k: [] for k in ("t", "L", "L_hi", "failed", "w", "fref", "ftrue")}
    detections = []
    max_acc = 0.0
    prev_dir = np.zeros(N_MOTORS, bool)
    n_rev = 0
    w_dot = np.zeros(3)
    omega_dot = np.zeros(N_MOTORS)
    t_fail = float("inf")
    for k in range(n):
        t = k * dt_phys
        if (cfg.fail_motor >= 0 and not np.isfinite(t_fail) and t >= cfg.fail_time_s
                and k % n_ctl == 0 and f_ref[cfg.fail_motor] >= cfg.fail_min_thrust_n):
            t_fail = t
        failed_now = t >= t_fail
        # ---------------------------------------------------------- 100 Hz control
        if k % n_ctl == 0:
            if cfg.profile == "aggressive":
                ramp = min(t / 0.5, 1.0)                    # fade the manoeuvre in over 0.5 s
                A = cfg.aggressiveness * ramp * ramp * (3 - 2 * ramp)
                w_ref = A * np.array([
                    3.0 * np.sin(2 * np.pi * 1.3 * t + ph[0]) + 1.5 * np.sin(2 * np.pi * 3.1 * t + ph[1]),
                    3.0 * np.sin(2 * np.pi * 1.1 * t + ph[2]) + 1.5 * np.sin(2 * np.pi * 2.7 * t + ph[3]),
                    1.5 * np.sin(2 * np.pi * 0.6 * t + ph[4])])
                wd_ref = A * np.array([
                    3.0 * 2 * np.pi * 1.3 * np.cos(2 * np.pi * 1.3 * t + ph[0]) + 1.5 * 2 * np.pi * 3.1 * np.cos(2 * np.pi * 3.1 * t + ph[1]),
                    3.0 * 2 * np.pi * 1.1 * np.cos(2 * np.pi * 1.1 * t + ph[2]) + 1.5 * 2 * np.pi * 2.7 * np.cos(2 * np.pi * 2.7 * t + ph[3]),
                    1.5 * 2 * np.pi * 0.6 * np.cos(2 * np.pi * 0.6 * t + ph[4])])
                T_ref = v.hover_thrust_n + A * (6.0 * np.sin(2 * np.pi * 0.9 * t + ph[5]) + 3.0 * np.sin(2 * np.pi * 2.3 * t + ph[6]))
            else:
                w_ref = np.zeros(3)
                wd_ref = np.zeros(3)
                T_ref = v.hover_thrust_n
            gyro_ctl = w + bg + rng.normal(0, cfg.gyro_noise, 3)
            kw = np.array([25.0, 25.0, 10.0])
            M_cmd = J_model * (kw * (w_ref - gyro_ctl) + wd_ref) + np.cross(gyro_ctl, J_model * gyro_ctl)
            res = al.allocate(np.r_[M_cmd, T_ref], t)
            f_ref = res.f.copy()
            n_rev += int(np.sum(res.reversed != prev_dir))
            prev_dir = res.reversed.copy()
        # ---------------------------------------------------------- rotors (truth)
        f_cmd = f_ref.copy()
        if failed_now:
            f_cmd[cfg.fail_motor] = 0.0
        kT_cmd = np.where(f_cmd < 0, prop.k_T_neg, prop.k_T_pos)       # the ESC uses the model
        omega_c = np.sign(f_cmd) * np.sqrt(np.abs(f_cmd) / kT_cmd)
        reversing = omega_c * omega < 0
        tau = np.where(reversing, cfg.tau_reverse_s, cfg.tau_motor_s)
        if failed_now:
            tau[cfg.fail_motor] = cfg.tau_off_s
            omega_c[cfg.fail_motor] = 0.0
            reversing[cfg.fail_motor] = False
        target = np.where(reversing, 0.0, omega_c)
        omega_dot = (target - omega) / tau
        omega = omega + dt_phys * omega_dot
        restart = reversing & (np.abs(omega) < 40.0)               # brake done: restart the other way
        omega = np.where(restart, np.sign(omega_c) * 40.0, omega)
        neg = omega < 0
        f_true = np.where(neg, kT_true_neg, kT_true_pos) * np.sign(omega) * omega * omega
        kM = np.where(neg, kM_true_neg, kM_true_pos)
        M = np.array([np.sum(pos[:, 1] * f_true), -np.sum(pos[:, 0] * f_true),
                      np.sum(s * kM * f_true) + np.sum(s * cfg.rotor_inertia * omega_dot)])
        T = float(np.sum(f_true))
        # ---------------------------------------------------------- gusts
        a = np.exp(-dt_phys / cfg.gust_tau_s)
        d = a * d + np.sqrt(1 - a * a) * np.array(cfg.gust_std_nm) * rng.normal(size=3)
        if t > step_until and rng.random() < dt_phys / 1.0:         # about one step gust per second
            step_until = t + rng.uniform(0.2, 0.5)
            step_gust = rng.choice([-1.0, 1.0], 3) * cfg.gust_step_nm * np.array([1.0, 1.0, 0.2])
        gust = d + (step_gust if t <= step_until else 0.0) + np.array(cfg.torque_bias_nm)
        # ---------------------------------------------------------- rigid body (semi-implicit Euler)
        w_dot = (M + gust - np.cross(w, J * w)) / J
        w = w + dt_phys * w_dot
        if k % n_ekf == 0:
            max_acc = max(max_acc, float(np.max(np.abs(w_dot[:2]))))
        # ---------------------------------------------------------- IMU + EKF at 400 Hz
        if k % n_ekf == n_ekf - 1:
            gyro = w + bg + rng.normal(0, cfg.gyro_noise, 3)
            a_imu = T / m + (np.cross(w_dot, r_imu) + np.cross(w, np.cross(w, r_imu)))[2]
            acc_z = a_imu + ba + rng.normal(0, cfg.acc_noise)
            est = ekf.step(n_ekf * dt_phys, f_ref, gyro, acc_z)
            for i in est.newly_failed:
                detections.append((t, i))
                if cfg.react:
                    al.set_failed(i)
            logs["t"].append(t)
            logs["L"].append(est.L)
            logs["L_hi"].append(est.L_hi)
            logs["failed"].append(est.failed)
            logs["w"].append(w.copy())
            logs["fref"].append(f_ref.copy())
            logs["ftrue"].append(f_true.copy())
    return SimLog(t=np.array(logs["t"]), L=np.array(logs["L"]), L_hi=np.array(logs["L_hi"]),
                  failed=np.array(logs["failed"]), w_true=np.array(logs["w"]), f_ref=np.array(logs["fref"]),
                  f_true=np.array(logs["ftrue"]), detections=detections, max_ang_acc=max_acc,
                  n_reversals=n_rev, ekf_rejected=ekf.n_rejected,
                  t_fail=t_fail if np.isfinite(t_fail) else float("nan"))


def sweep(seeds=(20, 30, 40, 50), fault_params: FaultParams | None = None, window_s: float = 0.5) -> dict:
    """Detection statistics over hover/aggressive x 6 motors x seeds (seed + motor per run).

    A run is 'fast' if the failed motor is the first one declared within 0.2 s of the onset,
    'late' if within window_s, 'missed' otherwise; 'wrong' counts runs where another motor was
    declared first.  Uses max_failures = 6 so that wrong declarations would show.
    """
    from dataclasses import replace
    fp = replace(fault_params or FaultParams(), max_failures=6)
    delays, out = [], {"fast": 0, "late": 0, "missed": 0, "wrong": 0, "runs": 0}
    for s in seeds:
        for prof in ("hover", "aggressive"):
            for m in range(N_MOTORS):
                lg = run(SimConfig(profile=prof, fail_motor=m, seed=s + m, fail_time_s=1.5,
                                   duration_s=1.5 + window_s + 0.05), fp)
                out["runs"] += 1
                det = [(t - lg.t_fail, i) for t, i in lg.detections]
                if det and det[0][1] != m:
                    out["wrong"] += 1
                elif det and det[0][0] < 0.2:
                    out["fast"] += 1
                    delays.append(det[0][0])
                elif det and det[0][0] < window_s:
                    out["late"] += 1
                    delays.append(det[0][0])
                else:
                    out["missed"] += 1
    out["median_delay_s"] = float(np.median(delays)) if delays else float("nan")
    out["max_fast_delay_s"] = float(max([d for d in delays if d < 0.2], default=float("nan")))
    return out
