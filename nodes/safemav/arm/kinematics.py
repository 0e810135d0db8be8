"""Delta arm kinematics (thesis 2.3, eq 2.10–2.17, Table 2.2): pure numpy/scipy, no ROS.

Frame A (arm base): origin at the centre of the base triangle, z_A along the base normal, the
end effector E hangs *below* the base (z_AE < 0).  Arm i (i = 1, 2, 3) lies in the plane rotated
by φ_i = 0°, 120°, 240° about z_A; its servo axis is at R·C_z(φ_i) e_x, tangential to the base circle.

Joint angle convention (eq 2.10): θ_i = 0 is the servo link horizontal and pointing outwards,
θ_i > 0 turns the elbow *down*: elbow J_i = C_z(φ_i) [(R + L cos θ_i), 0, -L sin θ_i].
(Eq 2.16 writes θ = arcsin(z_I / L) with the opposite sign; we follow eq 2.10 and use atan2,
which also covers links past vertical.  Eq 2.10 also drops the factor L of the sin term, and eq
2.15a writes x_E = x'_J2 where the solution of eq 2.14 is x'_J2 / 2: both are typos.)

Mechanically impossible solutions are eliminated:
* FK (eq 2.15): of the two sphere intersections, the one above the base (z_AE > 0) is dropped;
* IK (eq 2.16): of the two elbow solutions per arm, those violating the servo range or a ball
  joint cone are dropped; if both remain, the elbow-out one (larger cos θ) is taken.

Joint limits (documented; the thesis gives none numerically, so all are ASSUMED):
* servo angle θ_i ∈ [theta_min, theta_max] (AX-18A range 300°, here limited by the link hitting
  the base plate above and the motor body below);
* magnetic universal (ball) joints: the rod may tilt at most ``elbow_cone`` from the socket axis
  at the elbow (the socket axis is normal to the servo link, in the arm plane, pointing down at
  θ = 0) and at most ``effector_cone`` from the effector plate normal (+z_A, the socket faces up);
* safety zone (no collision with the propellers / frame, thesis 5.6): z_AE ∈ [z_min, z_max] and
  horizontal radius ≤ radius_max.

Workspace volume (``workspace_volume``, 2.5 mm grid): 4.65e-3 m³ with the limits below, against
the thesis's 1.51e-2 m³.  With Table 2.2 and no limit at all except the effector socket facing
up (E below the base, θ free over 360°) the volume is 1.17e-2 m³ (1 cm grid), so Table 2.2 alone
cannot give 1.51e-2 m³: the thesis arm must differ (joint offsets, link lengths to the ball
centres) or count differently.  The servo range here (θ ∈ [-45°, 100°], assumed) is what cuts the
most (without it 6.7e-3 m³); the 70° ball-joint cones cut little (4.8e-3 without them).

``reachable(p)`` tests all of the above; ``project(p)`` reprojects an infeasible command onto the
nearest point of the feasible set (its boundary), solved in joint space with SLSQP.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import minimize

from safemav.common.params import param, section

PHI = np.radians([0.0, 120.0, 240.0])
_C, _S = np.cos(PHI), np.sin(PHI)


def Cz(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


C_Z = np.stack([Cz(p) for p in PHI])          # (3, 3, 3): C_z(0), C_z(120°), C_z(240°)


# ------------------------------------------------------------------ parameters

@dataclass(frozen=True)
class ArmGeometry:
    """Table 2.2."""
    R_m: float = param(0.072, gt=0, hi=1, unit="m", doc="arm base radius R (Table 2.2)")
    r_m: float = param(0.025, gt=0, hi=1, unit="m", doc="end effector radius r (Table 2.2)")
    L_m: float = param(0.065, gt=0, hi=1, unit="m", doc="servo link length L (Table 2.2)")
    l_m: float = param(0.202, gt=0, hi=2, unit="m", doc="rod length l (Table 2.2)")

    def validate(self):
        if self.r_m >= self.R_m:
            raise ValueError("end effector radius r must be smaller than the base radius R")


@dataclass(frozen=True)
class JointLimits:
    """Mechanical limits of every joint (revolute and universal); the thesis gives no numbers."""
    theta_min_rad: float = param(math.radians(-45.0), lo=-math.pi / 2, hi=0.0, unit="rad", assumed=True,
                                 doc="servo link up-limit (link hits the base plate)")
    theta_max_rad: float = param(math.radians(100.0), lo=0.0, hi=math.pi, unit="rad", assumed=True,
                                 doc="servo link down-limit (link hits the servo body)")
    elbow_cone_rad: float = param(math.radians(70.0), gt=0, hi=math.pi / 2, unit="rad", assumed=True,
                                  doc="max rod tilt from the elbow socket axis (8 mm ball in a 10 mm countersunk magnet)")
    effector_cone_rad: float = param(math.radians(70.0), gt=0, hi=math.pi / 2, unit="rad", assumed=True,
                                     doc="max rod tilt from the effector plate normal")

    def validate(self):
        if self.theta_min_rad >= self.theta_max_rad:
            raise ValueError("theta_min_rad must be < theta_max_rad")


@dataclass(frozen=True)
class SafeZone:
    """Where the end effector may be commanded (clear of propellers/frame, thesis 5.6)."""
    enabled: bool = param(True, doc="apply the zone in reachable()/project() (False: kinematics only)")
    z_min_m: float = param(-0.30, lo=-2, hi=0, unit="m", assumed=True, doc="lowest z_AE")
    z_max_m: float = param(-0.09, lo=-2, hi=0, unit="m", assumed=True,
                           doc="highest z_AE (keeps the links and rods clear of the frame)")
    radius_max_m: float = param(0.16, gt=0, hi=2, unit="m", assumed=True,
                                doc="max horizontal distance of E from the arm axis (propeller clearance)")

    def validate(self):
        if self.z_min_m >= self.z_max_m:
            raise ValueError("z_min_m must be < z_max_m")


@dataclass(frozen=True)
class ServoParams:
    """Dynamixel AX-18A-like position servos: 0..1023 over 300°, centre 512, speed register."""
    units_max: int = param(1023, gt=0, doc="goal position range (AX-18A: 0..1023)")
    range_deg: float = param(300.0, gt=0, hi=360, unit="deg", doc="angle spanned by 0..units_max")
    center_units: int = param(512, lo=0, doc="goal position at the joint zero (plus offset)")
    direction: tuple[int, ...] = param([1, 1, 1], length=3, choices=[-1, 1],
                                       doc="+1: positive servo units turn θ_i positive")
    offset_rad: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-1, hi=1, unit="rad", assumed=True,
                                          doc="θ_i at centre_units (horn mounting offset)")
    max_speed_radps: float = param(6.0, gt=0, hi=12, unit="rad/s", assumed=True,
                                   doc="joint speed limit (AX-18A no-load ≈ 97 rpm = 10.2 rad/s at 12 V)")
    rpm_per_speed_unit: float = param(0.111, gt=0, unit="rpm", doc="moving-speed register resolution")

    @property
    def rad_per_unit(self) -> float:
        return math.radians(self.range_deg) / self.units_max


@dataclass(frozen=True)
class DeltaParams:
    geometry: ArmGeometry = section(ArmGeometry)
    limits: JointLimits = section(JointLimits)
    safe: SafeZone = section(SafeZone)
    servo: ServoParams = section(ServoParams)
    nominal_theta_rad: tuple[float, ...] = param([0.45, 0.45, 0.45], length=3, unit="rad", assumed=True,
                                                 doc="joint angles of the nominal end effector position r_AE0")


# ------------------------------------------------------------------ kinematics

def _elbows(theta: np.ndarray, g: ArmGeometry, shift: float) -> np.ndarray:
    """(..., 3, 3) points C_z(φ_i)[(shift + L cos θ_i), 0, -L sin θ_i]."""
    th = np.asarray(theta, dtype=float)
    rad = shift + g.L_m * np.cos(th)
    return np.stack([rad * _C, rad * _S, -g.L_m * np.sin(th)], axis=-1)


def sphere_centres(theta, g: ArmGeometry) -> np.ndarray:
    """eq 2.10: sphere centres A r_Ji (elbows shifted inwards by r), shape (..., 3, 3)."""
    return _elbows(theta, g, g.R_m - g.r_m)


def elbows(theta, g: ArmGeometry) -> np.ndarray:
    """Physical elbow (servo link tip) positions, shape (..., 3, 3)."""
    return _elbows(theta, g, g.R_m)


def forward(theta, g: ArmGeometry = ArmGeometry()) -> np.ndarray:
    """FK, eq 2.11–2.15: joint angles (..., 3) -> A r_E (..., 3); NaN where the spheres do not meet.

    The solution above the base is mechanically impossible and eliminated."""
    J = sphere_centres(theta, g)
    J1, J2, J3 = J[..., 0, :], J[..., 1, :], J[..., 2, :]
    d21, d31 = J2 - J1, J3 - J1
    x_T = d21 / np.linalg.norm(d21, axis=-1, keepdims=True)                  # eq 2.12
    zc = np.cross(d21, d31)
    z_T = zc / np.linalg.norm(zc, axis=-1, keepdims=True)
    y_T = np.cross(z_T, x_T)
    x2 = np.sum(d21 * x_T, axis=-1)                                           # eq 2.13
    x3, y3 = np.sum(d31 * x_T, axis=-1), np.sum(d31 * y_T, axis=-1)
    xE = 0.5 * x2                                                             # eq 2.15a (x'_J2 / 2)
    yE = (x3 * x3 + y3 * y3 - x3 * x2) / (2.0 * y3)
    h2 = g.l_m ** 2 - xE * xE - yE * yE
    with np.errstate(invalid="ignore"):
        zE = np.sqrt(h2)
    base = J1 + xE[..., None] * x_T + yE[..., None] * y_T                    # eq 2.15b
    up = base + zE[..., None] * z_T
    dn = base - zE[..., None] * z_T
    return np.where((dn[..., 2] <= up[..., 2])[..., None], dn, up)


@dataclass
class IkResult:
    theta: np.ndarray        # (..., 3) joint angles (NaN where no valid solution)
    ok: np.ndarray           # (...,) all three arms have a mechanically possible solution
    reason: np.ndarray       # (...,) 0 ok, 1 out of reach, 2 joint/cone limits, 3 safety zone


def inverse(p_AE, params: DeltaParams = DeltaParams(), use_safe_zone: bool = True) -> IkResult:
    """IK, eq 2.16–2.17: A r_E (..., 3) -> joint angles, eliminating impossible solutions."""
    g, lim = params.geometry, params.limits
    p = np.asarray(p_AE, dtype=float)
    # effector joint points and servo axes in each arm's own plane: rotate E by -φ_i
    ex = p[..., None, 0] * _C + p[..., None, 1] * _S                         # (..., 3)
    ey = -p[..., None, 0] * _S + p[..., None, 1] * _C
    ez = np.broadcast_to(p[..., None, 2], ex.shape)
    Px, Py, Pz = ex + g.r_m, ey, ez                                          # eq 2.17a,b
    lp2 = g.l_m ** 2 - Py * Py                                               # projected sphere radius²
    dx, dz = Px - g.R_m, Pz                                                  # disk centre S = (R, 0, 0)
    d2 = dx * dx + dz * dz
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(d2)
        a = (g.L_m ** 2 - lp2 + d2) / (2.0 * d)
        h = np.sqrt(g.L_m ** 2 - a * a)
        reach = (lp2 > 0) & (d > 1e-12) & (g.L_m ** 2 - a * a >= 0)
        ux, uz = dx / d, dz / d
        cand = []
        for sgn in (1.0, -1.0):
            jx = a * ux - sgn * h * uz                                        # elbow relative to S
            jz = a * uz + sgn * h * ux
            cand.append(np.arctan2(-jz, jx))                                  # eq 2.16 (sign of eq 2.10)
    th = np.stack(cand, axis=-1)                                             # (..., 3, 2)
    pc = np.broadcast_to(p[..., None, None, :], th.shape + (3,))
    valid = reach[..., None] & (th >= lim.theta_min_rad) & (th <= lim.theta_max_rad)
    for k in range(2):
        ce, cf = _cones_single(pc[..., k, :], th[..., k], g)
        valid[..., k] &= (ce >= math.cos(lim.elbow_cone_rad)) & (cf >= math.cos(lim.effector_cone_rad))
    # prefer elbow-out (larger cos θ) among valid solutions
    pick_second = valid[..., 1] & (~valid[..., 0] | (np.cos(th[..., 1]) > np.cos(th[..., 0])))
    theta = np.where(pick_second, th[..., 1], th[..., 0])
    arm_ok = valid.any(axis=-1)
    ok = arm_ok.all(axis=-1)
    reason = np.where(ok, 0, np.where(~reach.all(axis=-1), 1, 2))
    if use_safe_zone and params.safe.enabled:
        sz = in_safe_zone(p, params.safe)
        reason = np.where(ok & ~sz, 3, reason)
        ok = ok & sz
    theta = np.where(ok[..., None], theta, np.nan)
    return IkResult(theta=theta, ok=ok, reason=reason)


def _cones_single(p_rep: np.ndarray, theta: np.ndarray, g: ArmGeometry):
    """cos of the rod tilt at the elbow socket and at the effector socket, (..., 3) each, for
    per-arm repeated effector positions p_rep (..., 3 arms, 3)."""
    J = elbows(theta, g)
    P = p_rep + g.r_m * np.stack([_C, _S, np.zeros(3)], axis=-1)
    rod = P - J
    with np.errstate(invalid="ignore"):
        rod = rod / np.linalg.norm(rod, axis=-1, keepdims=True)
    s = np.stack([-np.sin(theta) * _C, -np.sin(theta) * _S, -np.cos(theta)], axis=-1)
    return np.sum(rod * s, axis=-1), -rod[..., 2]


def in_safe_zone(p_AE, safe: SafeZone) -> np.ndarray:
    p = np.asarray(p_AE, dtype=float)
    return (p[..., 2] >= safe.z_min_m) & (p[..., 2] <= safe.z_max_m) & \
        (p[..., 0] ** 2 + p[..., 1] ** 2 <= safe.radius_max_m ** 2)


def reachable(p_AE, params: DeltaParams = DeltaParams(), use_safe_zone: bool = True) -> np.ndarray:
    return inverse(p_AE, params, use_safe_zone).ok


def nominal_position(params: DeltaParams = DeltaParams()) -> np.ndarray:
    """r_AE0: FK of the nominal joint angles (the point with no CoM displacement, eq 5.3b)."""
    return forward(np.asarray(params.nominal_theta_rad), params.geometry)


# ------------------------------------------------------------------ workspace

def kernel_arrays(params: DeltaParams, use_safe_zone: bool = True):
    """(geo, lim4, safe) arrays of the scalar numba kernels."""
    g, lim, sz = params.geometry, params.limits, params.safe
    geo = np.array([g.R_m, g.r_m, g.L_m, g.l_m])
    lim4 = np.array([lim.theta_min_rad, lim.theta_max_rad, math.cos(lim.elbow_cone_rad),
                     math.cos(lim.effector_cone_rad)])
    safe = np.array([1.0 if (sz.enabled and use_safe_zone) else 0.0, sz.z_min_m, sz.z_max_m, sz.radius_max_m])
    return geo, lim4, safe


def workspace_grid(params: DeltaParams = DeltaParams(), step_m: float = 0.005, use_safe_zone: bool = False,
                   bounds=((-0.26, 0.26), (-0.26, 0.26), (-0.30, 0.02)), boundary_only: bool = False):
    """Feasible points of a regular grid (cell centres): (points (K, 3), cell volume m³).
    boundary_only: only cells with an infeasible face neighbour."""
    axes = [np.arange(lo + 0.5 * step_m, hi, step_m) for lo, hi in bounds]
    ok = _grid_ok(axes[0], axes[1], axes[2], *kernel_arrays(params, use_safe_zone))
    if boundary_only:
        pad = np.pad(ok, 1, constant_values=False)
        inner = pad[2:, 1:-1, 1:-1] & pad[:-2, 1:-1, 1:-1] & pad[1:-1, 2:, 1:-1] & pad[1:-1, :-2, 1:-1] & \
            pad[1:-1, 1:-1, 2:] & pad[1:-1, 1:-1, :-2]
        ok = ok & ~inner
    i, j, k = np.nonzero(ok)
    return np.stack([axes[0][i], axes[1][j], axes[2][k]], axis=1), step_m ** 3


def workspace_volume(params: DeltaParams = DeltaParams(), step_m: float = 0.005,
                     use_safe_zone: bool = False) -> float:
    """Volume (m³) of the reachable workspace (all joint limits; optionally the safety zone).

    The default bounds must contain the workspace: with l = 0.202 m nothing lies below z = -0.30 m
    (the rods cannot reach: |z| ≤ l + L) — the grid's top (z = +0.02) is above the base."""
    pts, dv = workspace_grid(params, step_m, use_safe_zone)
    return float(len(pts) * dv)



