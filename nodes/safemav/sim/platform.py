"""Moving-platform contact: the MAV can touch down on, rest on and lift off the ground vehicle's deck.

Parameter-gated (``sim.platform.enabled``, default off).  The deck is the landing pattern (a
``size_m`` square, centre and heading from :class:`safemav.tracking.vehicle.GroundVehicle` — the same
pure function of time the camera simulation renders, so no messages are needed).  After every plant
step (:meth:`PlatformContact.after_step`):

* flying, the CoM within the deck square and between ``catch_depth_m`` below and the deck's rest
  height (deck z + the plant's gear height): touchdown.  The impact speed is the MAV's speed relative
  to the deck (reported as the plant's impact speed; above the crash speed: crashed).  The attitude is
  levelled (yaw kept), the offset in the deck frame and the relative yaw are stored;
* resting (the kernel's ground flag set, so the flight controller's landed detection, auto-disarm and
  the MAVLink landed state all work as on the ground): the MAV is carried with the deck (position from
  the stored offset, velocity = the deck's, yaw follows the deck's heading);
* thrust above weight: the kernel integrates freely and clears its ground flag → lift-off.

The deck's roll/pitch oscillation (< 1 deg) is ignored for contact.  Sideways collisions with the
vehicle are not modelled (a MAV that misses the deck falls to the ground beside it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common.params import param, section
from safemav.tracking.vehicle import GroundVehicle, GroundVehicleParams

from . import kernel as K


@dataclass(frozen=True)
class PlatformParams(GroundVehicleParams):
    enabled: bool = param(False, doc="moving-platform contact (landing on the ground vehicle)")
    size_m: float = param(1.5, gt=0.1, hi=10, unit="m", doc="deck square side (MBZIRC pattern: 1.5 m)")
    catch_depth_m: float = param(0.3, gt=0, hi=2, unit="m", assumed=True,
                                 doc="a CoM this far below its rest height over the deck still lands on it")
    cache_s: float = param(0.005, gt=0, hi=0.05, unit="s", assumed=True,
                           doc="the deck state is evaluated this often and extrapolated in between")


class PlatformContact:
    """Contact of a :class:`safemav.sim.core.Plant` with the moving deck (see module doc)."""

    def __init__(self, p: PlatformParams, gear_height_m: float, crash_speed_mps: float):
        self.p = p
        self.gv = GroundVehicle(GroundVehicleParams(speed=p.speed, arrive_s=p.arrive_s, seed=p.seed,
                                                    vehicle=p.vehicle))
        self.gear = float(gear_height_m)
        self.crash_v = float(crash_speed_mps)
        self.on = False
        self.d_T = np.zeros(2)
        self.dyaw = 0.0
        self.touchdowns: list[dict] = []
        self._cache = None        # (t0, r, v, yaw, yaw_rate)

    def deck(self, t: float):
        c = self._cache
        if c is None or not (c[0] <= t < c[0] + self.p.cache_s):
            s = self.gv.state(t)
            c = self._cache = (t, s["r_WT"].copy(), s["v_WT"].copy(), float(s["yaw"]), float(s["yaw_rate"]))
        dt = t - c[0]
        return c[1] + c[2] * dt, c[2], c[3] + c[4] * dt

    def after_step(self, S: np.ndarray) -> None:
        t = float(S[K.S_T])
        z_rest_max = self.p.vehicle.height_m + self.gear       # deck height bound (no pitch/roll)
        if not self.on and S[2] > z_rest_max + 0.05:
            return
        r_T, v_T, yaw_T = self.deck(t)
        z_rest = float(r_T[2]) + self.gear
        cy, sy = math.cos(yaw_T), math.sin(yaw_T)
        if self.on:
            if S[K.S_GROUND] < 0.5 and S[2] >= z_rest:           # the kernel integrated: thrust > weight
                self.on = False
                return
            yaw = yaw_T + self.dyaw
            S[0] = r_T[0] + cy * self.d_T[0] - sy * self.d_T[1]
            S[1] = r_T[1] + sy * self.d_T[0] + cy * self.d_T[1]
            S[2] = z_rest
            S[3], S[4], S[5] = v_T[0], v_T[1], 0.0
            self._level(S, yaw)
            S[K.S_GROUND] = 1.0
            return
        d = S[0:2] - r_T[:2]
        d_T = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1]])
        half = 0.5 * self.p.size_m
        if not (abs(d_T[0]) <= half and abs(d_T[1]) <= half and z_rest - self.p.catch_depth_m <= S[2] < z_rest):
            return
        rel = S[3:6] - v_T
        vimp = float(np.linalg.norm(rel))
        S[K.S_IMPACT] = vimp
        if vimp > self.crash_v:
            S[K.S_CRASHED] = 1.0
        qx, qy, qz, qw = S[6], S[7], S[8], S[9]
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (qx * qx + qy * qy)))))
        self.touchdowns.append({"t": t, "impact_mps": vimp, "vz_rel_mps": float(rel[2]),
                                "vxy_rel_mps": float(np.hypot(rel[0], rel[1])), "tilt_deg": tilt,
                                "e_xy_m": float(np.hypot(*d)), "d_T": d_T.tolist()})
        self.on = True
        self.d_T = d_T
        self.dyaw = yaw - yaw_T
        S[2] = z_rest
        S[K.S_DV:K.S_DV + 3] += np.array([v_T[0], v_T[1], 0.0]) - S[3:6]   # the impulse (next IMU sample)
        S[3], S[4], S[5] = v_T[0], v_T[1], 0.0
        S[K.S_W:K.S_W + 3] = 0.0
        self._level(S, yaw)
        S[K.S_GROUND] = 1.0
        S[K.S_ACC:K.S_ACC + 3] = 0.0

    @staticmethod
    def _level(S, yaw):
        S[6], S[7], S[8], S[9] = 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)
        S[K.S_W:K.S_W + 3] = 0.0
        S[K.S_SF], S[K.S_SF + 1], S[K.S_SF + 2] = 0.0, 0.0, K.G


__all__ = ["PlatformParams", "PlatformContact", "section"]
