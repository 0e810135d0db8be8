"""The fault monitor node's parameter schema (``params/controllers/fault.yaml``): pure, no ROS."""
from __future__ import annotations

from dataclasses import dataclass

from safemav.common.params import param

from .core import FaultParams


# the node's schema (what the shipped parameter file holds): pure, so that harnesses and other plants load
# the shipped files without ROS (issue 20)
@dataclass(frozen=True)
class FaultNodeParams(FaultParams):
    bias_filter_s: float = param(2.0, gt=0, hi=100, unit="s", doc="time constant of the gyro-bias follower")
    command_timeout_s: float = param(0.1, gt=0, hi=5, unit="s", doc="no fresh f_r → do not update health")
    require_armed: bool = param(True, doc="estimate only while the flight controller reports armed: disarmed "
                                          "motors do not follow f_r (and a vehicle on the ground does not follow "
                                          "the rigid-body model), so no declaration is possible then; each arming "
                                          "starts from healthy motors")
    hold_when_behind_s: float = param(0.03, lo=0, hi=1, unit="s",
                                      doc="an IMU sample older than this on the graph clock when it is taken (the "
                                          "process fell behind the vehicle) declares no failure: the filter runs "
                                          "on and decides on the first timely sample; a failure during such a "
                                          "stretch is found that much later. 0: never hold")
    airborne_height_m: float = param(0.2, lo=0, hi=10, unit="m", assumed=True,
                                     doc="the filter runs only this far above the height at arming (/odometry): "
                                         "on the ground the contact carries the weight whatever the motors do")
    ground_hold: bool = param(True, doc="hold the filter on the ground (below airborne_height_m) and start it "
                                        "afresh at each lift-off (a latched failure is kept); False: it runs "
                                        "from arming, as before issue 19")
