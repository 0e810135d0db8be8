"""Disturbance observer for an offset-free NMPC (issue 19): pure, no ROS, time as an argument.

The NMPC of thesis 4.5 has no integral action: a heavier vehicle, weaker motors, a CoM offset or a
steady wind leave a steady position error (issue 19 measured -10 cm in z for +15 % mass, 13.5 cm in x
for a 2 cm CoM offset). The thesis names online parameter estimation as future work; the ETH MAV
control stack (mav_control_rw) estimates external forces and moments with a Kalman filter and feeds
them to the prediction model. This is that observer, reduced to what the NMPC needs:

    v̇_W = C_WB(q) e_z T / m - g e_z + f_W / m          (eq 4.1 + an unknown world force f_W, N)
    ẇ_B = J⁻¹ (M_B - w_B × J w_B + m_B)                 (eq 4.1 + an unknown body moment m_B, N m)
    ḟ_W = n_f,  ṁ_B = n_m                               (random walks, densities sigma_f, sigma_m)

with the NMPC's own [M_B, T] passed through the motors' first-order lag (tau_u_s) as the known input
and the estimator's v_W and w_B as measurements. Given q, the model is linear: six independent
two-state Kalman filters (velocity or rate, and its disturbance per axis). Estimates are clipped to
``f_max_n`` / ``m_max_nm`` so that the NMPC never plans around a runaway estimate.

What it must not do: learn the ground (a landed vehicle's contact force is no disturbance; the caller
holds it while ``airborne`` is false) or a failed motor (the NMPC node resets and holds it while the
failure recovery runs: the recovery's own model replaces it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safemav.common.params import param
from safemav.common.vehicle import G


@dataclass(frozen=True)
class DisturbanceParams:
    enabled: bool = param(True, doc="estimate an external force/moment and give it to the NMPC model")
    sigma_v_mps: float = param(0.02, gt=0, hi=10, unit="m/s", assumed=True,
                               doc="velocity measurement noise (the estimator's /odometry at 100 Hz)")
    sigma_w_radps: float = param(0.02, gt=0, hi=10, unit="rad/s", assumed=True,
                                 doc="body-rate measurement noise")
    sigma_f_n: float = param(1.0, gt=0, hi=100, unit="N/sqrt(s)", assumed=True,
                             doc="random-walk density of the force: about 1 s to follow a step of a few N")
    sigma_m_nm: float = param(0.1, gt=0, hi=10, unit="N m/sqrt(s)", assumed=True,
                              doc="random-walk density of the moment")
    tau_u_s: float = param(0.03, lo=0, hi=1.0, unit="s", assumed=True,
                           doc="first-order lag of the produced wrench behind the command (motor spin-up)")
    f_max_n: float = param(6.0, gt=0, hi=100, unit="N", assumed=True,
                           doc="clip of |f_W| per axis (6 N: a third of the weight of the thesis vehicle)")
    m_max_nm: float = param(0.4, gt=0, hi=10, unit="N m", assumed=True,
                            doc="clip of |m_B| per axis (half the NMPC's roll/pitch moment box)")
    min_height_m: float = param(0.2, lo=0, hi=10, unit="m", assumed=True,
                                doc="airborne: this far above the height the vehicle started from")


class DisturbanceObserver:
    def __init__(self, p: DisturbanceParams, mass_kg: float, inertia_kgm2):
        self.p = p
        self.m = float(mass_kg)
        J = np.asarray(inertia_kgm2, dtype=float)
        self.J = np.diag(J) if J.ndim == 1 else J
        self.J_diag = np.diag(self.J).copy()
        self.reset()

    def reset(self) -> None:
        """Forget everything: zero disturbance, large uncertainty."""
        self.x = np.zeros((6, 2))                 # per axis [measured quantity, disturbance]: v_xyz, w_xyz
        P0 = np.diag([1.0, 1.0])
        self.P = np.tile(P0, (6, 1, 1))
        self.P[:3, 1, 1] = (0.5 * self.p.f_max_n) ** 2
        self.P[3:, 1, 1] = (0.5 * self.p.m_max_nm) ** 2
        self.u_eff: np.ndarray | None = None
        self.t: float | None = None
        self.initialised = False

    @property
    def f_W(self) -> np.ndarray:
        return self.x[:3, 1].copy()

    @property
    def m_B(self) -> np.ndarray:
        return self.x[3:, 1].copy()

    def update(self, t_s: float, v_W, w_B, q_WB, u_cmd, airborne: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """One step at time t_s (s) with the measured v_W (m/s), w_B (rad/s), q_WB [x,y,z,w] and the
        command [M_B (N m), T (N)] in force since the last call. Returns (f_W N, m_B N m)."""
        v = np.asarray(v_W, dtype=float)
        w = np.asarray(w_B, dtype=float)
        u = np.asarray(u_cmd, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w)) and np.all(np.isfinite(u))
                and np.all(np.isfinite(q_WB))):
            return self.f_W, self.m_B
        p = self.p
        if self.t is None or not airborne or t_s <= self.t or t_s - self.t > 0.5:
            # first sample, on the ground or after a gap: re-anchor the measured states, keep the
            # disturbances (held on the ground, as they were in the air)
            self.t = t_s
            self.x[:3, 0], self.x[3:, 0] = v, w
            self.u_eff = u.copy()
            return self.f_W, self.m_B
        dt = t_s - self.t
        self.t = t_s
        # the produced wrench lags the command (motors); the command held over dt
        a_lag = 1.0 if p.tau_u_s <= 0 else 1.0 - np.exp(-dt / p.tau_u_s)
        self.u_eff = self.u_eff + a_lag * (u - self.u_eff)
        M, T = self.u_eff[0:3], self.u_eff[3]
        qx, qy, qz, qw = (float(c) for c in q_WB)
        z_B = np.array([2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy)])
        a_known = z_B * (T / self.m) - np.array([0.0, 0.0, G])              # m/s^2, world
        wp = self.x[3:, 0]
        wdot_known = np.linalg.solve(self.J, M - np.cross(wp, self.J @ wp))  # rad/s^2, body
        # predict: [y, d] -> [y + dt (known + d / k), d], k = m (force) or J_ii (moment)
        k = np.concatenate([np.full(3, self.m), self.J_diag])
        known = np.concatenate([a_known, wdot_known])
        b = dt / k
        self.x[:, 0] += dt * known + b * self.x[:, 1]
        q_d = np.concatenate([np.full(3, p.sigma_f_n ** 2), np.full(3, p.sigma_m_nm ** 2)]) * dt
        P = self.P
        P00, P01, P11 = P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]
        n00 = P00 + 2 * b * P01 + b * b * P11
        n01 = P01 + b * P11
        n11 = P11 + q_d
        # update with the measured velocity / rate
        r = np.concatenate([np.full(3, p.sigma_v_mps ** 2), np.full(3, p.sigma_w_radps ** 2)])
        S = n00 + r
        K0, K1 = n00 / S, n01 / S
        e = np.concatenate([v, w]) - self.x[:, 0]
        self.x[:, 0] += K0 * e
        self.x[:, 1] += K1 * e
        P[:, 0, 0] = (1 - K0) * n00
        P[:, 0, 1] = P[:, 1, 0] = (1 - K0) * n01
        P[:, 1, 1] = n11 - K1 * n01
        np.clip(self.x[:3, 1], -p.f_max_n, p.f_max_n, out=self.x[:3, 1])
        np.clip(self.x[3:, 1], -p.m_max_nm, p.m_max_nm, out=self.x[3:, 1])
        self.initialised = True
        return self.f_W, self.m_B
