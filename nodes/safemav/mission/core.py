"""Mission state machine and reference generation (pure).

Missions: ``waypoints`` (take-off, a waypoint pattern, landing — the showcase), ``hover`` (take-off
and hold), ``step`` (the thesis 4.8.1 jump: hover at A, then the reference jumps to B) and ``path``
(a time-parametrised reference: the AABM wavy print path of thesis 3.7.2 or a polyline of
``path_points``, flown after a transfer to its start point).

States: Idle → Arming → TakeOff → Waypoint → Land → Landed, with Hold (freeze the reference where it
is) and Abort (land now) reachable from any flying state by command or by the link-loss policy.
The core owns no clock: every call gets the time ``t`` (s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safemav.common.params import param, section
from safemav.common.vehicle import Vehicle

from safemav.tracking.landing import LandingParams

from .trajectory import Segment, Shifted, Trajectory, polyline_path, waypoint_trajectory, wavy_print_path

IDLE, ARMING, TAKEOFF, WAYPOINT, HOLD, LAND, LANDED, ABORT = (
    "Idle", "Arming", "TakeOff", "Waypoint", "Hold", "Land", "Landed", "Abort")
FLYING = (TAKEOFF, WAYPOINT, HOLD, LAND, ABORT)


@dataclass(frozen=True)
class MissionParams:
    vehicle: Vehicle = section(Vehicle)
    mission: str = param("waypoints", choices=["waypoints", "hover", "step", "path", "landing"],
                         doc="landing: the moving-target landing of thesis 3.6.3 (safemav.mission.landing)")
    landing: LandingParams = section(LandingParams)
    auto_start: bool = param(True, doc="start by itself once the vehicle is connected")
    start_delay_s: float = param(1.0, lo=0, hi=600, unit="s", doc="auto-start: wait this long after the vehicle is connected")
    start_timeout_s: float = param(60.0, gt=0, hi=3600, unit="s",
                                   doc="auto-start: retry refused pre-flight checks this long (an estimator still "
                                       "converging, a link still coming up), then leave the start to the operator")
    arm_timeout_s: float = param(10.0, gt=0, hi=120, unit="s")
    takeoff_altitude_m: float = param(2.0, gt=0.2, hi=50, unit="m")
    takeoff_speed_mps: float = param(0.6, gt=0, hi=5, unit="m/s")
    waypoints: tuple[float, ...] = param([2.0, 0.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 2.0, 0.0],
                                         doc="x, y, z [m], yaw [deg] per waypoint (flat list)")
    cruise_speed_mps: float = param(1.0, gt=0, hi=15, unit="m/s")
    max_accel_mps2: float = param(1.5, gt=0, hi=20, unit="m/s^2")
    yaw_rate_dps: float = param(45.0, gt=0, hi=720, unit="deg/s")
    hold_s: float = param(2.0, lo=0, hi=600, unit="s", doc="hold time at each waypoint")
    loops: int = param(1, lo=1, hi=100)
    land_at_end: bool = param(True)
    land_speed_mps: float = param(0.4, gt=0, hi=3, unit="m/s")
    touchdown_altitude_m: float = param(0.08, gt=0, hi=1, unit="m")
    touchdown_speed_mps: float = param(0.15, gt=0, hi=2, unit="m/s")
    touchdown_hold_s: float = param(0.5, lo=0, hi=10, unit="s")
    step_start: tuple[float, ...] = param([1.0, 0.0, 3.0, 0.0], length=4, doc="x, y, z, yaw [deg] before the step")
    step_goal: tuple[float, ...] = param([-1.0, 0.0, 1.0, 180.0], length=4, doc="x, y, z, yaw [deg] after the step")
    step_hold_s: float = param(6.0, gt=0, hi=600, unit="s", doc="hover at step_start this long, then jump")
    step_preview: bool = param(False, doc="publish the coming jump in the reference horizon (false: a plain "
                                          "setpoint change, as thesis 4.8.1 measures it)")
    path_generator: str = param("wavy_print", choices=["wavy_print", "points"],
                                doc="path mission: the AABM print path (thesis 3.7.2) or the polyline path_points")
    path_points: tuple[float, ...] = param([0.0, 0.0, 1.0, 1.0, 0.0, 1.0], doc="x, y, z [m] per point (flat list)")
    path_center: tuple[float, ...] = param([0.0, 0.0, 1.0], length=3, unit="m",
                                           doc="wavy_print: centre of the circle, height of the first layer")
    path_radius_m: float = param(0.4, gt=0, hi=20, unit="m", doc="wavy_print")
    path_wave_m: float = param(0.03, lo=0, hi=2, unit="m", doc="wavy_print: radial wave amplitude")
    path_lobes: int = param(8, lo=0, hi=100, doc="wavy_print: waves per turn")
    path_layers: int = param(10, lo=1, hi=100, doc="wavy_print: turns (layers)")
    path_layer_h_m: float = param(0.02, lo=0, hi=1, unit="m", doc="wavy_print: rise per layer")
    path_speed_mps: float = param(0.05, gt=0, hi=15, unit="m/s", doc="path: maximum speed (thesis AABM: 5 cm/s)")
    path_ramp_s: float = param(5.0, lo=0, hi=120, unit="s", doc="path: smooth speed ramps at both ends")
    path_settle_s: float = param(5.0, lo=0, hi=600, unit="s", doc="path: hover at the start point first")
    geofence_min_m: tuple[float, ...] = param([-20.0, -20.0, -0.5], length=3)
    geofence_max_m: tuple[float, ...] = param([20.0, 20.0, 30.0], length=3)
    preflight_min_imu_hz: float = param(350.0, lo=0, hi=2000, unit="Hz", doc="refuse to arm below this IMU rate")
    preflight_min_battery_v: float = param(14.0, lo=0, hi=60, unit="V", assumed=True,
                                           doc="refuse to arm below this battery voltage (4S: 3.5 V/cell)")
    preflight_max_pos_std_m: float = param(0.05, gt=0, hi=10, unit="m",
                                           doc="refuse to arm while the estimator's position std is above this")
    preflight_max_state_age_s: float = param(0.2, gt=0, hi=10, unit="s", doc="odometry older than this: not converged")
    horizon_s: float = param(2.5, gt=0, hi=20, unit="s", doc="length of the published reference")
    sample_dt_s: float = param(0.05, gt=0, hi=1, unit="s", doc="spacing of the published reference points")
    rate_hz: float = param(20.0, gt=0, hi=200, unit="Hz")

    def validate(self):
        if len(self.waypoints) % 4:
            raise ValueError("waypoints must hold 4 numbers (x, y, z, yaw_deg) per waypoint")
        for i in range(0, len(self.waypoints), 4):
            for a in range(3):
                if not self.geofence_min_m[a] <= self.waypoints[i + a] <= self.geofence_max_m[a]:
                    raise ValueError(f"waypoint {i // 4 + 1} is outside the geofence")
        if len(self.path_points) % 3 or len(self.path_points) < 6:
            raise ValueError("path_points must hold 3 numbers (x, y, z) per point, at least two points")
        if self.mission == "path":
            for k, p in enumerate(self.path_bounds()):
                for a in range(3):
                    if not self.geofence_min_m[a] <= p[a] <= self.geofence_max_m[a]:
                        raise ValueError(f"the path ({self.path_generator}) leaves the geofence")

    def path_bounds(self) -> list:
        """Corners of a box that contains the path (for the geofence check)."""
        if self.path_generator == "points":
            P = np.asarray(self.path_points, float).reshape(-1, 3)
            return [P.min(axis=0), P.max(axis=0)]
        c = np.asarray(self.path_center, float)
        d = self.path_radius_m + self.path_wave_m
        top = self.path_layers * self.path_layer_h_m
        return [c - [d, d, 0.0], c + [d, d, top]]

    def waypoint_list(self) -> list[tuple[float, float, float, float]]:
        w = self.waypoints
        return [(w[i], w[i + 1], w[i + 2], math.radians(w[i + 3])) for i in range(0, len(w), 4)]


@dataclass
class VehicleView:
    """What the mission needs to know about the vehicle."""
    r_WB: np.ndarray
    v_WB: np.ndarray
    yaw: float
    armed: bool
    offboard: bool
    connected: bool = True
    imu_rate_hz: float | None = None       # None: not checked; NaN: no reading (refuse)
    battery_v: float | None = None
    pos_std_m: float = 0.0
    state_age_s: float = 0.0


def preflight(p: "MissionParams", v: VehicleView) -> list[str]:
    """Reasons not to arm (empty: go).  Parameters are valid by construction (validated at start-up)."""
    why = []
    if not v.connected:
        why.append("no flight-controller heartbeat")
    if v.imu_rate_hz is not None and not (v.imu_rate_hz >= p.preflight_min_imu_hz):
        why.append(f"IMU rate {v.imu_rate_hz:.0f} Hz < {p.preflight_min_imu_hz:.0f} Hz")
    if v.battery_v is None:
        pass
    elif not math.isfinite(v.battery_v):
        why.append("no battery reading")
    elif v.battery_v < p.preflight_min_battery_v:
        why.append(f"battery {v.battery_v:.2f} V < {p.preflight_min_battery_v:.2f} V")
    if not (v.state_age_s <= p.preflight_max_state_age_s):
        why.append(f"no fresh state estimate (age {v.state_age_s:.2f} s)")
    elif not (v.pos_std_m <= p.preflight_max_pos_std_m):
        why.append(f"estimator not converged (position std {v.pos_std_m:.3f} m > {p.preflight_max_pos_std_m} m)")
    return why


@dataclass
class Reference:
    t0: float
    dt: float
    r: np.ndarray        # (n, 3)
    v: np.ndarray        # (n, 3)
    a: np.ndarray        # (n, 3)
    yaw: np.ndarray      # (n,)
    yaw_rate: np.ndarray  # (n,)


@dataclass
class MissionOutput:
    state: str
    previous: str
    reason: str
    time_in_state_s: float
    waypoint_index: int
    waypoint_count: int
    reference: Reference | None
    request_arm: bool | None = None     # True: arm+offboard wanted; False: disarm wanted; None: nothing
    changed: bool = False
    # every (previous, state, reason, is_transition) since the last output, in order (is_transition False:
    # the state stayed, its reason changed, e.g. a goto while holding): a tick (or a command before it)
    # may pass through several states, e.g. TakeOff -> Waypoint -> Follow when the target is seen as
    # the take-off height is reached; each is published, none is lost
    transitions: list = field(default_factory=list)


class Mission:
    def __init__(self, p: MissionParams):
        self.p = p
        self._view: VehicleView | None = None
        self.state = IDLE
        self.previous = IDLE
        self.reason = "waiting for the vehicle"
        self.t_state = 0.0
        self.traj: Trajectory | None = None
        self.arrivals: list[float] = []
        self.wp_index = 0
        self._started = False
        self._auto_done = False
        self._t_first: float | None = None
        self._touch_since: float | None = None
        self._changed = False
        self._arm_request: bool | None = None
        self._paused: tuple | None = None     # (trajectory, t, arrivals) of a mission interrupted by "hold" (for "resume")
        self._pending: list = []  # transitions not yet handed out (MissionOutput.transitions)

    # ------------------------------------------------------------------ transitions
    def _go(self, t: float, state: str, reason: str, note: bool = False) -> None:
        """Enter ``state``; already in it, nothing changes, unless ``note`` (an operator command that
        keeps the state, e.g. a goto while holding): then the reason says what was commanded."""
        if state == self.state:
            if note and reason != self.reason:
                self.reason, self._changed = reason, True
                self._pending.append((self.previous, self.state, reason, False))   # a note, no transition
            return
        self.previous, self.state, self.reason, self.t_state = self.state, state, reason, t
        self._changed = True
        self._pending.append((self.previous, self.state, self.reason, True))

    def take_transitions(self) -> list:
        """The transitions since the last call, in order (for MissionOutput.transitions)."""
        out, self._pending = self._pending, []
        return out

    def command(self, t: float, mode: str, goal=None, view: VehicleView | None = None) -> tuple[bool, str]:
        """Operator command (start, hold, resume, land, abort, goto). Returns (accepted, message)."""
        mode = mode.lower()
        if mode == "start":
            if self.state not in (IDLE, LANDED):
                return False, f"cannot start in state {self.state}"
            view = view if view is not None else self._view
            if view is not None:
                why = preflight(self.p, view)
                if why:
                    self.reason = "pre-flight checks failed: " + "; ".join(why)
                    return False, self.reason
            self._started = True
            self._paused = None
            self._go(t, ARMING, "start commanded")
            self._arm_request = True
            return True, "starting"
        if mode in ("hold", "land", "abort", "goto", "resume") and self.state not in FLYING:
            return False, f"{mode} needs a flying vehicle (state {self.state})"
        if mode == "hold":
            if self.state == WAYPOINT:          # the mission's plan is kept for "resume"
                self._paused = (self.traj, t, list(self.arrivals))
            here = self._ref_now(t)
            self.traj = Trajectory.hold(t, here[0], here[3])
            self._go(t, HOLD, "hold commanded", note=True)
            return True, "holding"
        if mode == "resume":
            return self._resume(t)
        if mode == "land":
            self._paused = None
            self._start_land(t, "land commanded")
            return True, "landing"
        if mode == "abort":
            self._paused = None
            self._start_land(t, "abort commanded", state=ABORT)
            return True, "aborting: landing now"
        if mode == "goto":
            if goal is None or len(goal) != 4 or not np.all(np.isfinite(goal)):
                return False, "goto needs a finite goal [x, y, z, yaw]"
            if not all(self.p.geofence_min_m[a] <= goal[a] <= self.p.geofence_max_m[a] for a in range(3)):
                return False, "goal outside the geofence"
            here = self._ref_now(t)
            seg = Segment(t, here[0], goal[:3], here[3], goal[3], self.p.cruise_speed_mps, self.p.max_accel_mps2,
                          math.radians(self.p.yaw_rate_dps))
            self.traj = Trajectory([seg])
            self._go(t, HOLD, "goto commanded", note=True)
            return True, "going"
        return False, f"unknown mode {mode!r} (start, hold, resume, land, abort, goto)"

    def _resume(self, t: float) -> tuple[bool, str]:
        """Back to the point where "hold" interrupted the mission (a transfer from wherever the vehicle
        holds now, e.g. after a goto), then the rest of the plan, played later by the pause. The reference
        velocity steps from 0 to the plan's velocity there, as it stepped to 0 at the hold."""
        if self.state != HOLD or self._paused is None:
            return False, f"nothing to resume (state {self.state}; resume continues a mission stopped by hold)"
        traj0, t_hold, arrivals = self._paused
        here = self._ref_now(t)
        p_h, _, _, yaw_h, _ = traj0.sample(t_hold)
        transfer = Segment(t, here[0], p_h, here[3], yaw_h, self.p.cruise_speed_mps, self.p.max_accel_mps2,
                           math.radians(self.p.yaw_rate_dps))
        shift = transfer.t_end - t_hold
        self.traj = Trajectory([transfer, Shifted(traj0, shift)])
        self.arrivals = [a + shift if a > t_hold else a for a in arrivals]
        self._paused = None
        self._go(t, WAYPOINT, f"resumed after {t - t_hold:.1f} s")
        return True, "resuming"

    def _ref_now(self, t: float):
        if self.traj is None:
            return np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.0
        return self.traj.sample(t)

    def _start_land(self, t: float, reason: str, state: str = LAND, view: VehicleView | None = None) -> None:
        p, _, _, yaw, _ = self._ref_now(t)
        ground = np.array([p[0], p[1], -0.3])          # aim slightly below ground: touchdown is detected
        self.traj = Trajectory([Segment(t, p, ground, yaw, yaw, self.p.land_speed_mps, self.p.max_accel_mps2, 1.0)])
        self._go(t, state, reason)

    # ------------------------------------------------------------------ tick
    def update(self, t: float, view: VehicleView) -> MissionOutput:
        p = self.p
        self._view = view
        self._changed = False
        self._arm_request = None if self.state != ARMING else self._arm_request
        if self._t_first is None and view.connected:
            self._t_first = t                   # auto-start counts from the first tick with a connected vehicle
        t_first = t if self._t_first is None else self._t_first     # (only read once connected: then it is set)
        if self.state == IDLE:
            if view.connected and p.auto_start and not self._auto_done and t - t_first >= p.start_delay_s:
                # retry while the pre-flight checks refuse, until start_timeout_s; then the operator decides
                ok, why = self.command(t, "start")
                give_up = t_first + p.start_delay_s + p.start_timeout_s
                if ok:
                    self._auto_done = True
                elif t >= give_up:
                    self._auto_done = True
                    self.reason = f"auto-start gave up after {p.start_timeout_s:g} s: {why}"
                else:
                    self.reason = f"{why} (auto-start retries until t = {give_up:.0f} s)"
            elif view.connected and not self._auto_done:
                self.reason = "ready" if not p.auto_start else f"starting in {p.start_delay_s - (t - t_first):.1f} s"
            elif not view.connected and not self._auto_done:
                self.reason = "waiting for the flight controller's heartbeat"
            self.traj = Trajectory.hold(t, view.r_WB, view.yaw)
        elif self.state == ARMING:
            self.traj = Trajectory.hold(t, view.r_WB, view.yaw)
            self._arm_request = True
            if view.armed and view.offboard:
                self._begin_takeoff(t, view)
            elif t - self.t_state > p.arm_timeout_s:
                self._go(t, IDLE, "arming/offboard timed out")
                self._started = False
                self._arm_request = None
        elif self.state in FLYING and not view.armed:
            self._go(t, LANDED if self.state in (LAND, ABORT) else IDLE, "vehicle disarmed")
        elif self.state == TAKEOFF:
            assert self.traj is not None                # set by _begin_takeoff
            if t >= self.traj.t_end and np.linalg.norm(view.r_WB - self._takeoff_target) < 0.3:
                self._begin_mission(t, view)
        elif self.state == WAYPOINT:
            while self.wp_index < len(self.arrivals) and t >= self.arrivals[self.wp_index]:
                self.wp_index += 1
            assert self.traj is not None                # set by _begin_mission
            if t >= self.traj.t_end:
                if p.mission == "step" or not p.land_at_end:
                    self.traj = Trajectory.hold(t, *self._hold_point(t))
                    self._go(t, HOLD, "pattern complete")
                else:
                    self._start_land(t, "pattern complete")
        elif self.state in (LAND, ABORT):
            if view.r_WB[2] < p.touchdown_altitude_m + 0.05 and np.linalg.norm(view.v_WB) < p.touchdown_speed_mps:
                self._touch_since = t if self._touch_since is None else self._touch_since
                if t - self._touch_since >= p.touchdown_hold_s:
                    self._go(t, LANDED, "touchdown")
                    self._arm_request = False
            else:
                self._touch_since = None
        elif self.state == LANDED:
            self._arm_request = False if view.armed else None
            self.traj = Trajectory.hold(t, view.r_WB, view.yaw)
        ref = self._sample(t)
        return MissionOutput(self.state, self.previous, self.reason, t - self.t_state, self.wp_index,
                             len(self.arrivals), ref, self._arm_request, self._changed, self.take_transitions())

    def _hold_point(self, t):
        r, _, _, yaw, _ = self.traj.sample(t)
        return r, yaw

    def _begin_takeoff(self, t: float, view: VehicleView) -> None:
        p = self.p
        start = np.array([view.r_WB[0], view.r_WB[1], max(view.r_WB[2], 0.0)])
        top = np.array([start[0], start[1], p.takeoff_altitude_m])
        if p.mission == "step":
            top = np.array(p.step_start[:3])
        yaw1 = math.radians(p.step_start[3]) if p.mission == "step" else view.yaw
        seg = Segment(t, start, top, view.yaw, yaw1, p.takeoff_speed_mps, p.max_accel_mps2,
                      math.radians(p.yaw_rate_dps))
        self.traj = Trajectory([seg])
        self._takeoff_target = top
        self._go(t, TAKEOFF, "armed in offboard")

    def _begin_mission(self, t: float, view: VehicleView) -> None:
        p = self.p
        assert self.traj is not None                    # the take-off's
        here, _, _, yaw, _ = self.traj.sample(t)
        if p.mission == "hover":
            self.traj = Trajectory.hold(t, here, yaw)
            self.arrivals = []
            self._go(t, HOLD, "take-off complete: hovering")
            return
        if p.mission == "step":
            a = np.array(p.step_start[:3]); b = np.array(p.step_goal[:3])
            ya, yb = math.radians(p.step_start[3]), math.radians(p.step_goal[3])
            hold = Segment(t, a, a, ya, ya, 1, 1, 1)
            hold.duration = p.step_hold_s
            jump = Segment(t + p.step_hold_s, a, b, ya, yb, 1, 1, 1, step=True)
            jump.duration = 1e9
            self.traj = Trajectory([hold, jump])
            self.arrivals = [t + p.step_hold_s]
            self.step_time = t + p.step_hold_s
            self._go(t, WAYPOINT, "take-off complete: step")
            return
        if p.mission == "path":
            path = self._path(t, yaw)
            transfer = Segment(t, here, path.p0, yaw, yaw, p.cruise_speed_mps, p.max_accel_mps2,
                               math.radians(p.yaw_rate_dps))
            path = self._path(transfer.t_end, yaw)
            self.traj = Trajectory([transfer, path])
            self.arrivals = [transfer.t_end, path.t_end]
            self.path = path
            self.wp_index = 0
            self._go(t, WAYPOINT, "take-off complete: path")
            return
        wps = p.waypoint_list() * p.loops
        self.traj, self.arrivals = waypoint_trajectory(t, here, yaw, wps, p.cruise_speed_mps, p.max_accel_mps2,
                                                       math.radians(p.yaw_rate_dps), p.hold_s)
        self.wp_index = 0
        self._go(t, WAYPOINT, "take-off complete")

    def _path(self, t0: float, yaw: float):
        p = self.p
        if p.path_generator == "points":
            return polyline_path(t0, np.asarray(p.path_points, float).reshape(-1, 3), p.path_speed_mps,
                                 p.path_ramp_s, p.path_settle_s, yaw)
        return wavy_print_path(t0, p.path_center, p.path_radius_m, p.path_wave_m, p.path_lobes, p.path_layers,
                               p.path_layer_h_m, p.path_speed_mps, p.path_ramp_s, p.path_settle_s, yaw)

    def _sample(self, t: float) -> Reference | None:
        if self.traj is None:
            return None
        n = int(round(self.p.horizon_s / self.p.sample_dt_s)) + 1
        if self.p.mission == "step" and not self.p.step_preview and self.state == WAYPOINT:
            r, v, a, y, w = self.traj.sample(t)          # the setpoint now, held over the horizon
            return Reference(t, self.p.sample_dt_s, np.tile(r, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)),
                             np.full(n, y), np.zeros(n))
        P, V, A, Y, W = self.traj.sample_horizon(t, n, self.p.sample_dt_s)
        return Reference(t, self.p.sample_dt_s, P, V, A, Y, W)
