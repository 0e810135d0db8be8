"""Downward camera simulation for the moving-platform landing (thesis 3.6, MBZIRC 2017).

* :class:`FisheyeCamera` — equidistant (Kannala-Brandt) fisheye, 752 x 480 (the FLIR Chameleon 3
  class camera of 3.6.1; intrinsics are assumptions).  Optical frame C: x right, y down, z along
  the optical axis.  ``project`` is also the measurement model ``u_D`` of eq 3.24.
* :class:`Pattern` — the 1.5 m x 1.5 m landing pattern carrying four ``DICT_APRILTAG_36h11`` tags
  (generated with ``cv2.aruco``); keypoints are the tags' outer corners, known in the target frame
  T (x forward, y left, z up, origin at the pattern centre, pattern in the plane z_T = 0).
* :func:`target_state` — the ground vehicle on a figure-eight (cross point at the world origin),
  speed 1.3-5.7 m/s with seeded speed and steering changes; a pure function of (t, seed).
* :class:`Renderer` — renders a frame from a camera pose T_WC: pattern and a textured ground
  plane through the fisheye (per-pixel rays precomputed, plane mapping by homographies),
  mip-mapped textures, motion blur along the pattern's image motion, exposure (gain/offset)
  changes, Gaussian noise.  Deterministic for (t, seed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from safemav.common import quat
from safemav.common.params import param, section

# camera optical frame C relative to the body B (FLU), camera looking straight down:
# x_C = -y_B, y_C = -x_B, z_C = -z_B  (image up = body forward)
C_BC_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


# ---------------------------------------------------------------------------------- camera
@dataclass(frozen=True)
class CameraParams:
    width: int = param(752, lo=16, hi=8192, unit="px", doc="image width (thesis hardware class)")
    height: int = param(480, lo=16, hi=8192, unit="px", doc="image height")
    fx: float = param(220.0, gt=0, unit="px", assumed=True,
                      doc="equidistant focal length x (220 px: +-98 deg horizontal, +-62 deg vertical)")
    fy: float = param(220.0, gt=0, unit="px", assumed=True, doc="equidistant focal length y")
    cx: float = param(375.5, unit="px", assumed=True, doc="principal point x")
    cy: float = param(239.5, unit="px", assumed=True, doc="principal point y")
    k: list[float] = param([-0.02, 0.003, 0.0, 0.0], length=4, lo=-1.0, hi=1.0, assumed=True,
                           doc="Kannala-Brandt theta_d = theta (1 + k1 th^2 + k2 th^4 + k3 th^6 + k4 th^8)")
    rate_hz: float = param(20.0, gt=0, hi=1000, unit="Hz", doc="downward camera rate (DESIGN: 20 Hz)")
    r_BC: list[float] = param([0.0, 0.0, -0.08], length=3, lo=-2, hi=2, unit="m", assumed=True,
                              doc="camera position in the body frame (below the lower plate)")


class FisheyeCamera:
    """Equidistant fisheye projection u_D and its inverse on the pixel grid."""

    def __init__(self, p: CameraParams | None = None):
        self.p = p = p or CameraParams()
        self.k = np.asarray(p.k, dtype=float)
        self.K = np.array([[p.fx, 0, p.cx], [0, p.fy, p.cy], [0, 0, 1.0]])
        self._grid_m: np.ndarray | None = None
        self._grid_valid: np.ndarray | None = None

    # theta -> theta_d
    def _distort(self, th):
        t2 = th * th
        k1, k2, k3, k4 = self.k
        return th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def project(self, p_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of points p_C (N, 3) in the optical frame; ok (N,) = in front and in image."""
        p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
        x, y, z = p_C[:, 0], p_C[:, 1], p_C[:, 2]
        r = np.hypot(x, y)
        th = np.arctan2(r, z)
        thd = self._distort(th)
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0 / np.maximum(z, 1e-12))
        u = np.stack([self.p.fx * s * x + self.p.cx, self.p.fy * s * y + self.p.cy], axis=1)
        ok = (z > 1e-3) & (th < math.radians(88.0)) & (u[:, 0] >= 0) & (u[:, 0] <= self.p.width - 1) \
            & (u[:, 1] >= 0) & (u[:, 1] <= self.p.height - 1)
        return u, ok

    def project_jacobian(self, p_C: np.ndarray) -> np.ndarray:
        """d u / d p_C, (N, 2, 3), analytic."""
        p_C = np.atleast_2d(np.asarray(p_C, dtype=float))
        x, y, z = p_C[:, 0], p_C[:, 1], p_C[:, 2]
        r = np.maximum(np.hypot(x, y), 1e-9)
        rho2 = r * r + z * z
        th = np.arctan2(r, z)
        t2 = th * th
        k1, k2, k3, k4 = self.k
        thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        dthd = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        s = thd / r
        # d theta / d(x, y, z)
        dth = np.stack([x / r * z / rho2, y / r * z / rho2, -r / rho2], axis=1)
        # d s / d(x, y, z) = (theta_d' dtheta) / r - theta_d / r^2 * dr
        ds = dthd[:, None] * dth / r[:, None]
        ds[:, 0] -= thd * x / r ** 3
        ds[:, 1] -= thd * y / r ** 3
        J = np.empty((len(p_C), 2, 3))
        J[:, 0, :] = self.p.fx * x[:, None] * ds
        J[:, 1, :] = self.p.fy * y[:, None] * ds
        J[:, 0, 0] += self.p.fx * s
        J[:, 1, 1] += self.p.fy * s
        return J

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates (N, 2) (x/z, y/z) of pixels (N, 2)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        mx = (uv[:, 0] - self.p.cx) / self.p.fx
        my = (uv[:, 1] - self.p.cy) / self.p.fy
        thd = np.hypot(mx, my)
        th = thd.copy()
        for _ in range(12):  # Newton on theta_d(theta) = thd
            t2 = th * th
            k1, k2, k3, k4 = self.k
            f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - thd
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            th = th - f / df
        th = np.clip(th, 0.0, math.radians(89.0))
        s = np.where(thd > 1e-12, np.tan(th) / np.maximum(thd, 1e-12), 1.0)
        return np.stack([mx * s, my * s], axis=1)

    def grid_valid(self) -> np.ndarray:
        """(H, W) bool: the pixel's ray is less than 88 deg off the optical axis (else: MAV body/sky)."""
        self.grid()
        return self._grid_valid

    def grid(self) -> np.ndarray:
        """Normalised coordinates of every pixel centre, (H*W, 1, 2) float32 (cached)."""
        if self._grid_m is None:
            W, H = self.p.width, self.p.height
            u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
            uv = np.stack([u.ravel(), v.ravel()], axis=1)
            m = self.unproject(uv)
            thd = np.hypot((uv[:, 0] - self.p.cx) / self.p.fx, (uv[:, 1] - self.p.cy) / self.p.fy)
            self._grid_valid = (self._distort(np.full(1, math.radians(88.0)))[0] > thd).reshape(H, W)
            self._grid_m = np.ascontiguousarray(m.reshape(-1, 1, 2).astype(np.float32))
        return self._grid_m


