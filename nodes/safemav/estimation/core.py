"""Error-state EKF fusing IMU and 6-DoF pose (thesis 2.4.1, eq 2.18-2.27).

State (eq 2.23a): W_r_S, W_v_S, q_WS, b_omega, b_a, S_r_V, q_SV; 21-dim error state (eq 2.23b).
S is the IMU frame, V the frame tracked by the motion-capture system, B the body frame (FLU, CoM);
``T_BS`` comes from the parameters and is used only to express the output in B.
Gyro bias: random walk (eq 2.19d); accelerometer bias: bounded random walk with time constant
tau (eq 2.19e).  Propagation per IMU sample (eq 2.19, 2.21-2.22, discretised in ``kernels.py``);
update per pose (eq 2.24-2.27) with a chi-square gate on the NIS; box-plus/box-minus on both
orientations (right perturbation, as ``safemav.common.quat.boxplus``).

Time handling policy
--------------------
* IMU samples must have strictly increasing stamps; others are rejected and counted.  The signal
  between two samples is taken as linear (so a pose stamped between two samples is fused at its
  exact stamp, with the IMU interpolated).
* The filter keeps the last ``pose.buffer_s`` seconds of IMU samples together with the state and
  covariance after each of them, and the accepted poses of that window.
* A pose stamped at the newest IMU sample is fused directly.  A pose stamped earlier (delayed or
  out of order) is inserted at its stamp: the filter returns to the last state before the stamp,
  re-propagates through the buffered IMU samples and re-applies, in stamp order, every pose of
  the window (each one gated again, including those rejected before).  The state therefore equals
  the one of in-order, on-time fusion; the UpdateResult and the counters report the verdict at
  arrival.
* A pose stamped before the oldest buffered state is dropped and counted (``late``).
* A pose stamped up to ``pose.max_future_s`` after the newest IMU sample is held and fused when
  the IMU reaches its stamp (``UpdateResult.reason == "deferred"``); further ahead it is rejected.
* ``imu.clock_reset_after`` consecutive IMU stamps more than ``imu.clock_reset_jump_s`` before the
  newest one (sensor clock reset) restart the time base: history dropped, status "init", biases
  and calibration states kept.
* Cost: an on-time pose costs one update; a pose d seconds late re-propagates d * rate IMU steps
  and re-applies the poses of those d seconds (~1 ms for d = buffer_s = 0.25 s here).

Initialisation and recovery
---------------------------
The first pose is remembered; the second one (at most ``init.max_pair_dt_s`` later) initialises
position and orientation (from the pose and the calibration states) and the velocity (finite
difference), so the vehicle may be static or moving.  The initial pose covariance includes the
calibration uncertainty.  When no pose was accepted for ``timeouts.lost_s`` or after
``pose.reinit_after_outliers`` consecutive gate rejections the next poses re-initialise the filter
(biases and calibration states and their covariances are kept).

Status: "init" until initialised; "lost" if the newest IMU sample is older than
``timeouts.imu_s`` or the newest accepted pose older than ``timeouts.lost_s``; "degraded" if the
newest accepted pose is older than ``timeouts.degraded_s``; else "ok".
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from safemav.common import quat

from . import kernels as K
from .params import EstimationParams

STATUS = ("init", "ok", "degraded", "lost")
_EPS_T = 1e-9
_MAX_PENDING = 32         # poses waiting for the IMU to reach their stamp


@dataclass
class UpdateResult:
    accepted: bool
    reason: str   # ok | init | deferred | outlier | too_old | future | invalid | no_imu | numerical
    nis: float    # normalised innovation squared (nan when not computed)


@dataclass
class Estimate:
    """Filter output of the body frame B.  Vectors in W unless the name ends in _B / _S."""
    t_s: float                 # time the estimate refers to (newest IMU stamp + extrapolation)
    status: str                # init | ok | degraded | lost
    r_WB: np.ndarray           # (3,) m
    v_WB: np.ndarray           # (3,) m/s, in W
    v_B: np.ndarray            # (3,) m/s, body velocity in B (nav_msgs/Odometry twist.linear)
    q_WB: np.ndarray           # (4,) [x, y, z, w]
    w_B: np.ndarray            # (3,) rad/s, bias-corrected body rate in B
    pose_cov: np.ndarray       # (6, 6) [x y z rotX rotY rotZ]; position in W, rotation error about W axes
    twist_cov: np.ndarray      # (6, 6) [vx vy vz wx wy wz] in B
    b_g: np.ndarray            # (3,) rad/s gyro bias (S)
    b_a: np.ndarray            # (3,) m/s^2 accelerometer bias (S)
    r_SV: np.ndarray           # (3,) m calibration S_r_V
    q_SV: np.ndarray           # (4,) calibration q_SV
    r_WS: np.ndarray           # (3,) IMU position
    v_WS: np.ndarray           # (3,)
    q_WS: np.ndarray           # (4,)
    P: np.ndarray              # (21, 21) full error-state covariance (order of eq 2.23b)
    pose_age_s: float          # t_s minus stamp of the newest accepted pose (inf if none)
    counters: dict = field(default_factory=dict)


class _Meas:
    __slots__ = ("t", "zr", "zq", "new", "result")  # result: (kernel code, NIS) at insertion

    def __init__(self, t, zr, zq):
        self.t, self.zr, self.zq = t, zr, zq
        self.new = True
        self.result = None


def _prm(p: EstimationParams) -> np.ndarray:
    v = np.zeros(K.N_PRM)
    v[K.P_SG2] = p.imu.gyro_noise_density ** 2
    v[K.P_SA2] = p.imu.acc_noise_density ** 2
    v[K.P_SBG2] = p.imu.gyro_bias_rw ** 2
    v[K.P_SBA2] = p.imu.acc_bias_rw ** 2
    v[K.P_TAU] = p.imu.acc_bias_tau_s
    v[K.P_G] = p.gravity_mps2
    v[K.P_SR2] = p.pose.sigma_r_m ** 2
    v[K.P_SQ2] = p.pose.sigma_q_rad ** 2
    return v


def _vec(x, n):
    """Finite float array of shape (n,) or None."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None
    if a.shape != (n,) or not np.isfinite(a).all():
        return None
    return a


