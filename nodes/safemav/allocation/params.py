"""The allocation node's parameter schema (``params/controllers/allocation.yaml``): pure, no ROS."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from safemav.common.params import param, section
from safemav.recovery.policy import RecoveryParams

from .core import AllocationParams


# the node's schema (what the shipped parameter file holds): pure, so that harnesses and other plants load
# the shipped files without ROS (issue 20)
@dataclass(frozen=True)
class AllocationNodeParams(AllocationParams):
    follow_health: bool = param(True, doc="apply failures declared on /motor_health")
    deadline_ms: float = param(1.0, gt=0, hi=100, unit="ms")
    idle_thrust_n: float = param(0.0, lo=0, hi=2.0, unit="N", assumed=True,
                                 doc="healthy flight: no motor is commanded below this (ESC idle, as PX4's "
                                     "idle throttle), so no rotor stalls and restarts slowly; dropped on a "
                                     "failure (the opposite motor must pass through zero)")
    recovery: RecoveryParams = section(RecoveryParams)


def with_idle(p: AllocationNodeParams) -> AllocationNodeParams:
    """The healthy-flight parameters: positive thrust bounded below by the idle thrust."""
    if p.idle_thrust_n <= 0:
        return p
    prop = dataclasses.replace(p.vehicle.propulsion, f_min_pos=max(p.vehicle.propulsion.f_min_pos, p.idle_thrust_n))
    return dataclasses.replace(p, vehicle=dataclasses.replace(p.vehicle, propulsion=prop))
