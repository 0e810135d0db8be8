"""Aerial-writing references (thesis 5.8): text → stroke font → end effector path in the contact
frame T with a constant-acceleration profile and contact flags → MAV references (eq 5.12).

Contact frame T: origin on the surface, x_T along the writing direction, y_T up the text, z_T the
surface normal pointing *out of* the surface (towards the MAV).  The pen writes at
z_TE = -press_depth (the spring of eq 5.4 is compressed by press_depth, reference force
f_c^r = k_s · press_depth) and travels between strokes retracted at z_TE = +retract_height.

Font: a small built-in stroke font (lines and circular arcs, cap height 1, baseline y = 0) with
the characters of "RSS", "E=mc^2", "Hello" and a few more; ``^`` raises the next character as a
superscript (E=mc^2 → E = mc²).

Profile: the path is cut into pieces at every corner (tangent jump) and at every stroke
start/end; each piece starts and ends at rest.  Along a piece the speed is the fastest
constant-acceleration profile (forward/backward pass on a fine arc-length grid) with
|v| ≤ v_max, tangential acceleration ≤ a_max/√2 and centripetal v²κ ≤ a_max/√2, hence
‖a‖ ≤ a_max everywhere (the thesis limits ‖v_E^r‖ and ‖a_E^r‖).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safemav.common import quat
from safemav.common.params import param

# ------------------------------------------------------------------ geometry primitives


@dataclass(frozen=True)
class Line:
    p0: np.ndarray
    p1: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    def eval(self, s: float):
        """(position, unit tangent, curvature vector κN) at arc length s."""
        t = (self.p1 - self.p0) / self.length
        return self.p0 + s * t, t, np.zeros(3)

    @property
    def curvature(self) -> float:
        return 0.0

    def end_tangents(self):
        t = (self.p1 - self.p0) / self.length
        return t, t

    def transformed(self, scale: float, offset: np.ndarray) -> "Line":
        return Line(self.p0 * scale + offset, self.p1 * scale + offset)


@dataclass(frozen=True)
class Arc:
    """Circular arc in the plane z = centre[2]: angle a0 → a1 (radians; a1 > a0 counter-clockwise)."""
    centre: np.ndarray
    radius: float
    a0: float
    a1: float

    @property
    def length(self) -> float:
        return abs(self.a1 - self.a0) * self.radius

    @property
    def p0(self):
        return self.eval(0.0)[0]

    @property
    def p1(self):
        return self.eval(self.length)[0]

    @property
    def curvature(self) -> float:
        return 1.0 / self.radius

    def eval(self, s: float):
        d = 1.0 if self.a1 >= self.a0 else -1.0
        a = self.a0 + d * s / self.radius
        c, sn = math.cos(a), math.sin(a)
        pos = self.centre + self.radius * np.array([c, sn, 0.0])
        tan = d * np.array([-sn, c, 0.0])
        return pos, tan, -np.array([c, sn, 0.0]) / self.radius

    def end_tangents(self):
        return self.eval(0.0)[1], self.eval(self.length)[1]

    def transformed(self, scale: float, offset: np.ndarray) -> "Arc":
        return Arc(self.centre * scale + offset, self.radius * scale, self.a0, self.a1)


def _L(x0, y0, x1, y1) -> Line:
    return Line(np.array([x0, y0, 0.0]), np.array([x1, y1, 0.0]))


def _A(cx, cy, r, d0, d1) -> Arc:
    return Arc(np.array([cx, cy, 0.0]), r, math.radians(d0), math.radians(d1))


# ------------------------------------------------------------------ stroke font
# glyph: (advance width, [stroke, ...]); a stroke is a connected list of primitives, drawn in
# one contact segment.  Cap height 1, x-height 0.55, baseline 0.
XH = 0.55
FONT: dict[str, tuple[float, list[list]]] = {
    "R": (0.6, [[_L(0, 0, 0, 1), _L(0, 1, 0.3, 1), _A(0.3, 0.75, 0.25, 90, -90), _L(0.3, 0.5, 0, 0.5)],
                [_L(0.25, 0.5, 0.6, 0)]]),
    "S": (0.6, [[_A(0.3, 0.75, 0.25, 20, 270), _A(0.3, 0.25, 0.25, 90, -160)]]),
    "E": (0.5, [[_L(0, 1, 0, 0)], [_L(0, 1, 0.5, 1)], [_L(0, 0.5, 0.4, 0.5)], [_L(0, 0, 0.5, 0)]]),
    "=": (0.5, [[_L(0, 0.3, 0.5, 0.3)], [_L(0, 0.55, 0.5, 0.55)]]),
    "m": (0.6, [[_L(0, 0, 0, XH)], [_A(0.15, 0.4, 0.15, 180, 0), _L(0.3, 0.4, 0.3, 0)],
                [_A(0.45, 0.4, 0.15, 180, 0), _L(0.6, 0.4, 0.6, 0)]]),
    "c": (0.5, [[_A(0.25, XH / 2, XH / 2, 45, 315)]]),
    "2": (0.5, [[_A(0.25, 0.75, 0.25, 160, -40), _L(0.25 + 0.25 * math.cos(math.radians(-40)),
                                                      0.75 + 0.25 * math.sin(math.radians(-40)), 0, 0),
                 _L(0, 0, 0.5, 0)]]),
    "H": (0.5, [[_L(0, 0, 0, 1)], [_L(0.5, 0, 0.5, 1)], [_L(0, 0.5, 0.5, 0.5)]]),
    "e": (0.5, [[_L(0, XH / 2, 0.5, XH / 2), _A(0.25, XH / 2, 0.25, 0, 320)]]),
    "l": (0.2, [[_L(0.1, 1, 0.1, 0)]]),
    "o": (0.5, [[_A(0.25, XH / 2, 0.25, 90, 450)]]),
    "I": (0.2, [[_L(0.1, 1, 0.1, 0)]]),
    "T": (0.5, [[_L(0, 1, 0.5, 1)], [_L(0.25, 1, 0.25, 0)]]),
    "L": (0.5, [[_L(0, 1, 0, 0), _L(0, 0, 0.5, 0)]]),
    "O": (0.6, [[_A(0.3, 0.5, 0.3, 90, 450)]]),
    "1": (0.3, [[_L(0.05, 0.8, 0.2, 1), _L(0.2, 1, 0.2, 0)]]),
    "-": (0.4, [[_L(0, 0.45, 0.4, 0.45)]]),
    " ": (0.5, []),
}
SUPERSCRIPT_SCALE, SUPERSCRIPT_RISE = 0.6, 0.55


def layout(text: str, height_m: float, spacing: float = 0.2) -> list[list]:
    """Strokes (lists of primitives in T, z = 0, metres) of ``text`` with cap height height_m."""
    strokes: list[list] = []
    x = 0.0
    sup = False
    for ch in text:
        if ch == "^":
            sup = True
            continue
        if ch not in FONT:
            raise ValueError(f"character {ch!r} is not in the stroke font (have: {''.join(sorted(FONT))}^)")
        adv, glyph = FONT[ch]
        scale = height_m * (SUPERSCRIPT_SCALE if sup else 1.0)
        off = np.array([x, height_m * SUPERSCRIPT_RISE if sup else 0.0, 0.0])
        for st in glyph:
            strokes.append([p.transformed(scale, off) for p in st])
        x += (adv + spacing) * scale
        sup = False
    return strokes


def stroke_points(strokes) -> list[np.ndarray]:
    """Defining points of each stroke (primitive ends, (K, 3))."""
    out = []
    for st in strokes:
        pts = [st[0].p0] + [p.p1 for p in st]
        out.append(np.array(pts))
    return out


# ------------------------------------------------------------------ parameters


@dataclass(frozen=True)
class WritingParams:
    text: str = param("RSS", doc="text to write")
    height_m: float = param(0.10, gt=0, hi=1.0, unit="m", doc="cap height (thesis: sizes 10-40 cm)")
    spacing: float = param(0.2, lo=0, hi=2, doc="letter spacing (fraction of the height)")
    v_max_mps: float = param(0.075, gt=0, hi=1, unit="m/s", doc="max ‖v_E^r‖ (thesis RSS: 7.5 cm/s)")
    a_max_mps2: float = param(0.025, gt=0, hi=5, unit="m/s^2", doc="max ‖a_E^r‖ (thesis RSS: 2.5 cm/s²)")
    press_depth_m: float = param(0.005, lo=0, hi=0.05, unit="m", assumed=True,
                                 doc="pen spring compression while writing (f_c^r = k_s · depth)")
    retract_height_m: float = param(0.03, gt=0, hi=0.3, unit="m", assumed=True,
                                    doc="pen distance from the surface between strokes")
    k_s: float = param(42.95, gt=0, unit="N/m", doc="contact spring coefficient (Table 5.1)")
    corner_deg: float = param(5.0, gt=0, hi=90, unit="deg", doc="tangent jump treated as a corner (stop)")
    ds_m: float = param(0.0005, gt=0, hi=0.01, unit="m", doc="arc-length grid of the profile")


# ------------------------------------------------------------------ constant-acceleration profile

TRAVEL, APPROACH, DRAW, RETRACT = 0, 1, 2, 3
PHASE_NAMES = {TRAVEL: "travel", APPROACH: "approach", DRAW: "draw", RETRACT: "retract"}


@dataclass
class _Piece:
    prims: list
    phase: int
    stroke: int
    s_edges: np.ndarray = field(default=None)      # cumulative primitive lengths (n+1,)
    s: np.ndarray = field(default=None)            # grid (K+1,)
    v: np.ndarray = field(default=None)            # speed at the grid nodes
    a: np.ndarray = field(default=None)            # tangential acceleration per interval (K,)
    t: np.ndarray = field(default=None)            # time at the grid nodes, from the piece start

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def eval_s(self, s: float):
        i = int(np.clip(np.searchsorted(self.s_edges, s, side="right") - 1, 0, len(self.prims) - 1))
        return self.prims[i].eval(min(max(s - self.s_edges[i], 0.0), self.prims[i].length))


def _profile(piece: _Piece, v_max: float, a_t: float, a_n: float, ds: float) -> None:
    lens = np.array([p.length for p in piece.prims])
    piece.s_edges = np.concatenate([[0.0], np.cumsum(lens)])
    grid, vlim_iv = [0.0], []
    for p, s0 in zip(piece.prims, piece.s_edges[:-1]):
        n = max(1, int(math.ceil(p.length / ds)))
        grid.extend(s0 + p.length * np.arange(1, n + 1) / n)
        k = p.curvature
        vl = v_max if k <= 0 else min(v_max, math.sqrt(a_n / k))
        vlim_iv.extend([vl] * n)
    s = np.array(grid)
    vl = np.array(vlim_iv)
    node_lim = np.minimum(np.concatenate([[vl[0]], vl]), np.concatenate([vl, [vl[-1]]]))
    node_lim[0] = node_lim[-1] = 0.0
    h = np.diff(s)
    v2 = node_lim ** 2
    for i in range(len(h)):                                   # forward: accelerate
        v2[i + 1] = min(v2[i + 1], v2[i] + 2 * a_t * h[i])
    for i in range(len(h) - 1, -1, -1):                       # backward: decelerate
        v2[i] = min(v2[i], v2[i + 1] + 2 * a_t * h[i])
    v = np.sqrt(np.maximum(v2, 0.0))
    piece.s, piece.v = s, v
    piece.a = (v[1:] ** 2 - v[:-1] ** 2) / (2 * h)
    piece.t = np.concatenate([[0.0], np.cumsum(2 * h / (v[1:] + v[:-1]))])


def _split_corners(stroke: list, corner_rad: float) -> list[list]:
    out, cur = [], [stroke[0]]
    for prev, nxt in zip(stroke, stroke[1:]):
        t_end, t_start = prev.end_tangents()[1], nxt.end_tangents()[0]
        if math.acos(float(np.clip(t_end @ t_start, -1, 1))) > corner_rad:
            out.append(cur)
            cur = []
        cur.append(nxt)
    out.append(cur)
    return out


class WritingTrajectory:
    """End effector reference in T: ``sample(t)`` or ``sampled(dt)``."""

    def __init__(self, params: WritingParams = WritingParams(), strokes: list | None = None):
        self.p = params
        self.strokes = layout(params.text, params.height_m, params.spacing) if strokes is None else strokes
        if not self.strokes:
            raise ValueError("nothing to write")
        zd, zr = -params.press_depth_m, params.retract_height_m
        dz_draw, dz_up = np.array([0, 0, zd]), np.array([0, 0, zr])
        pieces: list[_Piece] = []
        prev_end = None
        for k, st in enumerate(self.strokes):
            start = st[0].p0
            if prev_end is not None and np.linalg.norm(start - prev_end) > 1e-9:
                pieces.append(_Piece([Line(prev_end + dz_up, start + dz_up)], TRAVEL, k))
            pieces.append(_Piece([Line(start + dz_up, start + dz_draw)], APPROACH, k))
            for sub in _split_corners(st, math.radians(params.corner_deg)):
                pieces.append(_Piece([p.transformed(1.0, dz_draw) for p in sub], DRAW, k))
            prev_end = st[-1].p1
            pieces.append(_Piece([Line(prev_end + dz_draw, prev_end + dz_up)], RETRACT, k))
        a_c = params.a_max_mps2 / math.sqrt(2.0)
        for pc in pieces:
            _profile(pc, params.v_max_mps, a_c, a_c, params.ds_m)
        self.pieces = pieces
        self.t_knots = np.concatenate([[0.0], np.cumsum([pc.duration for pc in pieces])])
        self.duration = float(self.t_knots[-1])
        self.start = pieces[0].eval_s(0.0)[0]

    @property
    def n_contact_segments(self) -> int:
        return len(self.strokes)

    def contact_time(self) -> float:
        return float(sum(pc.duration for pc in self.pieces if pc.phase == DRAW))

    def sample(self, t: float):
        """(r_TE, v_TE, a_TE, phase, stroke index) at time t (held at the ends)."""
        t = min(max(float(t), 0.0), self.duration)
        j = int(np.clip(np.searchsorted(self.t_knots, t, side="right") - 1, 0, len(self.pieces) - 1))
        pc = self.pieces[j]
        tau = t - self.t_knots[j]
        i = int(np.clip(np.searchsorted(pc.t, tau, side="right") - 1, 0, len(pc.a) - 1))
        dt = min(max(tau - pc.t[i], 0.0), pc.t[i + 1] - pc.t[i])
        a = pc.a[i]
        sd = pc.v[i] + a * dt
        s = min(pc.s[i] + pc.v[i] * dt + 0.5 * a * dt * dt, pc.s[-1])
        pos, tan, kn = pc.eval_s(s)
        return pos, tan * sd, tan * a + kn * sd * sd, pc.phase, pc.stroke

    def sampled(self, dt: float = 0.01) -> dict:
        """Samples on t = 0, dt, ...: t, r_TE, v_TE, a_TE (K, 3), phase, stroke (K,), contact (bool),
        f_ref (reference contact force, eq 5.6f)."""
        ts = np.arange(0.0, self.duration + 0.5 * dt, dt)
        R, V, A = (np.zeros((len(ts), 3)) for _ in range(3))
        ph, sk = np.zeros(len(ts), dtype=int), np.zeros(len(ts), dtype=int)
        for n, t in enumerate(ts):
            R[n], V[n], A[n], ph[n], sk[n] = self.sample(t)
        contact = ph == DRAW
        f_ref = self.p.k_s * np.maximum(-R[:, 2], 0.0)
        return {"t": ts, "r_TE": R, "v_TE": V, "a_TE": A, "phase": ph, "stroke": sk, "contact": contact,
                "f_ref": f_ref}


# ------------------------------------------------------------------ MAV references (eq 5.12)

def facing_attitude(C_WT: np.ndarray, r_BE0: np.ndarray) -> np.ndarray:
    """Level q_WB whose yaw points the nominal arm direction r_BE0 (horizontal part) into the
    surface (along -z_T, horizontal part): the end effector is perpendicular to the surface."""
    n = -np.asarray(C_WT)[:, 2]
    if math.hypot(n[0], n[1]) < 1e-6:
        raise ValueError("surface normal is vertical: no facing yaw (floor/ceiling writing)")
    yaw = math.atan2(n[1], n[0]) - math.atan2(r_BE0[1], r_BE0[0])
    return quat.from_yaw(yaw)


def mav_references(samples: dict, C_WT: np.ndarray, r_WT: np.ndarray, q_WB: np.ndarray,
                   r_BE0: np.ndarray, w_B: np.ndarray | None = None) -> dict:
    """eq 5.12: r_WB^r = r_WE^r - C_WB r_BE0, v_WB^r = v_WE^r - C_WB (ω^r × r_BE0); also a_WB^r.
    Constant reference attitude (ω^r = 0) unless w_B is given.  Returns r_WE, v_WE, a_WE, r_WB,
    v_WB, a_WB (K, 3) and q_WB (K, 4)."""
    C_WT = np.asarray(C_WT, dtype=float)
    r_WE = samples["r_TE"] @ C_WT.T + np.asarray(r_WT, dtype=float)
    v_WE = samples["v_TE"] @ C_WT.T
    a_WE = samples["a_TE"] @ C_WT.T
    C_WB = quat.to_matrix(q_WB)
    w = np.zeros(3) if w_B is None else np.asarray(w_B, dtype=float)
    r_WB = r_WE - C_WB @ r_BE0
    v_WB = v_WE - C_WB @ np.cross(w, r_BE0)
    a_WB = a_WE - C_WB @ np.cross(w, np.cross(w, r_BE0))
    K = len(r_WE)
    return {"r_WE": r_WE, "v_WE": v_WE, "a_WE": a_WE, "r_WB": r_WB, "v_WB": v_WB, "a_WB": a_WB,
            "q_WB": np.tile(q_WB, (K, 1))}


__all__ = ["FONT", "layout", "stroke_points", "WritingParams", "WritingTrajectory", "facing_attitude",
           "mav_references", "Line", "Arc", "TRAVEL", "APPROACH", "DRAW", "RETRACT", "PHASE_NAMES"]
