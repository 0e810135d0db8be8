"""Closed-loop kinematic landing on the moving pattern (tests, bench, scenario prototyping).

A kinematic MAV follows the landing reference: v_cmd = v_ref + K_p (r_ref − r_B) (saturated),
the velocity follows v_cmd with a first-order lag τ and an acceleration limit, and the attitude is
the one that produces that acceleration (thrust along a + g e_z, yaw 0).  The downward camera is
rendered from that pose at 20 Hz, the tracker's estimate reaches the mission ``latency_s`` after
the exposure, and the mission runs at 100 Hz on the tracker's constant-velocity prediction.  The
MAV stops on the platform (or the ground) on contact; the run ends at Landed (disarm) or timeout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safemav.common import quat

from .core import TargetTracker, TrackerParams
from .landing import LandingMission, LandingParams, MavState
from .render import Renderer, RenderParams, VehicleParams, camera_pose


@dataclass(frozen=True)
class KinematicMav:
    tau_s: float = 0.15          # velocity lag (assumed)
    kp: float = 2.0              # position gain [1/s] (assumed)
    v_max_xy: float = 8.0        # [m/s]
    v_max_z: float = 2.5         # [m/s]
    a_max: float = 5.0           # [m/s^2] (~27 deg tilt)
    dt: float = 0.01             # control / integration step [s]


@dataclass
class LandingRun:
    landed: bool
    on_target: bool
    e_xy_m: float
    t_tracking_s: float
    transitions: list = field(default_factory=list)
    trace: dict = field(default_factory=dict)
    tracker_counters: dict = field(default_factory=dict)


def run_landing(speed_mps: float, seed: int = 0, t_max_s: float = 25.0, latency_s: float = 0.075,
                r0_WB=(0.0, 0.0, 5.2), arrive_s: float = 3.0, occlude=None, on_frame=None,
                mav: KinematicMav = KinematicMav(), landing: LandingParams | None = None,
                tracker: TrackerParams | None = None, render: RenderParams | None = None) -> LandingRun:
    """Fly one landing; ``occlude(t) -> bool`` blanks the camera image when true."""
    vp = VehicleParams(speed_mps=speed_mps, s0_m=-speed_mps * arrive_s)
    rp = render or RenderParams(vehicle=vp)
    R = Renderer(rp, seed=seed)
    trk = TargetTracker(tracker or TrackerParams(camera=rp.camera, pattern=rp.pattern))
    mis = LandingMission(landing)
    r = np.array(r0_WB, float)
    v = np.zeros(3)
    a = np.zeros(3)
    n_cam = int(round(1.0 / (rp.camera.rate_hz * mav.dt)))
    pending = []       # (t_available, estimate)
    est = None
    tr = {"t": [], "r_WB": [], "r_WT": [], "mode": [], "est_r_WT": [], "n_kp": [], "r_ref": [], "v_ref": [], "v_WB": []}
    landed = False
    steps = int(t_max_s / mav.dt)
    for k in range(steps + 1):
        t = k * mav.dt
        truth = R.target(t)
        # attitude from the commanded acceleration (yaw 0)
        f = a + np.array([0.0, 0.0, 9.81])
        z_B = f / np.linalg.norm(f)
        x_c = np.array([1.0, 0.0, 0.0])
        y_B = np.cross(z_B, x_c)
        y_B /= np.linalg.norm(y_B)
        x_B = np.cross(y_B, z_B)
        q_WB = quat.from_matrix(np.column_stack([x_B, y_B, z_B]))
        if k % n_cam == 0:
            T_WC = camera_pose(r, q_WB, rp.camera)
            img = R.render(t, T_WC, truth)
            if occlude is not None and occlude(t):
                img[:] = 110
            e = trk.process(t, img, T_WC)
            pending.append((t + latency_s, e))
            if on_frame is not None:
                on_frame(t, img, T_WC, e, trk, truth)
        while pending and pending[0][0] <= t + 1e-9:
            est = pending.pop(0)[1]
        est_now = est   # the mission predicts it to t (constant velocity)
        mode, ref = mis.update(t, MavState(True, r.copy(), v.copy()), est_now)
        tr["t"].append(t)
        tr["r_WB"].append(r.copy())
        tr["r_WT"].append(truth["r_WT"].copy())
        tr["mode"].append(mode)
        tr["est_r_WT"].append(None if est_now is None or not math.isfinite(est_now.t)
                              else est_now.r_WT + est_now.v_WT * (t - est_now.t))
        tr["n_kp"].append(0 if est_now is None else est_now.n_keypoints)
        tr["r_ref"].append(ref.r_W.copy())
        tr["v_ref"].append(ref.v_W.copy())
        tr["v_WB"].append(v.copy())
        if mode == "Landed":
            landed = True
            break
        # kinematic MAV
        v_cmd = ref.v_W + mav.kp * (ref.r_W - r)
        nxy = np.hypot(v_cmd[0], v_cmd[1])
        if nxy > mav.v_max_xy:
            v_cmd[:2] *= mav.v_max_xy / nxy
        v_cmd[2] = np.clip(v_cmd[2], -mav.v_max_z, mav.v_max_z)
        a = (v_cmd - v) / mav.tau_s
        na = np.linalg.norm(a)
        if na > mav.a_max:
            a *= mav.a_max / na
        v = v + a * mav.dt
        r = r + v * mav.dt
        # contact: platform (within the pattern) or ground
        d = r[:2] - truth["r_WT"][:2]
        C_WT = quat.to_matrix(truth["q_WT"])
        d_T = C_WT[:2, :2].T @ d
        half = rp.pattern.size_m / 2
        floor = truth["r_WT"][2] if np.all(np.abs(d_T) <= half) else 0.0
        if r[2] <= floor:
            r[2] = floor
            v = truth["v_WT"].copy() if floor > 0 else np.zeros(3)   # friction: moves with the platform
            v[2] = 0.0
    truth = R.target(tr["t"][-1])
    e_xy = float(np.hypot(*(r[:2] - truth["r_WT"][:2])))
    C_WT = quat.to_matrix(truth["q_WT"])
    d_T = C_WT[:2, :2].T @ (r[:2] - truth["r_WT"][:2])
    on = landed and bool(np.all(np.abs(d_T) <= rp.pattern.size_m / 2)) and r[2] > 0.5 * truth["r_WT"][2]
    t_trk = (mis.t_landed - mis.t_first_detection) if (landed and mis.t_first_detection is not None) else math.nan
    return LandingRun(landed=landed, on_target=on, e_xy_m=e_xy, t_tracking_s=t_trk,
                      transitions=list(mis.transitions), trace=tr, tracker_counters=dict(trk.counters))
