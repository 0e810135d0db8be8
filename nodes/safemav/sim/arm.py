"""Simulated delta arm on the MAV with a spring-mounted pen against a wall (thesis 2.3, 5.4, 5.9) —
a pure core of the simulator (no rclpy, no clock), used by the sim node when ``sim.arm.enabled``.

Per control tick (``SimArm.step``):
* servos (AX-18A-like position servos): the commanded joint angles go through a speed limit and a
  first-order position-loop lag; the end effector is the forward kinematics (eq 2.10–2.13) of the
  servo angles actually reached;
* the pen: a spring of k_s (Table 5.1: 42.95 N/m) along the wall normal, f_c = k_s · max(0, pen
  penetration), with optional Coulomb-like friction along the wall (regularised);
* the reaction on the MAV: the contact force at the pen tip (force in W, moment r_BE × F in B) and
  the moment of the end effector mass moved away from its nominal position, (r_BE - r_BE0) × m_e g
  (eq 5.3b) — the vehicle's mass already includes the arm at its nominal position;
* a force sensor (the thesis's load cell): the contact force plus white noise.

Frames: A arm base, E end effector, B body (FLU at the CoM), W world (ENU).  The wall: a plane
through ``wall_point_m`` with unit normal ``wall_normal`` pointing *out of* the wall (towards the
MAV).  The true mount T_BA may differ from the controller's (a calibration error).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.params import param
from safemav.common.vehicle import G

from safemav.arm import kinematics as AK


@dataclass(frozen=True)
class SimArmParams:
    enabled: bool = param(False, doc="simulate the delta arm and the pen (aerial writing graph)")
    q_BA: tuple[float, ...] = param([0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)], length=4, lo=-1, hi=1,
                                    assumed=True, doc="true arm mount orientation (controller: arm mount q_BA)")
    r_BA_m: tuple[float, ...] = param([0.22, 0.0, -0.08], length=3, lo=-1, hi=1, unit="m", assumed=True,
                                      doc="true arm base position in B")
    m_e_kg: float = param(0.058, lo=0, hi=2, unit="kg", doc="end effector mass (Table 5.1): CoM shift moment")
    servo_tau_s: float = param(0.03, gt=0.001, hi=1, unit="s", assumed=True,
                               doc="AX-18A position-loop lag (first order)")
    servo_max_speed_radps: float = param(10.2, gt=0, hi=20, unit="rad/s",
                                         doc="AX-18A no-load speed 97 rpm at 12 V")
    k_s: float = param(42.95, gt=0, hi=10000, unit="N/m", doc="pen spring (Table 5.1)")
    pen_travel_m: float = param(0.03, gt=0, hi=0.2, unit="m", assumed=True,
                                doc="spring travel; beyond it the pen bottoms out (stiff, 100 k_s)")
    friction_coeff: float = param(0.1, lo=0, hi=2, assumed=True,
                                  doc="pen-on-wall friction coefficient (felt tip on a whiteboard)")
    friction_v_eps_mps: float = param(0.005, gt=0, hi=1, unit="m/s", assumed=True,
                                      doc="friction regularisation speed")
    wall_enabled: bool = param(True)
    wall_point_m: tuple[float, ...] = param([1.0, 0.0, 0.0], length=3, lo=-1e4, hi=1e4, unit="m",
                                            doc="a point of the wall plane (W)")
    wall_normal: tuple[float, ...] = param([-1.0, 0.0, 0.0], length=3, lo=-1, hi=1,
                                           doc="unit wall normal pointing out of the wall (W)")
    force_noise_n: float = param(0.02, lo=0, hi=5, unit="N", assumed=True, doc="force sensor noise (1 sigma)")
    seed: int = param(0, lo=0, doc="force sensor noise seed")

    def validate(self):
        if abs(float(np.linalg.norm(self.q_BA)) - 1.0) > 1e-6:
            raise ValueError("q_BA must be a unit quaternion [x, y, z, w]")
        if abs(float(np.linalg.norm(self.wall_normal)) - 1.0) > 1e-6:
            raise ValueError("wall_normal must be a unit vector")


@dataclass
class ArmOutput:
    theta: np.ndarray         # (3,) servo angles reached
    r_AE: np.ndarray          # (3,) end effector in A
    r_WE: np.ndarray          # (3,) pen tip in W
    f_c: float                # true contact force along the wall normal, N
    F_W: np.ndarray           # (3,) force of the wall on the vehicle (W)
    M_B: np.ndarray           # (3,) moment on the vehicle about the CoM (B)
    force_meas: float         # force sensor reading, N
    penetration_m: float      # pen spring compression (> 0 in contact)


class SimArm:
    """The simulated arm.  ``command(theta)`` sets the servo goal; ``step`` advances one tick."""

    def __init__(self, p: SimArmParams = SimArmParams(), delta: AK.DeltaParams = AK.DeltaParams()):
        p.validate()
        self.p = p
        self.delta = delta
        self.geo = delta.geometry
        self.C_BA = quat.to_matrix(quat.normalize(np.array(p.q_BA, dtype=float)))
        self.r_BA = np.array(p.r_BA_m, dtype=float)
        self.theta = np.array(delta.nominal_theta_rad, dtype=float)
        self.theta_cmd = self.theta.copy()
        self.r_AE0 = AK.forward(self.theta, self.geo)
        self.r_BE0 = self.C_BA @ self.r_AE0 + self.r_BA
        self._r_AE_prev = self.r_AE0.copy()
        self.n = np.array(p.wall_normal, dtype=float)
        self.wall = np.array(p.wall_point_m, dtype=float)
        self._rng = np.random.default_rng(p.seed)
        self.n_commands = 0
        self.n_rejected = 0

    def command(self, theta_cmd) -> bool:
        """Servo goal angles (rad); refuse (keep the old goal) if not 3 finite numbers in the limits."""
        th = np.asarray(theta_cmd, dtype=float).reshape(-1)
        lim = self.delta.limits
        if th.shape != (3,) or not np.all(np.isfinite(th)) or np.any(th < lim.theta_min_rad - 1e-6) \
                or np.any(th > lim.theta_max_rad + 1e-6):
            self.n_rejected += 1
            return False
        self.theta_cmd = th
        self.n_commands += 1
        return True

    def step(self, dt: float, r_WB, q_WB, v_WB, w_B) -> ArmOutput:
        p = self.p
        # servos: first-order lag, speed-limited
        d = (self.theta_cmd - self.theta) * (1.0 - math.exp(-dt / p.servo_tau_s))
        lim = p.servo_max_speed_radps * dt
        self.theta = self.theta + np.clip(d, -lim, lim)
        r_AE = AK.forward(self.theta, self.geo)
        if not np.all(np.isfinite(r_AE)):       # never: the goal is checked; keep the vehicle flying
            r_AE = self.r_AE0.copy()
        v_AE = (r_AE - self._r_AE_prev) / dt
        self._r_AE_prev = r_AE
        C_WB = quat.to_matrix(np.asarray(q_WB, dtype=float))
        r_BE = self.C_BA @ r_AE + self.r_BA
        r_WE = np.asarray(r_WB, dtype=float) + C_WB @ r_BE
        F_W = np.zeros(3)
        f_c, pen = 0.0, 0.0
        if p.wall_enabled:
            pen = float(-(r_WE - self.wall) @ self.n)
            if pen > 0.0:
                f_c = p.k_s * min(pen, p.pen_travel_m) + 100.0 * p.k_s * max(0.0, pen - p.pen_travel_m)
                F_W = f_c * self.n
                if p.friction_coeff > 0:
                    v_E = np.asarray(v_WB, dtype=float) + C_WB @ (np.cross(np.asarray(w_B, dtype=float), r_BE)
                                                                   + self.C_BA @ v_AE)
                    v_t = v_E - (v_E @ self.n) * self.n
                    F_W = F_W - p.friction_coeff * f_c * v_t / (np.linalg.norm(v_t) + p.friction_v_eps_mps)
        C_BW = C_WB.T
        M_B = np.cross(r_BE, C_BW @ F_W) + np.cross(r_BE - self.r_BE0, C_BW @ np.array([0.0, 0.0, -p.m_e_kg * G]))
        meas = f_c + (self._rng.normal(0.0, p.force_noise_n) if p.force_noise_n > 0 else 0.0)
        return ArmOutput(self.theta.copy(), r_AE, r_WE, f_c, F_W, M_B, float(meas), pen)


__all__ = ["SimArm", "SimArmParams", "ArmOutput"]