# ------------------------------------------------------------------ scalar kernels (numba)
# The reprojection calls FK and the constraints thousands of times on single points, where numpy's
# per-call overhead (~200 µs for forward()) dominates; these scalar versions take ~1 µs.
# geo = [R, r, L, l]; lim = [cos elbow cone, cos effector cone]; safe = [enabled, z_min, z_max, rho_max]

@njit(cache=True)
def _fk1(th, geo):
    R, r, L, l = geo[0], geo[1], geo[2], geo[3]
    J = np.empty((3, 3))
    for i in range(3):
        c, s = math.cos(2.0943951023931953 * i), math.sin(2.0943951023931953 * i)
        rad = R - r + L * math.cos(th[i])
        J[i, 0], J[i, 1], J[i, 2] = rad * c, rad * s, -L * math.sin(th[i])
    d21 = J[1] - J[0]
    d31 = J[2] - J[0]
    xT = d21 / math.sqrt(d21 @ d21)
    zc = np.array([d21[1] * d31[2] - d21[2] * d31[1], d21[2] * d31[0] - d21[0] * d31[2],
                   d21[0] * d31[1] - d21[1] * d31[0]])
    zT = zc / math.sqrt(zc @ zc)
    yT = np.array([zT[1] * xT[2] - zT[2] * xT[1], zT[2] * xT[0] - zT[0] * xT[2], zT[0] * xT[1] - zT[1] * xT[0]])
    x2 = d21 @ xT
    x3, y3 = d31 @ xT, d31 @ yT
    xE = 0.5 * x2
    yE = (x3 * x3 + y3 * y3 - x3 * x2) / (2.0 * y3)
    h2 = l * l - xE * xE - yE * yE
    out = np.empty(3)
    if h2 < 0.0:
        out[:] = np.nan
        return out
    zE = math.sqrt(h2)
    sg = -1.0 if zT[2] >= 0.0 else 1.0          # the solution below the base
    for k in range(3):
        out[k] = J[0, k] + xE * xT[k] + yE * yT[k] + sg * zE * zT[k]
    return out


