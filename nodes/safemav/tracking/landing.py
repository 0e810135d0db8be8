"""Landing-on-a-moving-target mission core (thesis 3.6.3, Fig 3.9, Fig 3.10, Table 3.2).

Modes (Fig 3.10): Idle → TakeOff → Waypoint → Follow → LandP1 → LandP2 → Landed.

* Idle: disarmed, zero reference.  → TakeOff on the first valid MAV state.
* TakeOff: arm, climb at ż_TakeOffVelocity to z_TakeOffHeight above the start point. → Waypoint.
* Waypoint: fly to the waypoint (the figure-eight cross point), zero reference velocity.
  → Follow when the target is detected (valid estimate, last detection within t_DetectionTimeOut).
* Follow: reference from the target (Fig 3.9) at the waypoint altitude.  Last detection older
  than t_DetectionTimeOut → Waypoint.  e_xy ≤ d_PositionThreshold and relative horizontal speed
  ≤ d_VelocityThreshold → LandP1.
* LandP1: as Follow, descending at ż_DescendingP1; timeout → Waypoint; z_B − z_T ≤ z_LandingP2Offset
  → LandP2.
* LandP2: descending at ż_DescendingP2, the detection timeout is ignored (the target is predicted
  at constant velocity).  z_B − z_T ≤ z_SuccessfulLandingOffset, or touchdown detected (the MAV
  stops descending although its reference keeps going down) → Landed.
* Landed: disarm (``armed = False``), hold the last position.

Optional (``descent_gate_xy_m`` > 0, off by default): LandP1/LandP2 do not descend while the MAV is
farther than that from the target horizontally (an estimate glitch or a gust pushed it off; Fig 3.10
would keep descending and may land beside the platform).

Reference generation (Fig 3.9): the target position and velocity (predicted to the current time)
pass first-order low-pass filters (f_CutOffPosition, f_CutOffVelocity); the reference position is
the filtered position predicted by t_Prediction at the filtered velocity; the reference velocity is
the filtered velocity.  Yaw reference: 0 (thesis: ψ^r was kept at zero).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safemav.common.params import param

MODES = ("Idle", "TakeOff", "Waypoint", "Follow", "LandP1", "LandP2", "Landed")


@dataclass(frozen=True)
class LandingParams:
    f_cutoff_position_hz: float = param(30.0, gt=0, hi=1000, unit="Hz", doc="Table 3.2 f_CutOffPosition")
    f_cutoff_velocity_hz: float = param(30.0, gt=0, hi=1000, unit="Hz", doc="Table 3.2 f_CutOffVelocity")
    t_prediction_s: float = param(0.1, lo=0, hi=2, unit="s", doc="Table 3.2 t_Prediction")
    t_detection_timeout_s: float = param(0.5, gt=0, hi=60, unit="s", doc="Table 3.2 t_DetectionTimeOut")
    z_takeoff_height_m: float = param(5.2, gt=0, hi=100, unit="m", doc="Table 3.2 z_TakeOffHeight")
    zdot_takeoff_mps: float = param(0.5, gt=0, hi=10, unit="m/s", doc="Table 3.2 ż_TakeOffVelocity")
    d_position_threshold_m: float = param(0.8, gt=0, hi=10, unit="m", doc="Table 3.2 d_PositionThreshold")
    d_velocity_threshold_mps: float = param(0.8, gt=0, hi=10, unit="m/s", doc="Table 3.2 d_VelocityThreshold")
    z_landing_p2_offset_m: float = param(2.5, gt=0, hi=20, unit="m", doc="Table 3.2 z_LandingP2Offset")
    zdot_descending_p1_mps: float = param(1.3, gt=0, hi=10, unit="m/s", doc="Table 3.2 ż_DescendingP1")
    z_successful_landing_offset_m: float = param(0.35, gt=0, hi=5, unit="m",
                                                 doc="Table 3.2 z_SuccessfulLandingOffset")
    zdot_descending_p2_mps: float = param(1.8, gt=0, hi=10, unit="m/s", doc="Table 3.2 ż_DescendingP2")
    waypoint_xy_m: list[float] = param([0.0, 0.0], length=2, lo=-1e4, hi=1e4, unit="m", assumed=True,
                                       doc="waypoint: the cross point of the figure-eight")
    takeoff_tolerance_m: float = param(0.15, gt=0, hi=5, unit="m", assumed=True,
                                       doc="take-off is complete within this of z_TakeOffHeight")
    touchdown_speed_mps: float = param(0.2, gt=0, hi=5, unit="m/s", assumed=True,
                                       doc="touchdown: |ż_B| below this while the reference is below the MAV")
    touchdown_gap_m: float = param(0.3, gt=0, hi=5, unit="m", assumed=True,
                                   doc="touchdown: reference at least this far below the MAV")
    touchdown_time_s: float = param(0.2, gt=0, hi=5, unit="s", assumed=True, doc="touchdown: for this long")
    yaw_ref_rad: float = param(0.0, lo=-math.pi, hi=math.pi, unit="rad", doc="thesis: ψ^r kept at zero")
    predict_to_now: bool = param(False, assumed=True,
                                 doc="propagate the estimate from its stamp to now before filtering; off as"
                                     " in Fig 3.9, where t_Prediction covers the estimate's age and delays")
    descend_floor_m: float = param(1.0, gt=0, hi=10, unit="m", assumed=True,
                                   doc="the descending z reference never goes further below the target")
    descent_gate_xy_m: float = param(0.0, lo=0, hi=10, unit="m", assumed=True,
                                     doc="LandP1/LandP2 hold their altitude while the MAV is farther than this"
                                         " from the target horizontally (0 = off, as Fig 3.10)")


@dataclass
class MavState:
    """MAV state from the state estimator (W ENU)."""
    valid: bool
    r_WB: np.ndarray
    v_WB: np.ndarray


@dataclass
class Reference:
    """Position/velocity/yaw reference for the position controller, and the arming command."""
    r_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    armed: bool = False


class LandingMission:
    """The Fig 3.10 state machine and the Fig 3.9 reference generation (pure; no clock)."""

    def __init__(self, params: LandingParams | None = None):
        self.p = params or LandingParams()
        self.mode = "Idle"
        self.t = -math.inf
        self.ref = Reference()
        self.r_start = None
        self.z_ref = 0.0
        self._rf = None   # low-passed target position / velocity
        self._vf = None
        self._td_since = None
        self.t_first_detection = None
        self.t_landed = None
        self.transitions: list[tuple[float, str, str]] = []
        self.rejected = 0
        self.descent_held = 0          # ticks the descent gate held the altitude

    def _go(self, t, mode):
        if mode != self.mode:
            self.transitions.append((t, self.mode, mode))
            self.mode = mode

    def _fresh(self, t, est) -> bool:
        return est is not None and bool(est.valid) and (t - est.t_last_detection) <= self.p.t_detection_timeout_s

    def _target_ref(self, t, est, dt):
        """Fig 3.9: low-pass, predict by t_Prediction (optionally first propagate to t)."""
        p = self.p
        age = max(0.0, t - est.t) if p.predict_to_now else 0.0
        r_T = np.asarray(est.r_WT, float) + np.asarray(est.v_WT, float) * age
        v_T = np.asarray(est.v_WT, float)
        if self._rf is None or dt <= 0:
            self._rf, self._vf = r_T.copy(), v_T.copy()
        else:
            ap = 1.0 - math.exp(-2 * math.pi * p.f_cutoff_position_hz * dt)
            av = 1.0 - math.exp(-2 * math.pi * p.f_cutoff_velocity_hz * dt)
            self._rf = self._rf + ap * (r_T - self._rf)
            self._vf = self._vf + av * (v_T - self._vf)
        return self._rf + self._vf * p.t_prediction_s, self._vf.copy()

    def update(self, t: float, mav: MavState, est=None) -> tuple[str, Reference]:
        """One tick: (mode, reference).  ``est`` is a :class:`TargetEstimate` (or None)."""
        p = self.p
        t = float(t)
        ok = mav is not None and bool(mav.valid) and math.isfinite(t) and t >= self.t and \
            np.all(np.isfinite(mav.r_WB)) and np.all(np.isfinite(mav.v_WB))
        if est is not None and not (np.all(np.isfinite(est.r_WT)) and np.all(np.isfinite(est.v_WT))):
            est = None
            self.rejected += 1
        if not ok:
            if mav is not None and mav.valid:
                self.rejected += 1
            return self.mode, self.ref
        dt = t - self.t if math.isfinite(self.t) else 0.0
        self.t = t
        r_B, v_B = np.asarray(mav.r_WB, float), np.asarray(mav.v_WB, float)
        fresh = self._fresh(t, est)
        if fresh and self.t_first_detection is None:
            self.t_first_detection = t
        m = self.mode
        ref = Reference(r_W=self.ref.r_W.copy(), v_W=np.zeros(3), yaw_rad=p.yaw_ref_rad, armed=True)
        if m == "Idle":
            self.r_start = r_B.copy()
            self.z_ref = float(r_B[2])
            self._go(t, "TakeOff")
            m = self.mode
        if m == "TakeOff":
            self.z_ref = min(p.z_takeoff_height_m, max(self.z_ref, float(r_B[2]) - 0.5) + p.zdot_takeoff_mps * dt)
            ref.r_W = np.array([self.r_start[0], self.r_start[1], self.z_ref])
            ref.v_W = np.array([0.0, 0.0, p.zdot_takeoff_mps if self.z_ref < p.z_takeoff_height_m else 0.0])
            if r_B[2] >= p.z_takeoff_height_m - p.takeoff_tolerance_m:
                self._go(t, "Waypoint")
                m = self.mode
        if m == "Waypoint":
            if fresh:
                self._go(t, "Follow")
                self._rf = None
                m = self.mode
            else:
                ref.r_W = np.array([p.waypoint_xy_m[0], p.waypoint_xy_m[1], p.z_takeoff_height_m])
        if m in ("Follow", "LandP1") and not fresh:
            self._go(t, "Waypoint")
            ref.r_W = np.array([p.waypoint_xy_m[0], p.waypoint_xy_m[1], p.z_takeoff_height_m])
            self._rf = None
            self.ref = ref
            return self.mode, ref
        if m in ("Follow", "LandP1", "LandP2"):
            if est is not None and est.t_last_detection > -math.inf:
                r_ref, v_ref = self._target_ref(t, est, dt)
            else:  # LandP2 without an estimate: keep the last horizontal reference
                r_ref, v_ref = self.ref.r_W.copy(), self.ref.v_W.copy()
            z_T = float(r_ref[2]) - float(v_ref[2]) * p.t_prediction_s if est is not None else -math.inf
            ref.v_W = np.array([v_ref[0], v_ref[1], 0.0])
            if m == "Follow":
                self.z_ref = p.z_takeoff_height_m
                e_xy = float(np.hypot(*(r_B[:2] - r_ref[:2] + v_ref[:2] * p.t_prediction_s)))
                ev_xy = float(np.hypot(*(v_B[:2] - v_ref[:2])))
                if e_xy <= p.d_position_threshold_m and ev_xy <= p.d_velocity_threshold_mps:
                    self._go(t, "LandP1")
                    self.z_ref = float(r_B[2])
                    m = self.mode
            if m in ("LandP1", "LandP2"):
                rate = p.zdot_descending_p1_mps if m == "LandP1" else p.zdot_descending_p2_mps
                e_now = float(np.hypot(*(r_B[:2] - r_ref[:2] + v_ref[:2] * p.t_prediction_s)))
                if p.descent_gate_xy_m > 0 and e_now > p.descent_gate_xy_m:
                    self.descent_held += 1       # too far off the target: catch up before going lower
                    ref.v_W[2] = 0.0
                else:
                    self.z_ref = max(self.z_ref - rate * dt, z_T - p.descend_floor_m)
                    ref.v_W[2] = -rate
                dz = float(r_B[2]) - z_T
                if m == "LandP1" and dz <= p.z_landing_p2_offset_m:
                    self._go(t, "LandP2")
                    m = self.mode
                elif m == "LandP2":
                    # touchdown: not descending although the reference is well below
                    if abs(float(v_B[2])) < p.touchdown_speed_mps and float(r_B[2]) - self.z_ref > p.touchdown_gap_m:
                        self._td_since = t if self._td_since is None else self._td_since
                    else:
                        self._td_since = None
                    touched = self._td_since is not None and t - self._td_since >= p.touchdown_time_s
                    if dz <= p.z_successful_landing_offset_m or touched:
                        self._go(t, "Landed")
                        self.t_landed = t
                        m = self.mode
            ref.r_W = np.array([r_ref[0], r_ref[1], self.z_ref])
        if m == "Landed":
            ref = Reference(r_W=r_B.copy(), v_W=np.zeros(3), yaw_rad=p.yaw_ref_rad, armed=False)
        self.ref = ref
        return self.mode, ref
