"""Hexacopter model shared by controllers, estimators and the simulator (thesis 2.2.3, 4.5).

Geometry and numbering of Fig 4.3 / eq 4.8: motor i sits at angle 30° + 60°(i-1) from body x,
counter-clockwise; odd motors produce +Mz for positive thrust.  Motor model eq 2.8
(f = k_T sgn(ω) ω², M = -k_M sgn(ω) f, with per-direction coefficients) and eq 2.9
(ω = a2 c² + a1 c + a0, coefficients looked up by battery voltage).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import param, section

G = 9.81
N_MOTORS = 6


@dataclass(frozen=True)
class Propulsion:
    """Per-direction motor coefficients (Table 2.1 / 4.2) and thrust limits."""
    k_T_pos: float = param(9.7408e-6, gt=0, unit="N/(rad/s)^2", doc="normal rotation thrust coefficient")
    k_M_pos: float = param(1.4873e-2, gt=0, unit="Nm/N", doc="normal rotation moment coefficient")
    k_T_neg: float = param(6.3309e-6, gt=0, unit="N/(rad/s)^2", doc="inverted rotation thrust coefficient")
    k_M_neg: float = param(2.7928e-2, gt=0, unit="Nm/N", doc="inverted rotation moment coefficient")
    f_min_pos: float = param(0.0, lo=0, unit="N")
    f_max_pos: float = param(7.5, gt=0, lo=0, hi=50, unit="N")
    f_min_neg: float = param(-5.0, hi=0, unit="N")
    f_max_neg: float = param(0.0, hi=0, unit="N")
    bidirectional: bool = param(True, doc="ESCs can reverse (propulsion #2)")
    t_hyst_s: float = param(0.1, lo=0, hi=5, unit="s", doc="motor inversion hysteresis")
    t_reverse_s: float = param(0.0, lo=0, hi=1, unit="s", assumed=True,
                               doc="how long a motor that changes direction gives no usable thrust (spin-down, "
                                   "ESC restart, spin-up: thesis 4.5.3 'significantly slower'); the allocation "
                                   "makes the wrench with the other motors meanwhile. 0 = reversal is instant")
    # eq 2.9 lookup: omega = a2 c^2 + a1 c + a0 at each voltage; c is the normalised command in [0, 1].
    # ASSUMED: the thesis shows the curves (Fig 2.8) but gives no numbers.
    pwm_voltages_v: tuple[float, ...] = param([13.2, 14.0, 14.8, 15.6, 16.4, 16.8], gt=0, assumed=True)
    pwm_a2: tuple[float, ...] = param([-198.0, -210.0, -222.0, -234.0, -246.0, -252.0], assumed=True)
    pwm_a1: tuple[float, ...] = param([990.0, 1050.0, 1110.0, 1170.0, 1230.0, 1260.0], assumed=True)
    pwm_a0: tuple[float, ...] = param([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], assumed=True)

    def validate(self):
        n = len(self.pwm_voltages_v)
        if not (len(self.pwm_a2) == len(self.pwm_a1) == len(self.pwm_a0) == n) or n < 1:
            raise ValueError("pwm_voltages_v, pwm_a2, pwm_a1, pwm_a0 must have the same length >= 1")
        if any(b <= a for a, b in zip(self.pwm_voltages_v, self.pwm_voltages_v[1:])):
            raise ValueError("pwm_voltages_v must be strictly increasing")
        if self.f_min_pos > self.f_max_pos or self.f_min_neg > self.f_max_neg:
            raise ValueError("thrust bounds must satisfy f_min <= f_max in each direction")

    # ------------------------------------------------------------------ eq 2.8
    def k_T(self, reversed_: bool) -> float:
        return self.k_T_neg if reversed_ else self.k_T_pos

    def k_M(self, reversed_: bool) -> float:
        return self.k_M_neg if reversed_ else self.k_M_pos

    def thrust_from_omega(self, omega):
        omega = np.asarray(omega, dtype=float)
        kT = np.where(omega < 0, self.k_T_neg, self.k_T_pos)
        return kT * np.sign(omega) * omega * omega

    def omega_from_thrust(self, f):
        """Signed ω (rad/s) for signed thrust f (negative thrust = reversed rotation)."""
        f = np.asarray(f, dtype=float)
        kT = np.where(f < 0, self.k_T_neg, self.k_T_pos)
        return np.sign(f) * np.sqrt(np.abs(f) / kT)

    # ------------------------------------------------------------------ eq 2.9
    def pwm_coefficients(self, voltage_v: float) -> tuple[float, float, float]:
        V = np.asarray(self.pwm_voltages_v)
        v = float(np.clip(voltage_v, V[0], V[-1]))
        return (float(np.interp(v, V, self.pwm_a2)), float(np.interp(v, V, self.pwm_a1)),
                float(np.interp(v, V, self.pwm_a0)))

    def omega_from_command(self, c, voltage_v: float):
        """|ω| reached for normalised command |c| in [0, 1] at this battery voltage (sign of c kept)."""
        a2, a1, a0 = self.pwm_coefficients(voltage_v)
        c = np.asarray(c, dtype=float)
        m = np.clip(np.abs(c), 0.0, 1.0)
        w = np.where(m > 0, a2 * m * m + a1 * m + a0, 0.0)
        return np.sign(c) * np.maximum(w, 0.0)

    def command_from_omega(self, omega, voltage_v: float):
        """Inverse of eq 2.9: normalised command in [-1, 1] for signed ω (saturates at |c| = 1)."""
        a2, a1, a0 = self.pwm_coefficients(voltage_v)
        omega = np.asarray(omega, dtype=float)
        w = np.abs(omega)
        if abs(a2) < 1e-12:
            c = (w - a0) / a1
        else:
            disc = np.maximum(a1 * a1 - 4 * a2 * (a0 - w), 0.0)
            c = (-a1 + np.sqrt(disc)) / (2 * a2)
        c = np.where(w > 0, np.clip(c, 0.0, 1.0), 0.0)
        return np.sign(omega) * c

    def command_from_thrust(self, f, voltage_v: float):
        return self.command_from_omega(self.omega_from_thrust(f), voltage_v)

    def thrust_from_command(self, c, voltage_v: float):
        return self.thrust_from_omega(self.omega_from_command(c, voltage_v))

    def bounds(self, reversed_) -> tuple[np.ndarray, np.ndarray]:
        """Per-motor thrust bounds for the direction pattern d (eq 4.7b)."""
        d = np.asarray(reversed_, dtype=bool)
        lo = np.where(d, self.f_min_neg, self.f_min_pos)
        hi = np.where(d, self.f_max_neg, self.f_max_pos)
        return lo, hi


@dataclass(frozen=True)
class Vehicle:
    """Rigid-body and geometry parameters the controllers use (Table 4.2 by default)."""
    name: str = param("hex_bidir")
    mass_kg: float = param(1.871, gt=0, hi=50, unit="kg")
    inertia_kgm2: tuple[float, ...] = param([0.032, 0.034, 0.070], length=3, gt=0, unit="kg m^2",
                                            doc="Jx, Jy, Jz (Table 4.2)")
    arm_length_m: float = param(0.26, gt=0.05, hi=2.0, unit="m", assumed=True,
                                doc="centre to motor axis; not given in the thesis")
    propulsion: Propulsion = section(Propulsion)

    @property
    def J(self) -> np.ndarray:
        return np.diag(self.inertia_kgm2)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * G


def motor_angles_rad() -> np.ndarray:
    return np.radians(30.0 + 60.0 * np.arange(N_MOTORS))


def motor_positions(arm_length_m: float) -> np.ndarray:
    """6×3 positions B_r_i of the motors (Fig 4.3)."""
    a = motor_angles_rad()
    return np.stack([arm_length_m * np.cos(a), arm_length_m * np.sin(a), np.zeros(N_MOTORS)], axis=1)


def spin_signs() -> np.ndarray:
    """+1 for motors whose positive thrust gives +Mz (odd motors, eq 4.2b / 4.8)."""
    return np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def allocation_matrix(arm_length_m: float, prop: Propulsion, reversed_=None) -> np.ndarray:
    """A(d) of eq 4.8 (4×6): [Mx, My, Mz, T] = A(d) f."""
    d = np.zeros(N_MOTORS, dtype=bool) if reversed_ is None else np.asarray(reversed_, dtype=bool)
    r = motor_positions(arm_length_m)
    kM = np.where(d, prop.k_M_neg, prop.k_M_pos)
    A = np.empty((4, N_MOTORS))
    A[0] = r[:, 1]           # Mx = y f
    A[1] = -r[:, 0]          # My = -x f
    A[2] = spin_signs() * kM
    A[3] = 1.0
    return A


def opposite_motor(i: int) -> int:
    """0-based index of the motor opposite motor i (0-based)."""
    return (i + 3) % N_MOTORS


def hover_thrust_per_motor(v: Vehicle) -> float:
    return v.mass_kg * G / N_MOTORS


def check_allocation_signs() -> None:  # pragma: no cover - documentation helper
    s30, c30 = math.sin(math.radians(30)), math.cos(math.radians(30))
    A = allocation_matrix(1.0, Propulsion())
    assert np.allclose(A[0], [s30, 1, s30, -s30, -1, -s30]) and np.allclose(A[1], [-c30, 0, c30, c30, 0, -c30])
