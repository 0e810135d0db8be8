"""ENU/FLU ↔ NED/FRD: the one frames layer between safemav and PX4 (issue 20).

safemav follows ROS (REP 103): the world frame W is ENU (x east, y north, z up) and the body frame B is
FLU (x forward, y left, z up). PX4 uses NED (x north, y east, z down) and FRD (x forward, y right,
z down), on MAVLink and on its uXRCE-DDS topics alike. Every crossing of that border goes through
here: the MAVLink link (``safemav.mavlink.core``), the px4_dds link (``safemav.px4_dds.core``), the
emulated PixRacer (``safemav.sim.emulator``) and its DDS face (``safemav.sim.px4_dds``).

- World vectors: ``C_NE`` swaps x and y and negates z (r_N = C_NE r_E); it is its own inverse.
- Body vectors: FLU ↔ FRD negates y and z (``FLU_FRD``, elementwise); also its own inverse.
- Attitudes: q_NF = q_NE ⊗ q_EB ⊗ q_BF, with ``Q_NE`` the quaternion of C_NE (π about (x + y)/√2) and
  ``Q_BF`` (π about x) the FLU ← FRD turn. Both are π rotations, so each is its own inverse up to sign;
  results are returned with w >= 0.

Quaternions here are [x, y, z, w] (``safemav.common.quat``); MAVLink's and PX4's [w, x, y, z] order is
the link modules' business.
"""
from __future__ import annotations

import math

import numpy as np

from . import quat

C_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])    # ENU → NED (and back)
FLU_FRD = np.array([1.0, -1.0, -1.0])                                    # FLU ↔ FRD, elementwise
Q_NE = np.array([math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0])              # q of C_NE, [x, y, z, w]
Q_BF = np.array([1.0, 0.0, 0.0, 0.0])                                    # FLU ← FRD (π about x)


def enu_to_ned(v) -> np.ndarray:
    """World vector ENU → NED (also NED → ENU: the map is its own inverse)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


ned_to_enu = enu_to_ned


def flu_to_frd(v) -> np.ndarray:
    """Body vector FLU → FRD (also FRD → FLU)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


frd_to_flu = flu_to_frd


def q_enu_flu_to_ned_frd(q_WB: np.ndarray) -> np.ndarray:
    """q_WB (ENU/FLU) → q_NED_FRD, both [x, y, z, w], w >= 0."""
    q = quat.multiply(quat.multiply(Q_NE, q_WB), Q_BF)
    return q if q[3] >= 0 else -q


def q_ned_frd_to_enu_flu(q_NF: np.ndarray) -> np.ndarray:
    """q_NED_FRD → q_WB (ENU/FLU), both [x, y, z, w], w >= 0."""
    q = quat.multiply(quat.multiply(quat.conjugate(Q_NE), q_NF), quat.conjugate(Q_BF))
    return q if q[3] >= 0 else -q
