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

import math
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
    keep_force_on_failure: bool = param(True, doc="at a motor failure keep the force estimated before it (the "
                                                  "NMPC node; the moment is reset); False: reset both, as "
                                                  "before session 12")


class DisturbanceObserver:
    """Six two-state Kalman filters (per axis: the measured velocity or rate, and its disturbance).

    Written in Python floats, not numpy: on arrays of six the per-call overhead of numpy was most of
    the 66 µs an update took (about a fifth of the 100 Hz tick in the real-time graph, issue 18);
    ``tests/unit/test_nmpc_disturbance.py`` keeps it equal to the same filter written with arrays."""

    def __init__(self, p: DisturbanceParams, mass_kg: float, inertia_kgm2):
        self.p = p
        self.m = float(mass_kg)
        J = np.asarray(inertia_kgm2, dtype=float)
        self.J = np.diag(J) if J.ndim == 1 else J
        self.J_diag = np.diag(self.J).copy()
        self._J = [[float(v) for v in row] for row in self.J]
        self._Jinv = [[float(v) for v in row] for row in np.linalg.inv(self.J)]
        self._k = [self.m] * 3 + [float(v) for v in self.J_diag]
        self._qd = [p.sigma_f_n ** 2] * 3 + [p.sigma_m_nm ** 2] * 3          # per second
        self._r = [p.sigma_v_mps ** 2] * 3 + [p.sigma_w_radps ** 2] * 3
        self._clip = [p.f_max_n] * 3 + [p.m_max_nm] * 3
        self.reset()

    def reset(self, f_W=None) -> None:
        """Forget everything: zero disturbance (or the force ``f_W`` N to start from), large uncertainty."""
        p = self.p
        self._y = [0.0] * 6                       # per axis: v_xyz (m/s), w_xyz (rad/s)
        self._d = [0.0] * 6                       # disturbance: f_W (N), m_B (N m)
        if f_W is not None:
            self._d[:3] = [min(p.f_max_n, max(-p.f_max_n, float(c))) for c in f_W]
        self._P00 = [1.0] * 6
        self._P01 = [0.0] * 6
        self._P11 = [(0.5 * p.f_max_n) ** 2] * 3 + [(0.5 * p.m_max_nm) ** 2] * 3
        self.u_eff: list | None = None
        self.t: float | None = None
        self.initialised = False

    @property
    def f_W(self) -> np.ndarray:
        return np.array(self._d[:3])

    @property
    def m_B(self) -> np.ndarray:
        return np.array(self._d[3:])

    def update(self, t_s: float, v_W, w_B, q_WB, u_cmd, airborne: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """One step at time t_s (s) with the measured v_W (m/s), w_B (rad/s), q_WB [x,y,z,w] and the
        command [M_B (N m), T (N)] in force since the last call. Returns (f_W N, m_B N m)."""
        meas = [float(c) for c in v_W] + [float(c) for c in w_B]
        u = [float(c) for c in u_cmd]
        qx, qy, qz, qw = (float(c) for c in q_WB)
        if not all(math.isfinite(c) for c in meas + u + [qx, qy, qz, qw]):
            return self.f_W, self.m_B
        p = self.p
        if self.t is None or not airborne or t_s <= self.t or t_s - self.t > 0.5:
            # first sample, on the ground or after a gap: re-anchor the measured states, keep the
            # disturbances (held on the ground, as they were in the air)
            self.t = t_s
            self._y = meas
            self.u_eff = u
            return self.f_W, self.m_B
        dt = t_s - self.t
        self.t = t_s
        # the produced wrench lags the command (motors); the command held over dt
        a_lag = 1.0 if p.tau_u_s <= 0 else 1.0 - math.exp(-dt / p.tau_u_s)
        ue = self.u_eff = [a + a_lag * (b - a) for a, b in zip(self.u_eff, u)]
        Mx, My, Mz, T = ue
        # known accelerations: world force / m minus gravity, body J^-1 (M - w x J w)
        zx, zy, zz = 2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy)
        Tm = T / self.m
        y = self._y
        wx, wy, wz = y[3], y[4], y[5]
        J, Ji = self._J, self._Jinv
        hx = J[0][0] * wx + J[0][1] * wy + J[0][2] * wz
        hy = J[1][0] * wx + J[1][1] * wy + J[1][2] * wz
        hz = J[2][0] * wx + J[2][1] * wy + J[2][2] * wz
        tx, ty, tz = Mx - (wy * hz - wz * hy), My - (wz * hx - wx * hz), Mz - (wx * hy - wy * hx)
        known = (zx * Tm, zy * Tm, zz * Tm - G,
                 Ji[0][0] * tx + Ji[0][1] * ty + Ji[0][2] * tz,
                 Ji[1][0] * tx + Ji[1][1] * ty + Ji[1][2] * tz,
                 Ji[2][0] * tx + Ji[2][1] * ty + Ji[2][2] * tz)
        d, P00, P01, P11 = self._d, self._P00, self._P01, self._P11
        for i in range(6):
            # predict: [y, d] -> [y + dt (known + d / k), d], k = m (force) or J_ii (moment)
            b = dt / self._k[i]
            yi = y[i] + dt * known[i] + b * d[i]
            n00 = P00[i] + 2 * b * P01[i] + b * b * P11[i]
            n01 = P01[i] + b * P11[i]
            n11 = P11[i] + self._qd[i] * dt
            # update with the measured velocity / rate
            S = n00 + self._r[i]
            K0, K1 = n00 / S, n01 / S
            e = meas[i] - yi
            y[i] = yi + K0 * e
            c = self._clip[i]
            d[i] = min(c, max(-c, d[i] + K1 * e))
            P00[i] = (1 - K0) * n00
            P01[i] = (1 - K0) * n01
            P11[i] = n11 - K1 * n01
        self.initialised = True
        return self.f_W, self.m_B