@njit(cache=True)
def _cons1(th, geo, lim, safe):
    """Constraint values (>= 0 feasible) at joint angles th: 3 elbow cones, 3 effector cones, 3 zone."""
    R, r = geo[0], geo[1]
    L = geo[2]
    e = _fk1(th, geo)
    out = np.empty(9)
    if not np.isfinite(e[0]):
        out[:] = -1.0
        return out
    for i in range(3):
        c, s = math.cos(2.0943951023931953 * i), math.sin(2.0943951023931953 * i)
        rad = R + L * math.cos(th[i])
        jx, jy, jz = rad * c, rad * s, -L * math.sin(th[i])
        px, py, pz = e[0] + r * c - jx, e[1] + r * s - jy, e[2] - jz
        n = math.sqrt(px * px + py * py + pz * pz)
        st, ct = math.sin(th[i]), math.cos(th[i])
        out[i] = (-st * c * px - st * s * py - ct * pz) / n - lim[0]
        out[3 + i] = -pz / n - lim[1]
    if safe[0] > 0.5:
        out[6] = safe[2] - e[2]
        out[7] = e[2] - safe[1]
        out[8] = safe[3] * safe[3] - e[0] * e[0] - e[1] * e[1]
    else:
        out[6] = out[7] = out[8] = 1.0
    return out


