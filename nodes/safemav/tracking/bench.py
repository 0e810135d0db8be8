"""Benchmarks of the downward-camera pipeline: ``bench('tracker')``.

Frames are rendered first (752 x 480, the pattern 2-6 m below a camera following it at 3.5 m/s),
then timed per frame, single process:

* ``detection``: a frame in 'search' mode (AprilTag detection on the full image, PnP, EKF init);
* ``tracking``: a regular 'track' frame (EKF prediction, 16 warped-template searches, χ² gating,
  update) — the headline ``median_ms`` / ``p99_ms``;
* ``track_all``: every 'track' frame including the periodic tag re-detection (every 10th);
* ``render``: the camera simulation itself (not part of the flight pipeline).
"""
from __future__ import annotations

import math
import time

import numpy as np

from safemav.common import quat

from .core import TargetTracker
from .render import Renderer, RenderParams, VehicleParams, camera_pose


def _stats(ts_s):
    a = np.asarray(ts_s) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "n": int(len(a))}


def bench(name: str = "tracker", quick: bool = False) -> dict:
    if name != "tracker":
        raise ValueError(f"unknown benchmark {name!r} (have: tracker)")
    n = 60 if quick else 300
    R = Renderer(RenderParams(vehicle=VehicleParams(speed_mps=3.5)), seed=1)
    frames, t_render = [], []
    for k in range(n):
        t = 0.05 * k
        height = 2.0 + 4.0 * (0.5 + 0.5 * math.sin(0.3 * t))
        r_WB = R.target(t - 0.2)["r_WT"] + np.array([0.5 * math.sin(t), 0.3 * math.cos(0.7 * t), height])
        T_WC = camera_pose(r_WB, quat.from_euler(0.1 * math.sin(2 * t), 0.08 * math.cos(1.3 * t), 0.3))
        t0 = time.perf_counter()
        img = R.render(t, T_WC)
        t_render.append(time.perf_counter() - t0)
        frames.append((t, img, T_WC))
    # detection frames: every frame in 'search' mode
    trk = TargetTracker()
    t_det = []
    for f in frames:
        trk.mode = "search"
        t0 = time.perf_counter()
        trk.process(*f)
        t_det.append(time.perf_counter() - t0)
    # tracking frames
    trk = TargetTracker()
    trk.process(*frames[0])
    t_trk, t_all, n_kp, errs = [], [], [], []
    for f in frames[1:]:
        before = trk.counters["redetections"]
        t0 = time.perf_counter()
        e = trk.process(*f)
        dt = time.perf_counter() - t0
        t_all.append(dt)
        if trk.counters["redetections"] == before:
            t_trk.append(dt)
        n_kp.append(e.n_keypoints)
        errs.append(float(np.linalg.norm(e.r_WT - R.target(f[0])["r_WT"])))
    out = {"name": "tracker", **_stats(t_trk)}
    out.update({"image": "752x480", "frames": n,
                "detection": _stats(t_det), "tracking": _stats(t_trk), "track_all": _stats(t_all),
                "render": _stats(t_render),
                "mean_keypoints": float(np.mean(n_kp)), "pos_err_median_m": float(np.median(errs)),
                "pos_err_max_m": float(np.max(errs)), "lost": trk.counters["lost"],
                "goal_ms": 5.0})
    return out


if __name__ == "__main__":  # pragma: no cover
    import json
    print(json.dumps(bench("tracker", quick=True), indent=1))