def camera_pose(r_WB, q_WB, cam: CameraParams | None = None) -> np.ndarray:
    """T_WC (4x4) of the downward camera for a body pose (r_WB [m], q_WB [x,y,z,w])."""
    cam = cam or CameraParams()
    C_WB = quat.to_matrix(quat.normalize(q_WB))
    T = np.eye(4)
    T[:3, :3] = C_WB @ C_BC_DOWN
    T[:3, 3] = np.asarray(r_WB, dtype=float) + C_WB @ np.asarray(cam.r_BC)
    return T


# ---------------------------------------------------------------------------------- pattern
@dataclass(frozen=True)
class PatternParams:
    size_m: float = param(1.5, gt=0.1, hi=10, unit="m", doc="landing pattern side (MBZIRC: 1.5 m)")
    tag_size_m: float = param(0.6, gt=0.01, hi=5, unit="m", assumed=True,
                              doc="side of each of the 2x2 AprilTags (outer black border)")
    tag_ids: list[int] = param([0, 1, 2, 3], length=4, lo=0, hi=586, assumed=True,
                               doc="DICT_APRILTAG_36h11 ids: top-left, top-right, bottom-left, bottom-right")
    texel_m: float = param(0.002, gt=1e-4, hi=0.05, unit="m", assumed=True, doc="texture resolution")