@njit(cache=True)
def _obj_grad(th, geo, target):
    """(f, df/dθ) of f = 1e4 ||FK(θ) - target||² (central differences)."""
    e = _fk1(th, geo)
    g = np.zeros(3)
    if not np.isfinite(e[0]):
        return 1e3, g
    f = 1e4 * ((e[0] - target[0]) ** 2 + (e[1] - target[1]) ** 2 + (e[2] - target[2]) ** 2)
    h = 1e-7
    for k in range(3):
        tp = th.copy()
        tm = th.copy()
        tp[k] += h
        tm[k] -= h
        ep, em = _fk1(tp, geo), _fk1(tm, geo)
        fp = 1e4 * ((ep[0] - target[0]) ** 2 + (ep[1] - target[1]) ** 2 + (ep[2] - target[2]) ** 2)
        fm = 1e4 * ((em[0] - target[0]) ** 2 + (em[1] - target[1]) ** 2 + (em[2] - target[2]) ** 2)
        g[k] = (fp - fm) / (2 * h)
    return f, g


@njit(cache=True)
def _cons_jac(th, geo, lim, safe):
    Jc = np.empty((9, 3))
    h = 1e-7
    for k in range(3):
        tp = th.copy()
        tm = th.copy()
        tp[k] += h
        tm[k] -= h
        Jc[:, k] = (_cons1(tp, geo, lim, safe) - _cons1(tm, geo, lim, safe)) / (2 * h)
    return Jc



