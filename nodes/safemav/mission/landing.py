"""``mission: landing`` — landing on a moving target (thesis 3.6.3, Fig 3.9-3.10, Table 3.2) inside
the mission node's life cycle.

Idle and Arming (pre-flight checks, arm + OFFBOARD) are the common mission's.  Once armed in
OFFBOARD the Fig 3.10 state machine of :class:`safemav.tracking.landing.LandingMission` takes over
(TakeOff → Waypoint → Follow → LandP1 → LandP2 → Landed, and back to Waypoint on a detection
timeout); its states are the mission node's states.  Its one-point reference (Fig 3.9: low-passed
target position predicted by t_Prediction, low-passed target velocity, the descending altitude) is
extended over the published horizon at that velocity, so the MPC sees where the target will be.
Landed: disarm requested (again every tick while armed); the reference keeps the MAV's velocity and
points below it, so that nothing fights the deck between touchdown and the disarm.  Operator
``land``/``abort``/``hold`` leave the landing state machine for the common Land/Abort/Hold.
"""
from __future__ import annotations

import math

import numpy as np

from safemav.tracking.core import TargetEstimate
from safemav.tracking.landing import LandingMission, LandingParams, MavState

from .core import ARMING, HOLD, IDLE, LANDED, Mission, MissionOutput, MissionParams, Reference, VehicleView
from .trajectory import Trajectory

LANDING_STATES = ("TakeOff", "Waypoint", "Follow", "LandP1", "LandP2", "Landed")

REASONS = {("TakeOff", "Waypoint"): "take-off height reached",
           ("Waypoint", "Follow"): "target detected",
           ("Follow", "Waypoint"): "detection timeout (target lost)",
           ("LandP1", "Waypoint"): "detection timeout (target lost)",
           ("Follow", "LandP1"): "above the target: position and velocity within thresholds",
           ("LandP1", "LandP2"): "below z_LandingP2Offset: final descent on the prediction",
           ("LandP2", "Landed"): "touchdown"}


class LandingFlight(Mission):
    """The common mission with the Fig 3.10 landing state machine as its flight part."""

    def __init__(self, p: MissionParams, lp: LandingParams | None = None):
        super().__init__(p)
        self.lp = lp or p.landing
        self.core = LandingMission(self.lp)
        self.target: TargetEstimate | None = None
        self.flying = False
        self._n_tr = 0

    def set_target(self, est: TargetEstimate | None) -> None:
        self.target = est

    # the common Arming ends here: hand over to the landing state machine
    def _begin_takeoff(self, t: float, view: VehicleView) -> None:
        self.core = LandingMission(self.lp)
        self._n_tr = 0
        self.flying = True
        self.traj = Trajectory.hold(t, view.r_WB, view.yaw)
        self._go(t, "TakeOff", "armed in offboard")

    def command(self, t, mode, goal=None, view=None):
        if self.flying and mode.lower() in ("land", "abort", "hold", "goto"):
            v = view if view is not None else self._view
            r = v.r_WB if v is not None else self.core.ref.r_W
            self.traj = Trajectory.hold(t, r, self.lp.yaw_ref_rad)
            self.flying = False
            self.state = HOLD          # a flying state of the common mission; the command names the next one
        return super().command(t, mode, goal, view)

    def update(self, t: float, view: VehicleView) -> MissionOutput:
        if not self.flying:
            return super().update(t, view)
        self._view = view
        self._changed = False
        prev = self.state
        if not view.armed and self.state != LANDED:
            self.flying = False
            self._go(t, IDLE, f"vehicle disarmed in {prev}")
            self._started = False
            self.traj = Trajectory.hold(t, view.r_WB, view.yaw)
            return MissionOutput(self.state, self.previous, self.reason, 0.0, 0, 0, self._sample(t), None, True,
                                 self.take_transitions())
        mode, ref = self.core.update(t, MavState(True, np.asarray(view.r_WB, float), np.asarray(view.v_WB, float)),
                                     self.target)
        # every transition of this tick (the core may pass through Follow into LandP1 at once)
        for _, a, b in self.core.transitions[self._n_tr:]:
            if b != "TakeOff":
                self._go(t, b, REASONS.get((a, b), f"Fig 3.10: {a} -> {b}"))
        self._n_tr = len(self.core.transitions)
        want = None
        if mode == LANDED:
            # until the flight controller has disarmed (it refuses while its landed detector has not seen
            # the touchdown): keep pushing down at ż_DescendingP2 and ask for no horizontal acceleration
            # (the MAV's own position and velocity: on the deck that is the deck's motion) — a
            # horizontal correction now would tilt the MAV, raise its thrust and lift it off the deck
            want = False if view.armed else None
            r = np.asarray(view.r_WB, float) - np.array([0.0, 0.0, 0.5])
            v = np.array([view.v_WB[0], view.v_WB[1], -self.lp.zdot_descending_p2_mps])
            out_ref = self._horizon(t, r, v, ref.yaw_rad, z_lo=float(r[2]) - self.lp.descend_floor_m, z_hi=math.inf)
        else:
            z_lo, z_hi = -math.inf, math.inf
            if mode == "TakeOff":
                z_hi = max(self.lp.z_takeoff_height_m, float(ref.r_W[2]))
            elif mode in ("LandP1", "LandP2"):
                z_lo = float(ref.r_W[2]) - self.lp.descend_floor_m
            out_ref = self._horizon(t, ref.r_W, ref.v_W, ref.yaw_rad, z_lo, z_hi)
        return MissionOutput(self.state, self.previous, self.reason, t - self.t_state, 0, 0, out_ref, want,
                             self._changed, self.take_transitions())

    def _horizon(self, t, r, v, yaw, z_lo, z_hi) -> Reference:
        p = self.p
        n = int(round(p.horizon_s / p.sample_dt_s)) + 1
        k = np.arange(n)[:, None] * p.sample_dt_s
        R = np.asarray(r, float)[None, :] + np.asarray(v, float)[None, :] * k
        R[:, 2] = np.clip(R[:, 2], z_lo, z_hi)
        V = np.tile(np.asarray(v, float), (n, 1))
        V[1:, 2] = np.where((R[1:, 2] <= z_lo + 1e-9) | (R[1:, 2] >= z_hi - 1e-9), 0.0, V[1:, 2])
        return Reference(t, p.sample_dt_s, R, V, np.zeros((n, 3)), np.full(n, float(yaw)), np.zeros(n))


def estimate_from_msg(valid: bool, t: float, r, v, q, time_since_detection_s: float, n_kp: int) -> TargetEstimate:
    """A TargetEstimate from the fields of a safemav_interfaces/TargetState."""
    tsd = float(time_since_detection_s)
    return TargetEstimate(valid=bool(valid), t=float(t), r_WT=np.asarray(r, float), v_WT=np.asarray(v, float),
                          q_WT=np.asarray(q, float), n_keypoints=int(n_kp),
                          mode="track" if valid else "search", time_since_detection_s=tsd,
                          t_last_detection=float(t) - tsd if math.isfinite(tsd) and tsd < 1e8 else -math.inf)


__all__ = ["LandingFlight", "estimate_from_msg", "LANDING_STATES", "ARMING"]