def _time(t):
    try:
        t = float(t)
    except (TypeError, ValueError):
        return None
    return t if math.isfinite(t) else None


class Eskf:
    """IMU + pose error-state EKF; see the module docstring for the time and status policies."""

    COUNTER_KEYS = ("imu_rejected", "pose_rejected", "outliers", "late", "future", "deferred",
                    "replayed", "reinit", "imu_gaps", "numerical", "clock_resets")

    def __init__(self, params: EstimationParams | None = None):
        self.params = p = params if params is not None else EstimationParams()
        self._prm = _prm(p)
        self._N = N = int(math.ceil(p.pose.buffer_s * p.imu.rate_hz)) + 2
        self._T = np.zeros(N)
        self._A = np.zeros((N, 3))
        self._W = np.zeros((N, 3))
        self._X = np.zeros((N + 1, K.NX))
        self._P = np.zeros((N + 1, K.NE, K.NE))
        self._S = N               # scratch slot
        self._n = 0               # IMU samples accepted so far (logical index of the next one)
        self._k0: int | None = None           # first logical index holding a valid state (None: not initialised)
        self._meas: list[_Meas] = []       # accepted poses inside the window, sorted by stamp
        self._meas_t: list[float] = []
        self._pending: list[_Meas] = []    # poses stamped after the newest IMU sample
        self._first: tuple | None = None        # (t, r_WS, q_WS) of the first initialising pose
        self._keep = None         # (x, P) kept for re-initialisation
        self._t_pose = -math.inf  # stamp of the newest accepted pose
        self._consec_outliers = 0
        self._backwards = 0       # consecutive IMU stamps far in the past (clock reset detection)
        self._nis = np.zeros(1)
        self.counters = dict.fromkeys(self.COUNTER_KEYS, 0)
        e = p.extrinsics
        self._q_BS = quat.normalize(np.array(e.q_BS))
        self._C_BS = quat.to_matrix(self._q_BS)
        self._r_BS = np.array(e.r_BS_m, dtype=float)
        self._acc_max2 = p.imu.acc_max ** 2
        self._gyro_max2 = p.imu.gyro_max ** 2
        self._gyro_var = p.imu.gyro_noise_density ** 2 * p.imu.rate_hz   # one sample's variance

    def reset(self) -> None:
        """Forget everything (state, history, counters); same parameters."""
        type(self).__init__(self, self.params)

    # ------------------------------------------------------------------ properties
    @property
    def initialised(self) -> bool:
        return self._k0 is not None

    @property
    def time_s(self) -> float:
        """Stamp of the newest IMU sample (nan before the first)."""
        return float(self._T[(self._n - 1) % self._N]) if self._n else math.nan

    def _lo(self) -> int:
        """Oldest logical index whose state is valid."""
        assert self._k0 is not None, "not initialised"
        return max(self._k0, self._n - self._N)

    # ------------------------------------------------------------------ IMU
    def propagate(self, t_s, acc_S, gyro_S) -> bool:
        """Add one IMU sample (specific force m/s^2 and rate rad/s in S); False if rejected."""
        t = _time(t_s)
        a = _vec(acc_S, 3)
        w = _vec(gyro_S, 3)
        n, N = self._n, self._N
        if t is None or a is None or w is None or a @ a > self._acc_max2 or w @ w > self._gyro_max2:
            self.counters["imu_rejected"] += 1
            return False
        if n and t <= self._T[(n - 1) % N]:
            self.counters["imu_rejected"] += 1
            ip = self.params.imu
            if t < self._T[(n - 1) % N] - ip.clock_reset_jump_s:
                self._backwards += 1
                if self._backwards >= ip.clock_reset_after:
                    self._reset_time_base()
                    self.counters["imu_rejected"] -= 1
                    return self.propagate(t, a, w)
            else:
                self._backwards = 0
            return False
        self._backwards = 0
        s = n % N
        self._T[s] = t
        self._A[s] = a
        self._W[s] = w
        self._n = n + 1
        if self._k0 is None:
            return True
        sp = (n - 1) % N
        dt = t - self._T[sp]
        if dt > self.params.imu.max_gap_s:
            self.counters["imu_gaps"] += 1
        if self._pending and self._pending[0].t <= t + _EPS_T:
            due = [m for m in self._pending if m.t <= t + _EPS_T]
            self._pending = [m for m in self._pending if m.t > t + _EPS_T]
            for m in due:
                self._add_meas(m)
            self._replay(n - 1, n)
            for m in due:
                self._finish_new(m)
        else:
            K.step(self._X, self._P, sp, s, self._A[sp], self._W[sp], a, w, dt, self._prm)
        self._prune()
        return True

    # ------------------------------------------------------------------ pose
    def update_pose(self, t_s, r_WV, q_WV) -> UpdateResult:
        """Fuse one pose of the tracked frame V (position in W, m; q_WV [x, y, z, w])."""
        t = _time(t_s)
        zr = _vec(r_WV, 3)
        zq = _vec(q_WV, 4)
        pp = self.params.pose
        if t is None or zr is None or zq is None:
            self.counters["pose_rejected"] += 1
            return UpdateResult(False, "invalid", math.nan)
        qn = math.sqrt(zq @ zq)
        if abs(qn - 1.0) > pp.max_quat_norm_error or np.abs(zr).max() > pp.max_abs_position_m:
            self.counters["pose_rejected"] += 1
            return UpdateResult(False, "invalid", math.nan)
        zq = zq / qn
        if self._n == 0:
            return UpdateResult(False, "no_imu", math.nan)
        if t > self._T[(self._n - 1) % self._N] + pp.max_future_s:
            self.counters["future"] += 1
            return UpdateResult(False, "future", math.nan)
        if self._k0 is not None and t - self._t_pose > self.params.timeouts.lost_s:
            self._start_reinit()
        if self._k0 is None:
            return self._init_from_pose(t, zr, zq)

        t_new = self._T[(self._n - 1) % self._N]
        m = _Meas(t, zr, zq)
        if t > t_new + _EPS_T:
            if len(self._pending) >= _MAX_PENDING:
                self.counters["future"] += 1
                return UpdateResult(False, "future", math.nan)
            i = bisect.bisect_right([x.t for x in self._pending], t)
            self._pending.insert(i, m)
            self.counters["deferred"] += 1
            return UpdateResult(True, "deferred", math.nan)
        if t >= t_new - _EPS_T:
            # on time: fuse into the newest state
            s = (self._n - 1) % self._N
            self._add_meas(m)
            self._apply(m, s)
        else:
            lo = self._lo()
            j = self._index_before(t, lo)
            if j is None:
                self.counters["late"] += 1
                return UpdateResult(False, "too_old", math.nan)
            self.counters["replayed"] += 1
            self._add_meas(m)
            self._replay(j, self._n - 1)
        return self._finish_new(m)

    # ------------------------------------------------------------------ output
    def output(self, t_s) -> Estimate:
        """Estimate of the body frame B at t_s (extrapolated at most timeouts.max_extrapolation_s)."""
        p = self.params
        t_q = _time(t_s)
        counters = dict(self.counters)
        if self._k0 is None:
            z3 = np.zeros(3)
            big = np.eye(6) * 1e6
            return Estimate(math.nan if t_q is None else t_q, "init", z3, z3.copy(), z3.copy(),
                            quat.IDENTITY.copy(), z3.copy(), big, big.copy(), z3.copy(), z3.copy(),
                            np.array(p.extrinsics.r_SV_m), np.array(p.extrinsics.q_SV),
                            z3.copy(), z3.copy(), quat.IDENTITY.copy(), np.eye(K.NE) * 1e6,
                            math.inf, counters)
        s = (self._n - 1) % self._N
        x = self._X[s]
        Pf = self._P[s].copy()
        t_state = float(self._T[s])
        if t_q is None:
            t_q = t_state
        dt = min(max(t_q - t_state, 0.0), p.timeouts.max_extrapolation_s)
        r_WS, v_WS, q_WS, r_WB, v_WB, v_B, q_WB, w_B, pose_cov, twist_cov = K.body_output(
            x, Pf, self._A[s], self._W[s], dt, self._prm, self._q_BS, self._r_BS, self._gyro_var)
        pose_age = t_q - self._t_pose
        t_imu_age = t_q - t_state
        if t_imu_age > p.timeouts.imu_s or pose_age > p.timeouts.lost_s:
            status = "lost"
        elif pose_age > p.timeouts.degraded_s:
            status = "degraded"
        else:
            status = "ok"
        return Estimate(t_state + dt, status, r_WB, v_WB, v_B, q_WB, w_B, pose_cov, twist_cov,
                        x[10:13].copy(), x[13:16].copy(), x[16:19].copy(), x[19:23].copy(),
                        r_WS, v_WS, q_WS, Pf, pose_age, counters)

    # ------------------------------------------------------------------ internals
    def _index_before(self, t, lo):
        """Largest logical k in [lo, n-1] with T[k] < t (None if none)."""
        N = self._N
        k = self._n - 1
        while k >= lo:
            if self._T[k % N] < t - _EPS_T:
                return k
            k -= 1
        return None

    def _add_meas(self, m: _Meas):
        i = bisect.bisect_right(self._meas_t, m.t)
        self._meas.insert(i, m)
        self._meas_t.insert(i, m.t)

    def _prune(self):
        if not self._meas:
            return
        t_lo = self._T[self._lo() % self._N]
        i = bisect.bisect_left(self._meas_t, t_lo - _EPS_T)
        if i:
            del self._meas[:i]
            del self._meas_t[:i]

    def _apply(self, m: _Meas, s: int):
        """Gate and fuse m into slot s.  Rejected poses stay in the window and are gated again on
        every replay, so the state only depends on the stamps, not on the delivery order."""
        try:
            res = K.update(self._X, self._P, s, m.zr, m.zq, self._prm, self.params.pose.chi2_gate,
                           self._nis)
        except Exception:  # noqa: BLE001 - e.g. a singular innovation matrix: never kill the node
            res = -1
            self._nis[0] = math.nan
        if m.new:
            m.result = (res, float(self._nis[0]))
        elif res == 1 and m.t > self._t_pose:
            self._t_pose = m.t

    def _finish_new(self, m: _Meas) -> UpdateResult:
        m.new = False
        res, nis = m.result if m.result is not None else (-1, math.nan)
        if res == 1:
            self._t_pose = max(self._t_pose, m.t)
            self._consec_outliers = 0
            return UpdateResult(True, "ok", nis)
        if res == 0:
            self.counters["outliers"] += 1
            self._consec_outliers += 1
            if self._consec_outliers >= self.params.pose.reinit_after_outliers:
                self._start_reinit()
            return UpdateResult(False, "outlier", nis)
        self.counters["numerical"] += 1
        return UpdateResult(False, "numerical", nis)

    def _replay(self, j: int, k_end: int):
        """Recompute the states j+1..k_end from state j, fusing the window's poses at their stamps."""
        N, T, A, W, X, P, prm, sc = self._N, self._T, self._A, self._W, self._X, self._P, self._prm, self._S
        ms = [m for m in self._meas if m.t > T[j % N] + _EPS_T]
        ptr = 0
        for k in range(j + 1, k_end + 1):
            sp, sk = (k - 1) % N, k % N
            t0, t1 = T[sp], T[sk]
            cur, tc, ac, wc = sp, t0, A[sp], W[sp]
            while ptr < len(ms) and ms[ptr].t <= t1 + _EPS_T:
                m = ms[ptr]
                ptr += 1
                if m.t >= t1 - _EPS_T:
                    if cur != sk:
                        K.step(X, P, cur, sk, ac, wc, A[sk], W[sk], t1 - tc, prm)
                        cur, tc, ac, wc = sk, t1, A[sk], W[sk]
                    self._apply(m, sk)
                else:
                    if m.t > tc + _EPS_T:
                        al = (m.t - t0) / (t1 - t0)
                        am = A[sp] + al * (A[sk] - A[sp])
                        wm = W[sp] + al * (W[sk] - W[sp])
                        K.step(X, P, cur, sc, ac, wc, am, wm, m.t - tc, prm)
                        cur, tc, ac, wc = sc, m.t, am, wm
                    elif cur != sc:
                        X[sc] = X[cur]
                        P[sc] = P[cur]
                        cur = sc
                    self._apply(m, sc)
            if cur != sk:
                K.step(X, P, cur, sk, ac, wc, A[sk], W[sk], t1 - tc, prm)

    def _reset_time_base(self):
        """The IMU clock jumped back: forget the history, keep biases and calibration."""
        if self._k0 is not None:
            self._start_reinit()
            self.counters["reinit"] -= 1
        self._n = 0
        self._first = None
        self._meas, self._meas_t, self._pending = [], [], []
        self._t_pose = -math.inf
        self._backwards = 0
        self.counters["clock_resets"] += 1

    def _start_reinit(self):
        s = (self._n - 1) % self._N
        self._keep = (self._X[s].copy(), self._P[s].copy())
        self._k0 = None
        self._first = None
        self._meas, self._meas_t, self._pending = [], [], []
        self._consec_outliers = 0
        self.counters["reinit"] += 1

    def _init_from_pose(self, t, zr, zq) -> UpdateResult:
        p = self.params
        if self._keep is not None:
            xk, Pk = self._keep
            r_SV, q_SV = xk[16:19].copy(), xk[19:23].copy()
        else:
            r_SV = np.array(p.extrinsics.r_SV_m, dtype=float)
            q_SV = quat.normalize(np.array(p.extrinsics.q_SV, dtype=float))
        q_WS = quat.normalize(quat.multiply(zq, quat.conjugate(q_SV)))
        C_WS = quat.to_matrix(q_WS)
        r_WS = zr - C_WS @ r_SV
        f = self._first
        if f is None or t <= f[0] or t - f[0] > p.init.max_pair_dt_s:
            self._first = (t, r_WS, q_WS)
            return UpdateResult(True, "init", math.nan)
        dt = t - f[0]
        v_WS = (r_WS - f[1]) / dt
        sig_v2 = max(p.init.sigma_v_mps ** 2,
                     2 * p.pose.sigma_r_m ** 2 / dt ** 2 + (0.5 * p.init.max_accel_mps2 * dt) ** 2)
        # state slot: last IMU sample at or before t (or the oldest one if t precedes the buffer)
        N, n = self._N, self._n
        lo = max(0, n - N)
        j = n - 1
        while j > lo and self._T[j % N] > t + _EPS_T:
            j -= 1
        s = j % N
        x = np.zeros(K.NX)
        x[0:3] = r_WS + v_WS * (self._T[s] - t)
        x[3:6] = v_WS
        x[6:10] = q_WS
        x[16:19] = r_SV
        x[19:23] = q_SV
        Pn = np.zeros((K.NE, K.NE))
        if self._keep is not None:
            x[10:16] = xk[10:16]
            Pn[9:21, 9:21] = Pk[9:21, 9:21]
            Pn[9:15, 15:21] = 0.0
            Pn[15:21, 9:15] = 0.0
            P_cal = Pk[15:21, 15:21]
        else:
            Pn[9:12, 9:12] = np.eye(3) * p.init.sigma_bg_rps ** 2
            Pn[12:15, 12:15] = np.eye(3) * p.init.sigma_ba_mps2 ** 2
            P_cal = np.diag([p.init.sigma_r_SV_m ** 2] * 3 + [p.init.sigma_theta_SV_rad ** 2] * 3)
            if not p.init.estimate_calibration:
                P_cal = np.zeros((6, 6))   # zero covariance: zero gain, the states stay fixed
            Pn[15:21, 15:21] = P_cal
        # [dr; dtheta; dr_SV; dtheta_SV] = J [n_r; n_q; dr_SV; dtheta_SV] (see module docs)
        C_SV = quat.to_matrix(q_SV)
        J = np.zeros((12, 12))
        J[3:6, 3:6] = -C_SV
        J[3:6, 9:12] = -C_SV
        J[0:3, 0:3] = -np.eye(3)
        J[0:3, 6:9] = -C_WS
        J[0:3, :] += (C_WS @ quat.skew(r_SV)) @ J[3:6, :]
        J[6:12, 6:12] = np.eye(6)
        Sig = np.zeros((12, 12))
        Sig[0:3, 0:3] = np.eye(3) * p.pose.sigma_r_m ** 2
        Sig[3:6, 3:6] = np.eye(3) * p.pose.sigma_q_rad ** 2
        Sig[6:12, 6:12] = P_cal
        Pj = J @ Sig @ J.T
        idx = np.r_[0:3, 6:9, 15:21]
        Pn[np.ix_(idx, idx)] = Pj
        Pn[3:6, 3:6] = np.eye(3) * sig_v2
        self._X[s] = x
        self._P[s] = 0.5 * (Pn + Pn.T)
        self._k0 = j
        self._first = None
        self._keep = None
        self._t_pose = t
        self._consec_outliers = 0
        self._meas, self._meas_t, self._pending = [], [], []
        self._replay(j, n - 1)
        return UpdateResult(True, "init", math.nan)


def warmup() -> None:
    """Load (or JIT-compile, ~4 s CPU the first time) the numba kernels; call once at node start so
    the first IMU callback is not delayed."""
    f = Eskf()
    for k in range(3):
        t = 0.0025 * k
        f.propagate(t, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
        f.update_pose(t, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
    f.update_pose(0.001, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
    f.output(0.005)