@njit(cache=True)
def _ik1(p, geo, lim4, safe, theta_out):
    """Scalar IK (same rules as inverse()); lim4 = [theta_min, theta_max, cos elbow, cos effector].
    Writes theta_out (3,) and returns True if feasible."""
    R, r, L, l = geo[0], geo[1], geo[2], geo[3]
    if not (np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])):
        return False
    if safe[0] > 0.5 and not (safe[1] <= p[2] <= safe[2] and p[0] * p[0] + p[1] * p[1] <= safe[3] * safe[3]):
        return False
    for i in range(3):
        c, s = math.cos(2.0943951023931953 * i), math.sin(2.0943951023931953 * i)
        Px = p[0] * c + p[1] * s + r
        Py = -p[0] * s + p[1] * c
        Pz = p[2]
        lp2 = l * l - Py * Py
        dx, dz = Px - R, Pz
        d2 = dx * dx + dz * dz
        if lp2 <= 0.0 or d2 <= 1e-24:
            return False
        d = math.sqrt(d2)
        a = (L * L - lp2 + d2) / (2.0 * d)
        h2 = L * L - a * a
        if h2 < 0.0:
            return False
        h = math.sqrt(h2)
        ux, uz = dx / d, dz / d
        best, best_c = np.nan, -2.0
        for sgn in (1.0, -1.0):
            jx = a * ux - sgn * h * uz
            jz = a * uz + sgn * h * ux
            th = math.atan2(-jz, jx)
            if th < lim4[0] or th > lim4[1]:
                continue
            st, ct = math.sin(th), math.cos(th)
            # rod from the elbow (R + L cos, 0, -L sin) to P, in the arm plane frame
            rx, ry, rz = Px - (R + L * ct), Py, Pz + L * st
            n = math.sqrt(rx * rx + ry * ry + rz * rz)
            if (-st * rx - ct * rz) / n < lim4[2] or -rz / n < lim4[3]:
                continue
            if ct > best_c:
                best, best_c = th, ct
        if not np.isfinite(best):
            return False
        theta_out[i] = best
    return True


