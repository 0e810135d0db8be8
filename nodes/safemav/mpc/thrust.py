"""Collective thrust (N) <-> normalised PX4 thrust command, battery-voltage aware (thesis Fig 3.4).

PX4 accepts only a normalised collective thrust in [0, 1]; the hover command drops as the
battery voltage rises (Fig 3.4, approximately linear).  Two models:

* ``propulsion``: per-motor thrust T/6 through eq 2.8 (omega from thrust) and eq 2.9 (command
  from omega at this voltage) of :class:`safemav.common.vehicle.Propulsion`.
* ``linear_hover``: the identified line c_hover(V) = a + b V of Fig 3.4, scaled to other
  thrusts as c = c_hover(V) (T / m g)^exponent.
"""
from __future__ import annotations

import numpy as np

from safemav.common.vehicle import G, N_MOTORS

from .params import MpcParams


def hover_command(voltage_v, params: MpcParams):
    """Normalised command that hovers the vehicle (T = m g) at this battery voltage."""
    return normalized_thrust(params.vehicle.mass_kg * G, voltage_v, params)


def normalized_thrust(T_n, voltage_v, params: MpcParams):
    """Normalised collective thrust in [0, 1] for collective thrust T_n (N) at voltage_v (V)."""
    T = np.maximum(np.asarray(T_n, dtype=float), 0.0)
    tm = params.thrust
    if tm.mode == "propulsion":
        c = params.vehicle.propulsion.command_from_thrust(T / N_MOTORS, float(voltage_v))
    else:
        ch = tm.hover_a + tm.hover_b * np.asarray(voltage_v, dtype=float)
        c = ch * (T / (params.vehicle.mass_kg * G)) ** tm.exponent
    c = np.clip(c, 0.0, 1.0)
    return float(c) if np.ndim(c) == 0 else c


def thrust_from_normalized(c, voltage_v, params: MpcParams):
    """Inverse of :func:`normalized_thrust`: collective thrust (N) of command c at voltage_v."""
    c = np.clip(np.asarray(c, dtype=float), 0.0, 1.0)
    tm = params.thrust
    if tm.mode == "propulsion":
        T = N_MOTORS * params.vehicle.propulsion.thrust_from_command(c, float(voltage_v))
    else:
        ch = tm.hover_a + tm.hover_b * np.asarray(voltage_v, dtype=float)
        T = params.vehicle.mass_kg * G * (c / ch) ** (1.0 / tm.exponent)
    return float(T) if np.ndim(T) == 0 else T


def fit_hover_line(voltage_v, hover_command_) -> tuple[float, float, float]:
    """Least-squares line c_hover = a + b V from hover samples (Fig 3.4). Returns (a, b, rmse)."""
    V = np.asarray(voltage_v, dtype=float).ravel()
    c = np.asarray(hover_command_, dtype=float).ravel()
    A = np.stack([np.ones_like(V), V], axis=1)
    coef, *_ = np.linalg.lstsq(A, c, rcond=None)
    rmse = float(np.sqrt(np.mean((A @ coef - c) ** 2)))
    return float(coef[0]), float(coef[1]), rmse
