"""Aerial-writing sequence (thesis 5.8–5.9): hover → approach the wall → write → retreat, as
horizon references of the hybrid NMPC — pure core, no ROS, no clock.

Take-off and landing are the mission node's (mission ``hover``); this sequence starts from the
hover point once the mission holds there, and tells its caller when it is done (the node then
commands the landing).  Timeline from ``start(t, r_hover)``:

    approach  min-jerk from r_hover to the MAV pose of the first writing sample (eq 5.12)
    dwell     hold there, pen retracted, end effector tracked
    write     the writing trajectory (writing.py): strokes in contact, travel retracted
    dwell     hold at the last sample
    retreat   min-jerk back to r_hover; then ``done``

The end effector terms are tracked (track_E = 1) from the first dwell to the last one; in the
approach and the retreat the MAV is a free flyer (track_E = 0, f^r = 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safemav.common.params import param

from . import writing as W

IDLE, APPROACH, DWELL_IN, WRITE, DWELL_OUT, RETREAT, DONE = (
    "idle", "approach", "dwell_in", "write", "dwell_out", "retreat", "done")
STATES = (IDLE, APPROACH, DWELL_IN, WRITE, DWELL_OUT, RETREAT, DONE)


@dataclass(frozen=True)
class SequenceParams:
    settle_s: float = param(3.0, lo=0, hi=600, unit="s", doc="hover this long in the mission's Hold first")
    approach_speed_mps: float = param(0.3, gt=0, hi=2, unit="m/s", assumed=True,
                                      doc="peak speed of the min-jerk approach/retreat")
    min_transfer_s: float = param(2.0, gt=0, hi=60, unit="s", doc="shortest approach/retreat")
    dwell_s: float = param(1.5, lo=0, hi=60, unit="s", doc="hold before and after writing")
    center_text: bool = param(True, doc="centre the text on the contact frame origin (else it starts there)")
    land_after: bool = param(True, doc="command the mission to land when done")


def min_jerk(t, t0: float, T: float, a: np.ndarray, b: np.ndarray):
    """Quintic rest-to-rest a → b over [t0, t0 + T]: (position, velocity) at times t (K,)."""
    s = np.clip((np.asarray(t, dtype=float) - t0) / T, 0.0, 1.0)
    p = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    dp = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    return a + p[:, None] * d, dp[:, None] * d


def centred_strokes(text: str, height_m: float, spacing: float) -> list:
    """layout() shifted so that the bounding box of the text is centred on (0, 0)."""
    strokes = W.layout(text, height_m, spacing)
    pts = np.vstack([np.array([pr.eval(s)[0] for s in np.linspace(0, pr.length, 9)])
                     for st in strokes for pr in st])
    off = -0.5 * (pts.min(axis=0) + pts.max(axis=0))
    off[2] = 0.0
    return [[pr.transformed(1.0, off) for pr in st] for st in strokes]


@dataclass
class HorizonRef:
    """References at the requested times: r_B, v_B, r_E (K, 3) W; f (K,); track_E (K,);
    contact (K,) bool (pen expected on the surface, phase DRAW); phase: sequence state at t[0]."""
    r_B: np.ndarray
    v_B: np.ndarray
    r_E: np.ndarray
    f: np.ndarray
    track_E: np.ndarray
    contact: np.ndarray
    state: str


class WritingSequence:
    def __init__(self, wp: W.WritingParams, C_WT, r_WT, r_BE0, sp: SequenceParams = SequenceParams(),
                 dt_s: float = 0.01):
        self.wp, self.sp = wp, sp
        self.C_WT, self.r_WT = np.asarray(C_WT, dtype=float), np.asarray(r_WT, dtype=float)
        self.r_BE0 = np.asarray(r_BE0, dtype=float)
        strokes = centred_strokes(wp.text, wp.height_m, wp.spacing) if sp.center_text else None
        self.traj = W.WritingTrajectory(wp, strokes=strokes)
        self.q_ref = W.facing_attitude(self.C_WT, self.r_BE0)
        S = self.traj.sampled(dt_s)
        self.S = S
        self.R = W.mav_references(S, self.C_WT, self.r_WT, self.q_ref, self.r_BE0)
        self.dt = dt_s
        self.t0 = None
        self.knots = None
        self.r_hover = None

    @property
    def duration_s(self) -> float:
        return self.traj.duration

    def start(self, t: float, r_hover) -> None:
        self.r_hover = np.asarray(r_hover, dtype=float).copy()
        p0 = self.R["r_WB"][0]
        sp = self.sp
        T_app = max(sp.min_transfer_s, 1.875 * float(np.linalg.norm(p0 - self.r_hover)) / sp.approach_speed_mps)
        T_ret = max(sp.min_transfer_s, 1.875 * float(np.linalg.norm(self.R["r_WB"][-1] - self.r_hover))
                    / sp.approach_speed_mps)
        t1 = t + T_app
        t2 = t1 + sp.dwell_s
        t3 = t2 + self.traj.duration
        t4 = t3 + sp.dwell_s
        t5 = t4 + T_ret
        self.t0 = t
        self.knots = np.array([t, t1, t2, t3, t4, t5])

    def state(self, t: float) -> str:
        if self.knots is None:
            return IDLE
        k = int(np.searchsorted(self.knots, t, side="right"))
        return (IDLE, APPROACH, DWELL_IN, WRITE, DWELL_OUT, RETREAT, DONE)[k]

    @property
    def t_write(self) -> float | None:
        return None if self.knots is None else float(self.knots[2])

    def reference(self, times) -> HorizonRef:
        """References at the absolute times ``times`` (K,) — ``start`` must have been called."""
        if self.knots is None:
            raise RuntimeError("start() first")
        t = np.asarray(times, dtype=float)
        K = len(t)
        t0, t1, t2, t3, t4, t5 = self.knots
        R, S = self.R, self.S
        n = len(S["t"])
        # writing samples (clamped at both ends), linear interpolation on the 10 ms grid
        x = np.clip((t - t2) / self.dt, 0.0, n - 1.0)
        i = np.minimum(np.floor(x).astype(int), n - 2) if n > 1 else np.zeros(K, dtype=int)
        a = (x - i)[:, None] if n > 1 else np.zeros((K, 1))
        j = np.minimum(i + 1, n - 1)

        def lerp(A):
            return (1 - a) * A[i] + a * A[j]
        r_B, v_B, r_E = lerp(R["r_WB"]), lerp(R["v_WB"]), lerp(R["r_WE"])
        f = ((1 - a[:, 0]) * S["f_ref"][i] + a[:, 0] * S["f_ref"][j])
        contact = S["contact"][np.where(a[:, 0] < 0.5, i, j)].copy()
        outside = (t < t2) | (t > t3)
        v_B[outside] = 0.0
        contact[outside] = False
        track = ((t >= t1) & (t <= t4)).astype(float)
        app, ret = t < t1, t > t4
        if app.any():
            p, v = min_jerk(t[app], t0, t1 - t0, self.r_hover, R["r_WB"][0])
            r_B[app], v_B[app] = p, v
        if ret.any():
            p, v = min_jerk(t[ret], t4, t5 - t4, R["r_WB"][-1], self.r_hover)
            r_B[ret], v_B[ret] = p, v
        free = app | ret
        if free.any():
            from safemav.common import quat
            r_E[free] = r_B[free] + quat.to_matrix(self.q_ref) @ self.r_BE0
            f[free] = 0.0
        return HorizonRef(r_B, v_B, r_E, f, track, contact, self.state(float(t[0])))


__all__ = ["SequenceParams", "WritingSequence", "HorizonRef", "min_jerk", "centred_strokes", "STATES",
           "IDLE", "APPROACH", "DWELL_IN", "WRITE", "DWELL_OUT", "RETREAT", "DONE"]