@njit(cache=True)
def _last_feasible(a, b, geo, lim4, safe, iters):
    """Bisection for the last feasible point on the segment a (feasible) → b."""
    lo, hi = 0.0, 1.0
    tmp = np.empty(3)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if _ik1(a + mid * (b - a), geo, lim4, safe, tmp):
            lo = mid
        else:
            hi = mid
    return a + lo * (b - a)


@njit(cache=True)
def _grid_ok(ax, ay, az, geo, lim4, safe):
    out = np.zeros((len(ax), len(ay), len(az)), dtype=np.bool_)
    p = np.empty(3)
    tmp = np.empty(3)
    for i in range(len(ax)):
        for j in range(len(ay)):
            for k in range(len(az)):
                p[0], p[1], p[2] = ax[i], ay[j], az[k]
                out[i, j, k] = _ik1(p, geo, lim4, safe, tmp)
    return out


# ------------------------------------------------------------------ reprojection

class Reprojector:
    """Nearest feasible end effector position (thesis 5.6: infeasible or unsafe commands are
    reprojected onto the boundary of the feasible and safe workspace).

    min_θ ||FK(θ) - p_cmd||²  s.t. joint box, ball joint cones, safety zone — SLSQP from two seeds
    (the boundary point on the segment nominal → p_cmd, and the nearest point of a coarse
    precomputed cloud of workspace boundary points), the best solution is kept."""

    def __init__(self, params: DeltaParams = DeltaParams(), cloud_step_m: float = 0.005, n_seeds: int = 4):
        self.p = params
        self.step, self.n_seeds = cloud_step_m, int(n_seeds)
        self.nominal = nominal_position(params)
        if not reachable(self.nominal, params):
            raise ValueError("nominal_theta_rad gives an infeasible nominal end effector position")
        self.cloud, _ = workspace_grid(params, cloud_step_m, use_safe_zone=True, boundary_only=True)
        if len(self.cloud) == 0:
            raise ValueError("empty workspace with these limits")
        self._cloud_theta = inverse(self.cloud, params).theta
        lim = params.limits
        self._bounds = [(lim.theta_min_rad, lim.theta_max_rad)] * 3
        self._ce, self._cf = math.cos(lim.elbow_cone_rad), math.cos(lim.effector_cone_rad)
        g, sz = params.geometry, params.safe
        self._geo = np.array([g.R_m, g.r_m, g.L_m, g.l_m])
        self._lim = np.array([self._ce, self._cf])
        self._lim4 = np.array([lim.theta_min_rad, lim.theta_max_rad, self._ce, self._cf])
        self._safe = np.array([1.0 if sz.enabled else 0.0, sz.z_min_m, sz.z_max_m, sz.radius_max_m])
        self.project(self.nominal + np.array([0.0, 0.0, 1.0]))    # load/compile the kernels now

    def _constraints(self, th: np.ndarray) -> np.ndarray:
        return _cons1(np.asarray(th, dtype=float), self._geo, self._lim, self._safe)

    def boundary_on_segment(self, p_cmd: np.ndarray, iters: int = 40) -> np.ndarray:
        """Bisection on nominal → p_cmd for the last feasible point (not the nearest in general)."""
        return _last_feasible(self.nominal, np.asarray(p_cmd, dtype=float), self._geo, self._lim4, self._safe, iters)

    def feasible(self, p_AE) -> bool:
        """Scalar fast path of reachable() (same rules)."""
        return bool(_ik1(np.asarray(p_AE, dtype=float), self._geo, self._lim4, self._safe, np.empty(3)))

    def _solve(self, p_cmd, th0):
        geo, lim, safe = self._geo, self._lim, self._safe
        res = minimize(_obj_grad, np.asarray(th0, dtype=float), args=(geo, p_cmd), jac=True, method="SLSQP",
                       bounds=self._bounds,
                       constraints=[{"type": "ineq", "fun": _cons1, "jac": _cons_jac, "args": (geo, lim, safe)}],
                       options={"ftol": 1e-12, "maxiter": 100})
        th = np.clip(res.x, self.p.limits.theta_min_rad, self.p.limits.theta_max_rad)
        return _fk1(th, geo), th

    def project(self, p_cmd) -> tuple[np.ndarray, np.ndarray, bool]:
        """(p_AE feasible, θ, projected?).  A feasible command is returned unchanged; a NaN/Inf one
        is replaced by the nominal position."""
        p_cmd = np.asarray(p_cmd, dtype=float).reshape(3)
        if not np.all(np.isfinite(p_cmd)):
            return self.nominal.copy(), inverse(self.nominal, self.p).theta, True
        th = np.empty(3)
        if _ik1(p_cmd, self._geo, self._lim4, self._safe, th):
            return p_cmd.copy(), th, False
        best = None
        # seeds: the boundary point on the segment from the nominal position, and the nearest points
        # of the precomputed boundary cloud (the distance has several local minima in θ-space)
        th = np.full(3, np.nan)
        if not _ik1(self.boundary_on_segment(p_cmd), self._geo, self._lim4, self._safe, th):
            th[:] = np.nan
        seeds = [th]
        d2 = np.sum((self.cloud - p_cmd) ** 2, axis=1)
        k = min(self.n_seeds, len(d2))
        seeds.extend(self._cloud_theta[np.argpartition(d2, k - 1)[:k]])
        for th0 in seeds:
            if not np.all(np.isfinite(th0)):
                continue
            e, th = self._solve(p_cmd, th0)
            if not np.all(np.isfinite(e)):
                continue
            e0 = _fk1(th0, self._geo)
            if np.min(self._constraints(th)) < -1e-6:       # optimiser failed: keep the seed
                e = e0
            elif not self.feasible(e):
                # a hair outside (solver tolerance): last feasible point on the segment seed → solution
                e = _last_feasible(e0, e, self._geo, self._lim4, self._safe, 30)
            th = np.empty(3)
            if not _ik1(e, self._geo, self._lim4, self._safe, th):
                continue
            dist = float(np.linalg.norm(e - p_cmd))
            if best is None or dist < best[0]:
                best = (dist, e, th)
        if best is None:
            return self.nominal.copy(), inverse(self.nominal, self.p).theta, True
        return best[1], best[2], True


