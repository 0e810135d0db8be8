"""Moving-target detection, image-space keypoint tracking and the target EKF (thesis 3.6.2).

State (eq 3.20): x_T = [r_WT, q_WT, v_WT]; constant velocity, constant orientation (eq 3.21-3.23)
driven by white noise w_rot (world frame, left perturbation, eq 3.22) and w_vel.  Error state
[δr (3), δα (3), δv (3)] with q_WT = Exp(δα) ⊗ q̄_WT (eq 3.25).  Measurements: pixel locations of
the pattern keypoints (tag corners), h_t(x_T) = u_D(T_WD⁻¹ T_WT r_t) (eq 3.24), σ = 5 px, each
keypoint gated by a χ² test (threshold 9).

Acquisition ('search' mode): ``cv2.aruco`` detection of the pattern's AprilTags → corner keypoints
with known pattern coordinates → planar PnP (IPPE, the solution with the pattern normal closest to
world up) initialises the filter (velocity 0, wide prior).  Tracking ('track' mode): for every
keypoint predicted inside the image, a 20 x 20 template is warped from the pattern texture with the
local affine map of the predicted pose (mip level matched to the image scale), binarised, and
searched brute force (masked square difference where the patch overhangs the pattern) in the
binarised 60 x 60 neighbourhood of the prediction; too-high differences and χ²-failing residuals
are discarded.  The tags are detected again every ``redetect_every`` frames, or when fewer than
``redetect_below`` keypoints were matched: if most detected corners fail the χ² gate (lost lock, or
the four look-alike tags aliased onto each other) the pose is re-initialised by PnP; otherwise the
detected corners only fill in keypoints the patches missed.  No update for ``lost_timeout_s`` →
'search' (estimate invalid).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from safemav.common import quat
from safemav.common.params import param, section

from .render import CameraParams, FisheyeCamera, Pattern, PatternParams


@dataclass(frozen=True)
class EkfParams:
    sigma_rot: list[float] = param([0.02, 0.02, 0.2], length=3, gt=0, hi=10, unit="rad/sqrt(s)",
                                   doc="orientation random walk w_rot (thesis 3.6.2)")
    sigma_vel: list[float] = param([1.0, 1.0, 0.1], length=3, gt=0, hi=100, unit="m/s/sqrt(s)", assumed=True,
                                   doc="velocity random walk w_vel; thesis 3.6.2: 0.1 on all axes (a target"
                                       " pulled by a rope), raised in x/y for the figure-eight's turns"
                                       " (v^2/R up to 1.6 m/s^2): with 0.1 the velocity lags by 0.4 m/s"
                                       " and the tracker loses the pattern at 5.7 m/s")
    sigma_px: float = param(5.0, gt=0, hi=100, unit="px", doc="keypoint measurement std (thesis: 5 px)")
    chi2_gate: float = param(9.0, gt=0, hi=1000, doc="per-keypoint chi-square threshold (thesis: 9)")
    init_sigma_pos: float = param(0.3, gt=0, hi=100, unit="m", assumed=True, doc="initial position std")
    init_sigma_rot: float = param(0.2, gt=0, hi=4, unit="rad", assumed=True, doc="initial orientation std")
    init_sigma_vel: list[float] = param([4.0, 4.0, 0.5], length=3, gt=0, hi=100, unit="m/s", assumed=True,
                                        doc="initial velocity std (Table 3.1 speeds up to 5.7 m/s; level ground)")


@dataclass(frozen=True)
class TrackerParams:
    camera: CameraParams = section(CameraParams)
    pattern: PatternParams = section(PatternParams)
    ekf: EkfParams = section(EkfParams)
    patch_px: int = param(20, lo=6, hi=64, unit="px", doc="template patch side (thesis: 20)")
    search_px: int = param(60, lo=10, hi=200, unit="px", doc="binarised search neighbourhood (thesis: 60)")
    max_sqdiff: float = param(0.2, gt=0, hi=1, assumed=True,
                              doc="reject a match whose mean binary square difference exceeds this")
    min_keypoints: int = param(4, lo=3, hi=64, assumed=True, doc="fewest accepted keypoints for an update")
    redetect_below: int = param(8, lo=0, hi=64, assumed=True,
                                doc="fewer tracked keypoints than this: detect the tags again")
    redetect_every: int = param(10, lo=1, hi=10000, assumed=True,
                                doc="detect the tags at least every this many frames while tracking"
                                    " (checks the lock: the pattern's four tags look alike locally)")
    keep_velocity_s: float = param(0.25, lo=0, hi=10, unit="s", assumed=True,
                                   doc="a re-initialisation keeps the velocity if the last update is this recent")
    lost_timeout_s: float = param(1.0, gt=0, hi=60, unit="s", assumed=True,
                                  doc="no update for this long: back to search, estimate invalid")
    max_predict_s: float = param(0.5, gt=0, hi=10, unit="s", assumed=True,
                                 doc="a frame gap larger than this is predicted in one step but counted")
    yaw_rate_tau_s: float = param(0.3, gt=0, hi=10, unit="s", assumed=True,
                                  doc="low-pass time constant of the reported yaw rate")
    pose_max_age_s: float = param(0.02, gt=0, hi=1, unit="s", assumed=True,
                                  doc="node: the MAV pose for an image must be within this of its stamp")
    aruco_thresh_win: list[int] = param([5, 15], length=2, lo=3, hi=99, unit="px", assumed=True,
                                        doc="adaptive threshold window min/max of the tag detector")

    def validate(self):
        if self.search_px <= self.patch_px:
            raise ValueError("search_px must be larger than patch_px")


@dataclass
class TargetEstimate:
    """Target state at time t (W ENU; q_WT Hamilton [x,y,z,w]; P over [δr, δα, δv], 9 x 9)."""
    valid: bool
    t: float
    r_WT: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_WT: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_WT: np.ndarray = field(default_factory=lambda: quat.IDENTITY.copy())
    yaw: float = 0.0
    yaw_rate: float = 0.0
    P: np.ndarray = field(default_factory=lambda: np.eye(9))
    n_keypoints: int = 0
    mode: str = "search"
    time_since_detection_s: float = math.inf
    t_last_detection: float = -math.inf

    def P_r_v_theta(self) -> np.ndarray:
        """P reordered to [δr, δv, δα] (safemav_interfaces/TargetState covariance order, dim 9)."""
        i = np.r_[0:3, 6:9, 3:6]
        return self.P[np.ix_(i, i)]


def _pose(T_WC=None, r_WC=None, q_WC=None):
    if T_WC is None:
        T_WC = np.eye(4)
        T_WC[:3, :3] = quat.to_matrix(quat.normalize(np.asarray(q_WC, dtype=float)))
        T_WC[:3, 3] = np.asarray(r_WC, dtype=float)
    T_WC = np.asarray(T_WC, dtype=float)
    if T_WC.shape != (4, 4) or not np.all(np.isfinite(T_WC)):
        raise ValueError("T_WC must be a finite 4x4 matrix")
    C = T_WC[:3, :3]
    if np.abs(C.T @ C - np.eye(3)).max() > 1e-3 or np.linalg.det(C) < 0:
        raise ValueError("T_WC rotation is not orthonormal")
    return T_WC


class TargetEKF:
    """The target EKF of eq 3.20-3.25 (pure numpy)."""

    def __init__(self, p: EkfParams, cam: FisheyeCamera):
        self.p, self.cam = p, cam
        self.r = np.zeros(3)
        self.q = quat.IDENTITY.copy()
        self.v = np.zeros(3)
        self.P = np.eye(9)
        self.t = -math.inf
        self.initialised = False

    def reset(self, t, r_WT, q_WT, v_WT=None):
        p = self.p
        self.t = float(t)
        self.r = np.asarray(r_WT, float).copy()
        self.q = quat.normalize(q_WT)
        self.v = np.zeros(3) if v_WT is None else np.asarray(v_WT, float).copy()
        self.P = np.diag([p.init_sigma_pos ** 2] * 3 + [p.init_sigma_rot ** 2] * 3 + list(np.square(p.init_sigma_vel)))
        self.initialised = True

    @staticmethod
    def propagate(r, q, v, P, dt, p: EkfParams):
        """Prediction (eq 3.21-3.23) over dt >= 0: returns r, q, v, P."""
        if dt <= 0:
            return r, q, v, P
        F = np.eye(9)
        F[0:3, 6:9] = dt * np.eye(3)
        sv2 = np.square(p.sigma_vel)
        Q = np.zeros((9, 9))
        Q[0:3, 0:3] = np.diag(sv2 * dt ** 3 / 3)
        Q[0:3, 6:9] = Q[6:9, 0:3] = np.diag(sv2 * dt ** 2 / 2)
        Q[6:9, 6:9] = np.diag(sv2 * dt)
        Q[3:6, 3:6] = np.diag(np.square(p.sigma_rot) * dt)
        return r + v * dt, q, v, F @ P @ F.T + Q

    def predict(self, t):
        dt = float(t) - self.t
        self.r, self.q, self.v, self.P = self.propagate(self.r, self.q, self.v, self.P, dt, self.p)
        self.t = max(self.t, float(t))

    def h(self, kp_T: np.ndarray, T_WC: np.ndarray):
        """Predicted pixels (N, 2), in-image flags (N,) and Jacobians (N, 2, 9) of keypoints kp_T (N, 3)."""
        C_WT = quat.to_matrix(self.q)
        C_CW = T_WC[:3, :3].T
        a_W = kp_T @ C_WT.T                      # C_WT r_t
        p_C = (self.r + a_W - T_WC[:3, 3]) @ C_CW.T
        u, ok = self.cam.project(p_C)
        Jp = self.cam.project_jacobian(p_C)       # (N, 2, 3)
        JC = Jp @ C_CW                           # d u / d p_W
        H = np.zeros((len(kp_T), 2, 9))
        H[:, :, 0:3] = JC
        # δp_W = δα × a_W = -[a_W]x δα
        sk = np.zeros((len(kp_T), 3, 3))
        sk[:, 0, 1], sk[:, 0, 2], sk[:, 1, 2] = -a_W[:, 2], a_W[:, 1], -a_W[:, 0]
        sk[:, 1, 0], sk[:, 2, 0], sk[:, 2, 1] = a_W[:, 2], -a_W[:, 1], a_W[:, 0]
        H[:, :, 3:6] = -JC @ sk
        self.last_affine = JC @ C_WT[:, :2]     # d u / d (x_T, y_T): local pattern -> image map
        return u, ok, H

    def gate(self, z: np.ndarray, kp_T: np.ndarray, T_WC: np.ndarray, pred=None):
        """Per-keypoint χ² statistics d² (N,) of measured pixels z (N, 2) for keypoints kp_T.

        ``pred``: (u, H) of these keypoints from :meth:`h` at the current state (saves recomputing)."""
        u, H = pred if pred is not None else self.h(kp_T, T_WC)[::2]
        y = z - u
        S = H @ self.P @ H.transpose(0, 2, 1) + self.p.sigma_px ** 2 * np.eye(2)
        d2 = np.einsum("ni,nij,nj->n", y, np.linalg.inv(S), y)
        d2[~np.isfinite(d2)] = np.inf
        return d2, u, H

    def update(self, z: np.ndarray, kp_T: np.ndarray, T_WC: np.ndarray, gate: bool = True,
               pred=None) -> np.ndarray:
        """Batch update with the keypoints that pass the gate; returns the accepted mask (N,)."""
        z = np.asarray(z, float).reshape(-1, 2)
        d2, u, H = self.gate(z, kp_T, T_WC, pred)
        acc = d2 <= self.p.chi2_gate if gate else np.isfinite(d2)
        if not np.any(acc):
            return acc
        Hs = H[acc].reshape(-1, 9)
        y = (z[acc] - u[acc]).reshape(-1)
        R = self.p.sigma_px ** 2
        S = Hs @ self.P @ Hs.T + R * np.eye(len(y))
        K = np.linalg.solve(S, Hs @ self.P).T
        dx = K @ y
        self.r = self.r + dx[0:3]
        self.q = quat.normalize(quat.multiply(quat.exp(dx[3:6]), self.q))
        self.v = self.v + dx[6:9]
        IKH = np.eye(9) - K @ Hs
        self.P = IKH @ self.P @ IKH.T + R * K @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        return acc


class TargetTracker:
    """Detection + image-space tracking + target EKF.  One call per camera frame."""

    def __init__(self, params: TrackerParams | None = None):
        self.params = p = params or TrackerParams()
        self.cam = FisheyeCamera(p.camera)
        self.pattern = Pattern(p.pattern)
        self.ekf = TargetEKF(p.ekf, self.cam)
        dp = cv2.aruco.DetectorParameters()
        dp.adaptiveThreshWinSizeMin, dp.adaptiveThreshWinSizeMax = p.aruco_thresh_win
        dp.adaptiveThreshWinSizeStep = max(1, p.aruco_thresh_win[1] - p.aruco_thresh_win[0])
        dp.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(self.pattern.dictionary, dp)
        self.mode = "search"
        self.t_last = -math.inf
        self.t_frame = -math.inf
        self.n_kp = 0
        self.yaw_rate = 0.0
        self._yaw_prev = None
        self.counters = {"frames": 0, "rejected_input": 0, "acquisitions": 0, "lost": 0,
                         "redetections": 0, "reinitialisations": 0, "tracked_keypoints": 0,
                         "gated_out": 0}
        self._frames_since_det = 0
        self.last_measurements: tuple = (np.zeros((0, 2)), np.zeros(0, int))  # (uv, keypoint idx)
        self._tex_levels = self.pattern.levels
        # grey mip levels (as rendered/imaged), binarised after warping: corners round off like the image's
        self._tex_bin = list(self._tex_levels)
        self._tex_binmask = [np.dstack([b, np.full(b.shape, 255, np.uint8)]) for b in self._tex_bin]

    # ------------------------------------------------------------------ public
    def process(self, t: float, image: np.ndarray, T_WC=None, r_WC=None, q_WC=None) -> TargetEstimate:
        p = self.params
        try:
            t = float(t)
            if not math.isfinite(t) or t < self.t_frame:
                raise ValueError("stale or invalid stamp")
            T_WC = _pose(T_WC, r_WC, q_WC)
            image = np.asarray(image)
            if image.ndim == 3 and image.shape[2] == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            if image.shape != (p.camera.height, p.camera.width) or image.dtype != np.uint8:
                raise ValueError(f"image must be uint8 {p.camera.height}x{p.camera.width}")
        except (ValueError, TypeError):
            self.counters["rejected_input"] += 1
            return self.predict(t if isinstance(t, float) and math.isfinite(t) else self.t_frame)
        self.t_frame = t
        self.counters["frames"] += 1
        if self.mode == "track":
            self._track(t, image, T_WC)
            if t - self.t_last > p.lost_timeout_s:
                self.mode = "search"
                self.counters["lost"] += 1
        if self.mode == "search":
            self._acquire(t, image, T_WC)
        self._update_yaw_rate(t)
        return self.estimate()

    def estimate(self) -> TargetEstimate:
        e = self.ekf
        valid = self.mode == "track" and e.initialised
        return TargetEstimate(valid=valid, t=e.t, r_WT=e.r.copy(), v_WT=e.v.copy(), q_WT=e.q.copy(),
                              yaw=quat.yaw(e.q), yaw_rate=self.yaw_rate, P=e.P.copy(), n_keypoints=self.n_kp,
                              mode=self.mode, time_since_detection_s=e.t - self.t_last,
                              t_last_detection=self.t_last)

    def predict(self, t: float) -> TargetEstimate:
        """Estimate propagated to t (constant velocity), the filter itself unchanged."""
        est = self.estimate()
        e = self.ekf
        if e.initialised and math.isfinite(t) and t > e.t:
            r, q, v, P = TargetEKF.propagate(e.r, e.q, e.v, e.P, t - e.t, e.p)
            est.r_WT, est.P, est.t = r, P, float(t)   # constant orientation model (eq 3.22)
            est.time_since_detection_s = float(t) - self.t_last
            est.valid = est.valid and (t - self.t_last) <= self.params.lost_timeout_s
        return est

    # ------------------------------------------------------------------ acquisition
    def detect(self, image):
        """AprilTag corners → (uv (N, 2), keypoint indices (N,))."""
        corners, ids, _ = self.detector.detectMarkers(image)
        if ids is None or len(ids) == 0:
            return np.zeros((0, 2)), np.zeros(0, int)
        uv, idx = [], []
        tag_ids = list(self.pattern.p.tag_ids)
        for c, i in zip(corners, np.asarray(ids).ravel()):
            if int(i) not in tag_ids:
                continue
            uv.append(c.reshape(4, 2))
            idx.extend(tag_ids.index(int(i)) * 4 + np.arange(4))
        if not uv:
            return np.zeros((0, 2)), np.zeros(0, int)
        return np.concatenate(uv).astype(float), np.asarray(idx)

    def _acquire(self, t, image, T_WC):
        uv, idx = self.detect(image)
        self.n_kp = 0
        if len(idx) < 4:
            return False
        pose = self._pnp(uv, idx, T_WC)
        if pose is None:
            return False
        r_WT, q_WT = pose
        self.ekf.reset(t, r_WT, q_WT)
        acc = self.ekf.update(uv, self.pattern.keypoints_T[idx], T_WC, gate=False)
        self.mode = "track"
        self.t_last = t
        self._frames_since_det = 0
        self.n_kp = int(acc.sum())
        self.counters["acquisitions"] += 1
        self.last_measurements = (uv, idx)
        self._yaw_prev = None
        return True

    def _pnp(self, uv, idx, T_WC):
        m = self.cam.unproject(uv).astype(np.float64)
        obj = self.pattern.keypoints_T[idx].astype(np.float64)
        try:
            n, rvecs, tvecs, err = cv2.solvePnPGeneric(obj, m.reshape(-1, 1, 2), np.eye(3), None,
                                                       flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            return None
        best = None
        for rv, tv in zip(rvecs, tvecs):
            C_CT = cv2.Rodrigues(rv)[0]
            C_WT = T_WC[:3, :3] @ C_CT
            r_WT = T_WC[:3, :3] @ tv.ravel() + T_WC[:3, 3]
            score = -C_WT[2, 2]  # pattern normal closest to world up
            if best is None or score < best[0]:
                best = (score, r_WT, quat.from_matrix(C_WT))
        if best is None or not np.all(np.isfinite(best[1])):
            return None
        return best[1], best[2]

    # ------------------------------------------------------------------ tracking
    def _track(self, t, image, T_WC):
        p = self.params
        e = self.ekf
        e.predict(t)
        kp = self.pattern.keypoints_T
        uv, idx = self._patch_measurements(image, T_WC)
        pred = self._pred
        self._frames_since_det += 1
        if len(idx) < p.redetect_below or self._frames_since_det >= p.redetect_every:
            self._frames_since_det = 0
            self.counters["redetections"] += 1
            duv, didx = self.detect(image)
            if len(didx) >= 4:
                d2, _, _ = e.gate(duv, kp[didx], T_WC)
                if np.mean(d2 <= p.ekf.chi2_gate) < 0.5:
                    # the detected tags disagree with the estimate (lost lock, aliasing onto the
                    # neighbouring tag): re-initialise the pose; keep the velocity only if recent
                    pose = self._pnp(duv, didx, T_WC)
                    if pose is not None:
                        recent = t - self.t_last <= p.keep_velocity_s
                        v, Pv = e.v.copy(), e.P[6:9, 6:9].copy()
                        e.reset(t, pose[0], pose[1], v if recent else None)
                        if recent:
                            e.P[6:9, 6:9] = Pv + 0.25 * np.eye(3)
                        self.counters["reinitialisations"] += 1
                        uv, idx = duv, didx
                        acc = e.update(uv, kp[idx], T_WC, gate=False)
                        return self._finish(t, uv, idx, acc)
                # consistent: the detected corners fill in keypoints the patches missed (the patch
                # matches are unbiased; aruco's corners sit ~0.3 px inside the tag -> depth bias)
                add = ~np.isin(didx, idx)
                if np.any(add):
                    uv, idx = np.concatenate([uv, duv[add]]), np.concatenate([idx, didx[add]])
                    pred = None
        acc = np.zeros(len(idx), bool)
        if len(idx) >= p.min_keypoints:
            acc = e.update(uv, kp[idx], T_WC, pred=pred)
            self.counters["gated_out"] += int((~acc).sum())
        return self._finish(t, uv, idx, acc)

    def _finish(self, t, uv, idx, acc):
        n = int(acc.sum())
        if n >= self.params.min_keypoints:
            self.t_last = t
            self.counters["tracked_keypoints"] += n
            self.last_measurements = (uv[acc], idx[acc])
            self.n_kp = n
        else:
            self.last_measurements = (np.zeros((0, 2)), np.zeros(0, int))
            self.n_kp = 0

    def _patch_measurements(self, image, T_WC):
        """Template-matched pixel positions (N, 2) of the keypoints predicted in the image, indices (N,)."""
        p = self.params
        kp = self.pattern.keypoints_T
        u_pred, ok, H = self.ekf.h(kp, T_WC)
        A = self.ekf.last_affine
        half = p.search_px // 2
        H_img, W_img = image.shape
        ok &= (u_pred[:, 0] >= half) & (u_pred[:, 0] < W_img - half) & \
              (u_pred[:, 1] >= half) & (u_pred[:, 1] < H_img - half)
        uv, idx = [], []
        for k in np.flatnonzero(ok):
            m = self._match(image, u_pred[k], A[k], kp[k])
            if m is not None:
                uv.append(m)
                idx.append(k)
        idx = np.asarray(idx, int)
        self._pred = (u_pred[idx], H[idx])
        return np.asarray(uv, float).reshape(-1, 2), idx

    def _match(self, image, u, A, kp_xy):
        """Warped binary template of one keypoint searched in the binarised neighbourhood of u."""
        p = self.params
        ps, half = p.patch_px, p.search_px // 2
        x0, y0 = int(round(u[0])) - half, int(round(u[1])) - half
        region = image[y0:y0 + 2 * half, x0:x0 + 2 * half]
        if region.shape != (2 * half, 2 * half):
            return None
        a00, a01, a10, a11 = float(A[0, 0]), float(A[0, 1]), float(A[1, 0]), float(A[1, 1])
        det = a00 * a11 - a01 * a10
        if abs(det) < 1e-6:
            return None
        # pixel offset -> pattern offset (A^-1), -> texture pixels of the mip level (x right, y down)
        texel = self.pattern.texel
        lvl = min(max(int(math.floor(math.log2(max(math.sqrt(1.0 / abs(det)) / texel / 1.5, 1.0)))), 0),
                  len(self._tex_levels) - 1)
        sc = 1.0 / (texel * (1 << lvl))
        m00, m01 = sc * a11 / det, -sc * a01 / det
        m10, m11 = sc * a10 / det, -sc * a00 / det
        L2 = 0.5 * self.pattern.p.size_m
        c0 = (kp_xy[0] + L2) * sc - 0.5
        r0 = (L2 - kp_xy[1]) * sc - 0.5
        h = 0.5 * (ps - 1)
        Mw = np.array([[m00, m01, c0 - (m00 + m01) * h], [m10, m11, r0 - (m10 + m11) * h]])
        # is the whole patch on the pattern? (its four corners in texture pixels)
        n_tex = self._tex_levels[lvl].shape[0]
        inside = True
        for cx, cy in ((0, 0), (ps - 1, 0), (0, ps - 1), (ps - 1, ps - 1)):
            tc = Mw[0, 0] * cx + Mw[0, 1] * cy + Mw[0, 2]
            tr = Mw[1, 0] * cx + Mw[1, 1] * cy + Mw[1, 2]
            if not (0.0 <= tc <= n_tex - 1 and 0.0 <= tr <= n_tex - 1):
                inside = False
                break
        # binarise at the mid-grey between the darkest and brightest pixel: black and white of the
        # pattern split evenly whatever share of the window the ground takes (Otsu would shift the
        # edges, and so the corners, by up to a pixel)
        lo, hi, _, _ = cv2.minMaxLoc(region)
        if hi - lo < 30:
            return None
        _, rb = cv2.threshold(region, 0.5 * (lo + hi), 1, cv2.THRESH_BINARY)
        # masked SSD of binary images in one correlation: sum(m t) + corr(I, m (1 - 2 t))
        if inside:
            tmpl = cv2.warpAffine(self._tex_bin[lvl], Mw, (ps, ps), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
            tb = (tmpl > 127).astype(np.float32)
            nm = ps * ps
            k = 1.0 - 2.0 * tb
        else:
            tm = cv2.warpAffine(self._tex_binmask[lvl], Mw, (ps, ps), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0))
            mf = (tm[:, :, 1] > 127).astype(np.float32)
            nm = int(mf.sum())
            if nm < ps * ps // 4:
                return None
            tb = (tm[:, :, 0] > 127).astype(np.float32) * mf
            k = mf - 2.0 * tb
        res = cv2.matchTemplate(rb.astype(np.float32), k, cv2.TM_CCORR)
        res += float(tb.sum())
        _, _, (mx, my), _ = cv2.minMaxLoc(res)
        best = float(res[my, mx]) / nm
        if not math.isfinite(best) or best > p.max_sqdiff:
            return None
        dx = dy = 0.0
        if 0 < mx < res.shape[1] - 1:
            a, b, c = float(res[my, mx - 1]), float(res[my, mx]), float(res[my, mx + 1])
            den = a - 2 * b + c
            dx = 0.5 * (a - c) / den if den > 0 else 0.0
        if 0 < my < res.shape[0] - 1:
            a, b, c = float(res[my - 1, mx]), float(res[my, mx]), float(res[my + 1, mx])
            den = a - 2 * b + c
            dy = 0.5 * (a - c) / den if den > 0 else 0.0
        return (x0 + mx + dx + h, y0 + my + dy + h)

    def _update_yaw_rate(self, t):
        if self.mode != "track":
            self.yaw_rate, self._yaw_prev = 0.0, None
            return
        y = quat.yaw(self.ekf.q)
        if self._yaw_prev is not None:
            dt = t - self._yaw_prev[0]
            if dt > 0:
                rate = ((y - self._yaw_prev[1] + math.pi) % (2 * math.pi) - math.pi) / dt
                a = 1.0 - math.exp(-dt / self.params.yaw_rate_tau_s)
                self.yaw_rate += a * (rate - self.yaw_rate)
        self._yaw_prev = (t, y)