class Pattern:
    """Texture and keypoints (tag corners) of the landing pattern, in the target frame T."""

    def __init__(self, p: PatternParams | None = None):
        self.p = p = p or PatternParams()
        L, s = p.size_m, p.tag_size_m
        gap = (L - 2 * s) / 3.0
        if gap <= 0:
            raise ValueError("tags do not fit on the pattern")
        self.dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        n = max(64, int(round(L / p.texel_m / 32.0)) * 32)   # halves exactly for the mip levels
        self.texel = L / n
        tex = np.full((n, n), 235, np.uint8)
        ts = int(round(s / self.texel))
        corners = {}
        # tag centres in T: x right on the texture (= +x_T), y up on the texture (= +y_T)
        c = gap / 2 + s / 2
        centres = [(-c, c), (c, c), (-c, -c), (c, -c)]
        for tid, (X, Y) in zip(p.tag_ids, centres):
            img = cv2.aruco.generateImageMarker(self.dictionary, int(tid), ts, borderBits=1)
            c0 = int(round((X - s / 2 + L / 2) / self.texel))
            r0 = int(round((L / 2 - (Y + s / 2)) / self.texel))
            tex[r0:r0 + ts, c0:c0 + ts] = np.where(img > 127, 235, 20).astype(np.uint8)
            # aruco corner order: marker-image top-left, top-right, bottom-right, bottom-left
            x0, x1 = -L / 2 + c0 * self.texel, -L / 2 + (c0 + ts) * self.texel
            y0, y1 = L / 2 - r0 * self.texel, L / 2 - (r0 + ts) * self.texel
            corners[int(tid)] = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
        self.texture = tex
        self.tag_corners_T = corners                      # id -> (4, 3)
        self.keypoints_T = np.concatenate([corners[int(t)] for t in p.tag_ids])   # (16, 3)
        self.levels = [tex]
        while self.levels[-1].shape[0] > 64:
            l0 = self.levels[-1]   # 2x2 box average: level-l texel j is centred on level-0 texels 2^l j + (2^l - 1)/2
            self.levels.append(cv2.resize(l0, (l0.shape[1] // 2, l0.shape[0] // 2), interpolation=cv2.INTER_AREA))

    def keypoint_index(self, tag_id: int, corner: int) -> int:
        return list(self.p.tag_ids).index(int(tag_id)) * 4 + corner

    def texel_of(self, X, Y):
        """Texture pixel coordinates (col, row) of pattern coordinates (m)."""
        L = self.p.size_m
        return (X + L / 2) / self.texel - 0.5, (L / 2 - Y) / self.texel - 0.5


# ---------------------------------------------------------------------------------- vehicle
@dataclass(frozen=True)
class VehicleParams:
    lobe_m: float = param(45.0, gt=1, hi=500, unit="m", assumed=True,
                          doc="figure-eight (lemniscate of Gerono) half length a: 2a x a, tightest"
                              " curve radius 0.21 a (9.4 m; 3.5 m/s^2 at 5.7 m/s), inside the MBZIRC arena")
    speed_mps: float = param(3.5, lo=0.0, hi=10.0, unit="m/s", doc="mean speed (Table 3.1: 1.3-5.7)")
    speed_var_mps: float = param(0.4, lo=0.0, hi=5.0, unit="m/s", assumed=True,
                                 doc="amplitude of the seeded speed changes")
    weave_m: float = param(0.5, lo=0.0, hi=5.0, unit="m", assumed=True,
                           doc="amplitude of seeded lateral steering changes")
    height_m: float = param(1.0, lo=0.0, hi=5.0, unit="m", assumed=True, doc="platform height")
    tilt_rad: float = param(0.015, lo=0.0, hi=0.3, unit="rad", assumed=True,
                            doc="roll/pitch oscillation amplitude of the platform")
    s0_m: float = param(-25.0, unit="m", assumed=True,
                        doc="arc length at t = 0 (0 = the cross point; negative: approaching it)")


class _Path:
    def __init__(self, a: float):
        phi = np.linspace(0, 2 * np.pi, 20001)
        xy = np.stack([a * np.sin(phi), a * np.sin(phi) * np.cos(phi)], axis=1)
        ds = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(ds)])
        self.length = float(self.s[-1])
        self.phi = phi
        self.a = a

    def xy(self, s):
        s = np.mod(s, self.length)
        ph = np.interp(s, self.s, self.phi)
        return np.array([self.a * np.sin(ph), self.a * np.sin(ph) * np.cos(ph)])


_PATHS: dict = {}


_TERMS: dict = {}


def _speed_terms(seed: int, vp: VehicleParams):
    key = (seed, vp.speed_var_mps)
    if key not in _TERMS:
        _TERMS[key] = _speed_terms_uncached(seed, vp)
    return _TERMS[key]


def _speed_terms_uncached(seed: int, vp: VehicleParams):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.15, 0.6, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    amp = vp.speed_var_mps * np.array([0.6, 0.3, 0.1])
    ww = rng.uniform(0.3, 0.8, 2)
    wph = rng.uniform(0, 2 * np.pi, 2)
    return w, ph, amp, ww, wph


def _arc(t, seed, vp):
    w, ph, amp, _, _ = _speed_terms(seed, vp)
    # s(t) = s0 + v t + sum a/w (cos ph - cos(w t + ph))   (v(t) = v + sum a sin(w t + ph))
    s = vp.s0_m + vp.speed_mps * t + float(np.sum(amp / w * (np.cos(ph) - np.cos(w * t + ph))))
    return s


def _pos(t, seed, vp):
    if vp.lobe_m not in _PATHS:
        _PATHS[vp.lobe_m] = _Path(vp.lobe_m)
    path = _PATHS[vp.lobe_m]
    s = _arc(t, seed, vp)
    p0, p1 = path.xy(s - 0.05), path.xy(s + 0.05)
    tang = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
    nrm = np.array([-tang[1], tang[0]])
    _, _, _, ww, wph = _speed_terms(seed, vp)
    d = vp.weave_m * (0.7 * np.sin(ww[0] * t + wph[0]) + 0.3 * np.sin(ww[1] * t + wph[1]))
    xy = path.xy(s) + d * nrm
    return np.array([xy[0], xy[1], vp.height_m])


def target_state(t: float, seed: int = 0, vp: VehicleParams | None = None) -> dict:
    """True target state at t [s]: r_WT, v_WT [m, m/s], q_WT [x,y,z,w], yaw, yaw_rate [rad/s]."""
    vp = vp or VehicleParams()
    h = 1e-3
    rm, r0, rp = _pos(t - h, seed, vp), _pos(t, seed, vp), _pos(t + h, seed, vp)
    v = (rp - rm) / (2 * h)
    v[2] = 0.0
    yaw = math.atan2(v[1], v[0]) if np.linalg.norm(v[:2]) > 1e-6 else 0.0
    vm = (r0 - _pos(t - 2 * h, seed, vp)) / h
    vp2 = (_pos(t + 2 * h, seed, vp) - r0) / h
    yaw_rate = quat.wrap_pi(math.atan2(vp2[1], vp2[0]) - math.atan2(vm[1], vm[0])) / (3 * h)
    roll = vp.tilt_rad * math.sin(2.3 * t + seed)
    pitch = vp.tilt_rad * math.sin(1.7 * t + 2 * seed)
    q = quat.from_euler(roll, pitch, yaw)
    return {"r_WT": r0, "v_WT": v, "q_WT": q, "yaw": yaw, "yaw_rate": yaw_rate}


def _T(C, r):
    T = np.eye(4)
    T[:3, :3] = C
    T[:3, 3] = r
    return T


# ---------------------------------------------------------------------------------- renderer
@dataclass(frozen=True)
class RenderParams:
    camera: CameraParams = section(CameraParams)
    pattern: PatternParams = section(PatternParams)
    vehicle: VehicleParams = section(VehicleParams)
    exposure_s: float = param(0.006, lo=0.0, hi=0.1, unit="s", assumed=True, doc="motion-blur exposure")
    noise_sigma: float = param(3.0, lo=0.0, hi=50.0, unit="DN", assumed=True, doc="pixel noise std")
    gain_var: float = param(0.25, lo=0.0, hi=0.9, assumed=True, doc="relative exposure gain swing")
    offset_var: float = param(15.0, lo=0.0, hi=100.0, unit="DN", assumed=True, doc="brightness offset swing")
    ground_texel_m: float = param(0.02, gt=1e-3, hi=1.0, unit="m", assumed=True, doc="ground texture res")


class Renderer:
    """Renders the moving pattern for a camera pose.  ``render(t, T_WC) -> uint8 (H, W)``."""

    def __init__(self, p: RenderParams | None = None, seed: int = 0):
        self.p = p = p or RenderParams()
        self.seed = int(seed)
        self.cam = FisheyeCamera(p.camera)
        self.pattern = Pattern(p.pattern)
        W, H = p.camera.width, p.camera.height
        self.m = self.cam.grid()
        self.m2 = self.m.reshape(H, W, 2)
        self._outside = ~self.cam.grid_valid()
        # quarter-resolution grid for the (smooth) ground
        self.Wg, self.Hg = W // 4, H // 4
        self.mg = np.ascontiguousarray(self.m2[1::4, 1::4][:self.Hg, :self.Wg].reshape(-1, 1, 2))
        rng = np.random.default_rng(1000 + self.seed)
        g = rng.normal(0, 1, (256, 256)).astype(np.float32)
        g = cv2.GaussianBlur(g, (0, 0), 3) * 25 + cv2.GaussianBlur(g, (0, 0), 0.8) * 10
        self.ground = [np.clip(110 + g, 30, 200).astype(np.uint8)]
        for _ in range(4):
            self.ground.append(cv2.pyrDown(self.ground[-1]))
        # a bank of noise, a seeded window of it per frame (cv2.randn per frame costs ~3 ms)
        cv2.setRNGSeed(2000 + self.seed)
        self._noise = np.empty((2 * H, 2 * W), np.int16)
        cv2.randn(self._noise, 0.0, p.noise_sigma)

    def target(self, t: float) -> dict:
        return target_state(t, self.seed, self.p.vehicle)

    @staticmethod
    def _homography(T_WC, T_WP, A):
        """normalised camera coords -> texture pixel coords for the plane z_P = 0 of frame P."""
        T_CP = np.linalg.inv(T_WC) @ T_WP
        G = np.column_stack([T_CP[:3, 0], T_CP[:3, 1], T_CP[:3, 3]])
        return A @ np.linalg.inv(G), T_CP

    def _pattern_roi(self, T_CT, L):
        """Pixel bounding box (x0, y0, x1, y1) of the pattern, or None if not visible."""
        e = np.linspace(-L / 2, L / 2, 9)
        o = np.full_like(e, L / 2)
        P = np.concatenate([np.stack([e, o], 1), np.stack([e, -o], 1), np.stack([o, e], 1), np.stack([-o, e], 1)])
        p_C = P @ T_CT[:3, :2].T + T_CT[:3, 3]
        if np.all(p_C[:, 2] <= 0.05):
            return None
        p_C = p_C[p_C[:, 2] > 0.05]
        u, _ = self.cam.project(p_C)
        W, H = self.p.camera.width, self.p.camera.height
        x0, y0 = np.floor(u.min(0)).astype(int) - 3
        x1, y1 = np.ceil(u.max(0)).astype(int) + 4
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    def render(self, t: float, T_WC: np.ndarray, truth: dict | None = None) -> np.ndarray:
        p = self.p
        W, H = p.camera.width, p.camera.height
        tr = truth or self.target(t)
        T_WT = _T(quat.to_matrix(tr["q_WT"]), tr["r_WT"])
        pat = self.pattern
        L = pat.p.size_m
        # pattern: texture pixel = A [X, Y, 1]
        dist = float(np.linalg.norm(T_WC[:3, 3] - tr["r_WT"]))
        footprint = dist / p.camera.fx
        lvl = int(np.clip(np.floor(np.log2(max(footprint / pat.texel / 1.2, 1.0))), 0, len(pat.levels) - 1))
        sc = 1.0 / (pat.texel * 2 ** lvl)
        A = np.array([[sc, 0, L / 2 * sc - 0.5], [0, -sc, L / 2 * sc - 0.5], [0, 0, 1]])
        Hp, T_CT = self._homography(T_WC, T_WT, A)
        behind = T_CT[2, 3] <= 0  # camera below the pattern plane
        tex = pat.levels[lvl]
        img = np.zeros((H, W), np.uint8)
        roi = None if behind else self._pattern_roi(T_CT, L)
        if roi is not None:
            x0, y0, x1, y1 = roi
            sub = np.ascontiguousarray(self.m2[y0:y1, x0:x1]).reshape(-1, 1, 2)
            mp = cv2.perspectiveTransform(sub, Hp).reshape(y1 - y0, x1 - x0, 2)
            img[y0:y1, x0:x1] = cv2.remap(tex, mp, None, cv2.INTER_LINEAR,
                                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # ground plane z_W = 0
        gfoot = float(T_WC[2, 3]) / p.camera.fx * 2
        gl = int(np.clip(np.floor(np.log2(max(gfoot / p.ground_texel_m, 1.0))), 0, len(self.ground) - 1))
        gs = 1.0 / (p.ground_texel_m * 2 ** gl)
        Ag = np.array([[gs, 0, 0], [0, gs, 0], [0, 0, 1]])
        Hg, _ = self._homography(T_WC, np.eye(4), Ag)
        mgp = cv2.perspectiveTransform(self.mg, Hg).reshape(self.Hg, self.Wg, 2)
        gimg = cv2.remap(self.ground[gl], mgp, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        gimg = cv2.resize(gimg, (W, H), interpolation=cv2.INTER_LINEAR)
        # rays that point up (sky) cannot hit the planes: check the ray z in W
        d_W = (T_WC[:3, :3] @ np.array([[0, 0, 1.0]]).T).ravel()
        if d_W[2] > -0.35:  # strongly tilted camera: mask per pixel
            m = self.m.reshape(-1, 2)
            up = (T_WC[2, 0] * m[:, 0] + T_WC[2, 1] * m[:, 1] + T_WC[2, 2]).reshape(H, W) >= 0
            img[up] = 0
            gimg[up] = 200
        mask = img == 0
        img[mask] = gimg[mask]
        img[self._outside] = 35   # beyond 88 deg: the MAV's own frame / sky
        # motion blur along the image motion of the pattern centre during the exposure
        if p.exposure_s > 0:
            tr2 = self.target(t + p.exposure_s)
            pc0 = (np.linalg.inv(T_WC) @ np.append(tr["r_WT"], 1))[:3]
            pc1 = (np.linalg.inv(T_WC) @ np.append(tr2["r_WT"], 1))[:3]
            (u0, u1), _ = self.cam.project(np.stack([pc0, pc1]))
            d = u1 - u0
            n = float(np.linalg.norm(d))
            if n >= 1.0:
                ks = int(2 * math.ceil(n / 2) + 1)
                k = np.zeros((ks, ks), np.float32)
                c = ks // 2
                cv2.line(k, (int(round(c - d[0] / 2)), int(round(c - d[1] / 2))),
                         (int(round(c + d[0] / 2)), int(round(c + d[1] / 2))), 1.0, 1, cv2.LINE_AA)
                k /= k.sum()
                img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
        # exposure changes and noise (deterministic in t, seed)
        rng = np.random.default_rng([self.seed, int(round(t * 1e4)) & 0x7FFFFFFF])
        w = rng.uniform(0.9, 1.1)
        gain = 1.0 + p.gain_var * math.sin(0.7 * t + self.seed) * w
        off = p.offset_var * math.sin(0.31 * t + 2.0 * self.seed)
        if p.noise_sigma > 0:
            oy, ox = int(rng.integers(0, H)), int(rng.integers(0, W))
            out = cv2.addWeighted(img, gain, img, 0.0, off, dtype=cv2.CV_16S)
            out = cv2.add(out, self._noise[oy:oy + H, ox:ox + W], dtype=cv2.CV_16S)
            return np.clip(out, 0, 255).astype(np.uint8)
        return cv2.convertScaleAbs(img, alpha=gain, beta=off)