# ------------------------------------------------------------------ servo commands

def joint_to_units(theta, servo: ServoParams = ServoParams()) -> np.ndarray:
    """Joint angles (3,) -> AX-18A goal positions (int, clipped to 0..units_max)."""
    th = np.asarray(theta, dtype=float)
    u = servo.center_units + np.asarray(servo.direction) * (th - np.asarray(servo.offset_rad)) / servo.rad_per_unit
    return np.clip(np.rint(u), 0, servo.units_max).astype(int)


def units_to_joint(units, servo: ServoParams = ServoParams()) -> np.ndarray:
    """AX-18A present positions (encoder) -> joint angles (3,)."""
    u = np.asarray(units, dtype=float)
    return np.asarray(servo.offset_rad) + np.asarray(servo.direction) * (u - servo.center_units) * servo.rad_per_unit


def speed_units(speed_radps: float, servo: ServoParams = ServoParams()) -> int:
    """Moving-speed register value (1..1023) for a joint speed (0 would mean 'no limit')."""
    rpm = abs(speed_radps) * 60.0 / (2 * math.pi)
    return int(np.clip(math.ceil(rpm / servo.rpm_per_speed_unit), 1, 1023))


def rate_limit(theta_prev, theta_cmd, dt_s: float, max_speed_radps: float) -> np.ndarray:
    """Move from theta_prev towards theta_cmd by at most max_speed·dt per joint."""
    prev = np.asarray(theta_prev, dtype=float)
    step = np.clip(np.asarray(theta_cmd, dtype=float) - prev, -max_speed_radps * dt_s, max_speed_radps * dt_s)
    return prev + step


