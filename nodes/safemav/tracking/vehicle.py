"""The ground vehicle carrying the landing pattern, as one pure function of time (thesis 3.6, MBZIRC 2017).

Shared by the camera simulation (what the downward camera sees) and the simulator's moving-platform
contact (what the MAV lands on), so both agree without any message passing: the same parameters and
seed give the same pose at the same sim time.

``speed`` is the mean speed along the figure-eight (Table 3.1: 1.3-5.7 m/s); ``arrive_s`` is the sim
time at which the vehicle would pass the figure-eight's cross point (the MAV's waypoint) at constant
speed (the seeded speed changes move it by a few metres).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.params import param, section

from .render import VehicleParams, target_state


@dataclass(frozen=True)
class GroundVehicleParams:
    speed: float = param(3.5, lo=0.0, hi=10.0, unit="m/s", doc="mean speed on the figure-eight (Table 3.1: 1.3-5.7)")
    arrive_s: float = param(22.0, lo=-1e4, hi=1e4, unit="s", assumed=True,
                            doc="sim time the vehicle passes the cross point (the MAV's waypoint) first")
    seed: int = param(1, lo=0, doc="seed of the speed and steering changes (the run's seed)")
    vehicle: VehicleParams = section(VehicleParams)


def vehicle_params(gp: GroundVehicleParams) -> VehicleParams:
    """The render module's VehicleParams for this ground vehicle (speed and start arc length set)."""
    return dataclasses.replace(gp.vehicle, speed_mps=float(gp.speed), s0_m=-float(gp.speed) * float(gp.arrive_s))


class GroundVehicle:
    """``state(t)`` → dict(r_WT, v_WT, q_WT, yaw, yaw_rate) of the pattern centre (W ENU)."""

    def __init__(self, gp: GroundVehicleParams | None = None):
        self.p = gp or GroundVehicleParams()
        self.vp = vehicle_params(self.p)
        self.seed = int(self.p.seed)

    def state(self, t: float) -> dict:
        return target_state(float(t), self.seed, self.vp)

    def deck_frame(self, t: float):
        """(r_WT, v_WT, yaw, C_WT) — the deck's centre, velocity, heading and orientation."""
        s = self.state(t)
        return s["r_WT"], s["v_WT"], float(s["yaw"]), quat.to_matrix(s["q_WT"])


__all__ = ["GroundVehicleParams", "GroundVehicle", "vehicle_params", "np"]