@dataclass
class ServoCommand:
    units: np.ndarray        # (3,) goal positions
    speed_units: int         # moving-speed register
    theta: np.ndarray        # (3,) joint angles sent (after the rate limit)
    p_AE: np.ndarray         # (3,) end effector position actually commanded (after reprojection)
    projected: bool


class DeltaArm:
    """End effector command -> servo command: reprojection, IK, speed limit, servo units."""

    def __init__(self, params: DeltaParams = DeltaParams()):
        self.p = params
        self.reproj = Reprojector(params)
        self.theta = inverse(self.reproj.nominal, params).theta.copy()

    def command(self, p_AE, dt_s: float) -> ServoCommand:
        p_ok, th, projected = self.reproj.project(p_AE)
        s = self.p.servo
        th = rate_limit(self.theta, th, max(float(dt_s), 0.0), s.max_speed_radps)
        self.theta = th
        return ServoCommand(units=joint_to_units(th, s), speed_units=speed_units(s.max_speed_radps, s),
                            theta=th.copy(), p_AE=p_ok, projected=projected)


__all__ = ["ArmGeometry", "JointLimits", "SafeZone", "ServoParams", "DeltaParams", "forward", "inverse",
           "IkResult", "reachable", "in_safe_zone", "nominal_position", "workspace_grid", "workspace_volume",
           "Reprojector", "joint_to_units", "units_to_joint", "speed_units", "rate_limit", "ServoCommand",
           "DeltaArm", "sphere_centres", "elbows", "C_Z"]
