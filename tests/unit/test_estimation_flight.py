"""Estimation core on simulated flights against ground truth (accuracy, consistency, robustness)."""
import math

import numpy as np
from scipy.stats import chi2

from safemav.common import quat
from safemav.common.params import build
from safemav.estimation import Eskf, EstimationParams
from safemav.estimation import simdata as sd

P0 = EstimationParams()
R_SV = np.array([0.03, -0.02, 0.04])           # true calibration offset used below (m)
TH_SV = np.array([0.03, -0.04, 0.05])          # (rad)
Q_SV = quat.exp(TH_SV)


class Log:
    def __init__(self):
        self.t, self.status, self.e_r, self.e_th, self.e_v, self.sig_r, self.nees, self.e_rV, self.e_w = \
            ([] for _ in range(9))


def fly(fl, f=None, skip=None, replace=None, order=None, every=4, nees_after=None, log_from=0.0):
    """Run Eskf over flight fl.  skip(i) drops pose i, replace(i) -> (r, q) substitutes it,
    order optionally gives the pose delivery order.  Logs body-frame errors every `every` IMU."""
    f = f if f is not None else Eskf(P0)
    log = Log()
    results = {}
    events = fl.events()
    if order is not None:
        poses = iter(order)
        events = [(k, i if k == 0 else next(poses)) for k, i in events]
    for kind, i in events:
        if kind == 0:
            f.propagate(fl.t_imu[i], fl.acc[i], fl.gyro[i])
            if i % every == 0 and f.initialised and fl.t_imu[i] >= log_from:
                e = f.output(fl.t_imu[i])
                r, v, q, w = sd.body_truth(fl, f.params, i)
                log.t.append(fl.t_imu[i])
                log.status.append(e.status)
                log.e_r.append(np.linalg.norm(e.r_WB - r))
                log.e_v.append(np.linalg.norm(e.v_WB - v))
                log.e_th.append(quat.angle_between(e.q_WB, q))
                log.e_w.append(np.linalg.norm(e.w_B - w))
                log.sig_r.append(math.sqrt(np.trace(e.pose_cov[:3, :3])))
                # the tracked point V (independent of the calibration split between r_WS and S_r_V)
                rV = e.r_WS + quat.to_matrix(e.q_WS) @ e.r_SV
                log.e_rV.append(np.linalg.norm(rV - fl.r_WS[i] - quat.to_matrix(fl.q_WS[i]) @ fl.r_SV))
                if nees_after is not None and fl.t_imu[i] >= nees_after:
                    dx = sd.error_state(e, fl, i)
                    log.nees.append(dx @ np.linalg.solve(e.P, dx))
        else:
            if skip is not None and skip(i):
                continue
            r, q = fl.r_WV[i], fl.q_WV[i]
            if replace is not None:
                r, q = replace(i) or (r, q)
            results[i] = f.update_pose(fl.t_pose[i], r, q)
    for k in vars(log):
        setattr(log, k, np.array(getattr(log, k)))
    return f, log, results


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_accuracy_on_a_rich_flight():
    """Calibration known to ~5 mm / 9 mrad (as from CAD); see the next test for learning it."""
    p = build(EstimationParams, {
        "extrinsics.r_SV_m": (list(R_SV + [0.003, -0.002, 0.003]), "test"),
        "extrinsics.q_SV": (list(quat.multiply(Q_SV, quat.exp([0.005, -0.005, 0.005]))), "test"),
        "init.sigma_r_SV_m": (0.005, "test"), "init.sigma_theta_SV_rad": (0.01, "test"),
        # IMU 6 cm above and behind the CoM, mounted rotated by 90 deg about z
        "extrinsics.r_BS_m": ([-0.03, 0.01, 0.06], "test"),
        "extrinsics.q_BS": (list(quat.from_yaw(math.pi / 2)), "test")})
    fl = sd.make_flight(20.0, p, seed=0, r_SV=R_SV, q_SV=Q_SV, latency_s=0.01,
                        b_g0=[0.004, -0.003, 0.002], b_a0=[0.05, -0.04, 0.03])
    f, log, res = fly(fl, Eskf(p), log_from=0.5)
    assert np.all(log.status == "ok")
    # the tracked point V: 2 mm mocap noise at 100 Hz fused with the IMU
    m = log.t > 3.0
    raw = math.sqrt(3) * p.pose.sigma_r_m                  # RMS 3-D error of a raw mocap sample
    assert rms(log.e_rV[m]) < 0.7 * raw, rms(log.e_rV[m])
    # body frame B (through T_BS): includes the residual calibration error
    assert rms(log.e_r[m]) < 5e-3, rms(log.e_r[m])          # m
    assert rms(log.e_th[m]) < 3e-3, rms(log.e_th[m])        # rad (0.17 deg)
    assert rms(log.e_v[m]) < 2.5e-2, rms(log.e_v[m])        # m/s
    # w_B: bias-corrected rate; one raw gyro sample has 3-D RMS noise sqrt(3 rate) sigma_omega
    assert rms(log.e_w[m]) < 1.2 * math.sqrt(3 * p.imu.rate_hz) * p.imu.gyro_noise_density
    assert log.e_r.max() < 0.02 and log.e_th.max() < 0.02   # bounded from the start
    rejected = sum(not r.accepted for r in res.values() if r.reason != "init")
    assert rejected <= 10                              # chi2 99.9 % gate: ~2 expected out of 2000
    e = f.output(fl.t_imu[-1])
    sig = np.sqrt(np.diag(e.P))
    assert np.all(sig[9:12] < 0.5 * p.init.sigma_bg_rps) and np.all(sig[12:15] < 0.5 * p.init.sigma_ba_mps2)
    assert np.all(np.abs(e.b_g - fl.b_g[-1]) < 3.5 * sig[9:12])
    assert np.all(np.abs(e.b_a - fl.b_a[-1]) < 3.5 * sig[12:15])
    # the output is of B: the IMU point differs from the body origin by the lever arm r_BS
    assert math.isclose(np.linalg.norm(e.r_WS - e.r_WB), np.linalg.norm(p.extrinsics.r_BS_m), rel_tol=1e-9)


def test_nees_and_nis_are_consistent_over_monte_carlo_runs():
    runs, n = 8, 21
    rng = np.random.default_rng(7)
    nees, nis = [], []
    for m in range(runs):
        ip = P0.init
        fl = sd.make_flight(12.0, P0, seed=100 + m,
                            r_SV=rng.normal(size=3) * ip.sigma_r_SV_m,
                            q_SV=quat.exp(rng.normal(size=3) * ip.sigma_theta_SV_rad),
                            b_g0=rng.normal(size=3) * ip.sigma_bg_rps,
                            b_a0=rng.normal(size=3) * ip.sigma_ba_mps2, latency_s=0.005)
        _, log, res = fly(fl, every=20, nees_after=1.0)
        nees.append(log.nees.mean())
        nis.extend(r.nis for r in res.values() if r.reason == "ok")
    avg = float(np.mean(nees))
    lo, hi = chi2.ppf(0.025, runs * n) / runs, chi2.ppf(0.975, runs * n) / runs
    assert lo < avg < hi, (lo, avg, hi)
    nis = np.array(nis)
    lo, hi = chi2.ppf(0.025, 6 * len(nis)) / len(nis), chi2.ppf(0.975, 6 * len(nis)) / len(nis)
    # NIS samples of one run are weakly correlated: allow a little beyond the iid band
    assert lo - 0.1 < nis.mean() < hi + 0.1, (lo, nis.mean(), hi)


def test_calibration_states_converge_to_the_true_offset():
    fl = sd.make_flight(30.0, P0, seed=5, r_SV=R_SV, q_SV=Q_SV)
    f, _, _ = fly(fl, every=400)
    e = f.output(fl.t_imu[-1])
    err_r = np.linalg.norm(e.r_SV - R_SV)
    err_q = quat.angle_between(e.q_SV, Q_SV)
    assert err_r < 5e-3 and err_r < np.linalg.norm(R_SV) / 8, err_r
    assert err_q < 3e-3 and err_q < np.linalg.norm(TH_SV) / 15, err_q
    sig = np.sqrt(np.diag(e.P))
    assert np.all(np.abs(e.r_SV - R_SV) < 4 * sig[15:18])
    assert np.all(np.abs(quat.boxminus(Q_SV, e.q_SV)) < 4 * sig[18:21])


def test_pose_dropout_degrades_then_recovers():
    fl = sd.make_flight(12.0, P0, seed=2, r_SV=R_SV, q_SV=Q_SV)
    t0, t1 = 8.0, 8.5
    f, log, _ = fly(fl, skip=lambda i: t0 - 1e-9 <= fl.t_pose[i] < t1, every=2, log_from=6.0)
    before = log.t < t0
    during = (log.t > t0 + P0.timeouts.degraded_s + 0.01) & (log.t < t1)
    after = log.t > t1 + 0.1
    assert np.all(log.status[before] == "ok")
    assert np.all(log.status[during] == "degraded")
    assert np.all(log.status[after] == "ok")
    # covariance grows while the IMU alone propagates, the error stays bounded and within 3 sigma
    i_last_before = np.flatnonzero(before)[-1]
    i_end = np.flatnonzero(log.t < t1)[-1]
    assert log.sig_r[i_end] > 2 * log.sig_r[i_last_before]
    assert np.all(np.diff(log.sig_r[during]) > 0)
    assert log.e_r[during].max() < 3e-2
    assert np.all(log.e_r[during] < 3 * log.sig_r[during] + 2e-3)
    assert rms(log.e_rV[log.t > t1 + 0.5]) < 0.7 * math.sqrt(3) * P0.pose.sigma_r_m


def test_long_dropout_is_lost_then_reinitialises():
    fl = sd.make_flight(10.0, P0, seed=4, r_SV=R_SV, q_SV=Q_SV)
    t0, t1 = 4.0, 6.0
    f, log, res = fly(fl, skip=lambda i: t0 <= fl.t_pose[i] < t1, every=4, log_from=3.0)
    assert np.all(log.status[(log.t > t0 + P0.timeouts.lost_s + 0.01) & (log.t < t1)] == "lost")
    assert f.counters["reinit"] == 1
    first_after = min(i for i in res if fl.t_pose[i] >= t1)
    assert res[first_after].reason == "init"
    assert np.all(log.status[log.t > t1 + 0.05] == "ok")
    assert rms(log.e_r[log.t > t1 + 1.0]) < 1e-2
    # calibration learnt before the dropout was kept
    e = f.output(fl.t_imu[-1])
    assert np.linalg.norm(e.r_SV - R_SV) < np.linalg.norm(R_SV) / 2


def test_outlier_poses_are_rejected():
    fl = sd.make_flight(12.0, P0, seed=6, r_SV=R_SV, q_SV=Q_SV)
    rng = np.random.default_rng(1)
    bad = set(range(150, len(fl.t_pose), 37))

    def replace(i):
        if i not in bad:
            return None
        if i % 2:
            d = rng.normal(size=3)
            return fl.r_WV[i] + 0.1 * d / np.linalg.norm(d), fl.q_WV[i]       # 10 cm jump
        return fl.r_WV[i], quat.multiply(fl.q_WV[i], quat.exp([0.0, 0.0, 0.2]))  # 11 deg yaw

    _, clean, _ = fly(fl, log_from=3.0)
    f, log, res = fly(fl, replace=replace, log_from=3.0)
    assert all(res[i].reason == "outlier" and res[i].nis > P0.pose.chi2_gate for i in bad)
    good_rejected = sum(1 for i, r in res.items() if i not in bad and not r.accepted and r.reason != "init")
    assert good_rejected <= 5
    assert f.counters["outliers"] == len(bad) + good_rejected
    assert np.all(log.status == "ok")
    assert rms(log.e_r) < 1.05 * rms(clean.e_r) + 1e-4
    assert rms(log.e_th) < 1.05 * rms(clean.e_th) + 1e-5


def _final(f):
    s = (f._n - 1) % f._N
    return f._X[s].copy(), f._P[s].copy()


def test_delayed_and_out_of_order_poses_give_the_on_time_estimate():
    kw = dict(seed=8, r_SV=R_SV, q_SV=Q_SV)
    for offset in (0.0, 0.0013):          # poses on IMU stamps, and between two IMU samples
        ref = sd.make_flight(6.0, P0, pose_offset_s=offset, latency_s=0.0, **kw)
        f_ref, _, res_ref = fly(ref, every=10**9)
        x_ref, P_ref = _final(f_ref)
        late = sd.make_flight(6.0, P0, pose_offset_s=offset, latency_s=0.03, **kw)
        f_late, _, res_late = fly(late, every=10**9)
        x_late, P_late = _final(f_late)
        assert f_late.counters["replayed"] > 500
        assert np.allclose(x_late, x_ref, atol=1e-9, rtol=0) and np.allclose(P_late, P_ref, atol=1e-12, rtol=0)
        assert [r.reason for r in res_late.values()] == [r.reason for r in res_ref.values()] or offset
        # out of order: each block of 6 poses delivered in reverse, 60 ms late
        shuffled = sd.make_flight(6.0, P0, pose_offset_s=offset, latency_s=0.06, **kw)
        M = len(shuffled.t_pose)
        # (the two initialising poses keep their order: initialisation is not replayed)
        order = list(range(12)) + [j for b in range(12, M, 6) for j in reversed(range(b, min(b + 6, M)))]
        f_sh, _, _ = fly(shuffled, order=order, every=10**9)
        x_sh, P_sh = _final(f_sh)
        assert np.allclose(x_sh, x_ref, atol=1e-9, rtol=0) and np.allclose(P_sh, P_ref, atol=1e-12, rtol=0)
        assert f_sh.counters["late"] == 0


def test_too_old_and_future_poses():
    fl = sd.make_flight(3.0, P0, seed=9)
    f, _, _ = fly(fl, every=10**9)
    X, P = f._X.copy(), f._P.copy()
    t = f.time_s
    k = len(fl.t_imu) - 1
    res = f.update_pose(t - P0.pose.buffer_s - 0.05, fl.r_WV[-1], fl.q_WV[-1])
    assert res.reason == "too_old" and f.counters["late"] == 1
    res = f.update_pose(t + 0.5, fl.r_WV[-1], fl.q_WV[-1])
    assert res.reason == "future" and f.counters["future"] == 1
    assert np.array_equal(X, f._X) and np.array_equal(P, f._P)
    # a pose slightly ahead of the IMU waits for it and is fused at its stamp
    dt = 1 / P0.imu.rate_hz
    t_next = t + dt
    tr = sd.Trajectory(9)
    r, _, _ = tr.position([t_next])
    q, _ = tr.attitude([t_next])
    res = f.update_pose(t_next, r[0], q[0])
    assert res.accepted and res.reason == "deferred"
    sig_before = np.sqrt(np.diag(f.output(t).P))[:3]
    assert f.propagate(t_next, fl.acc[k], fl.gyro[k])
    assert np.all(np.sqrt(np.diag(f.output(t_next).P))[:3] < sig_before)
    assert f._t_pose == t_next


def test_initialisation_while_moving_and_static():
    fast = sd.make_flight(3.0, P0, seed=11, scale=2.5)
    f = Eskf(P0)
    speeds = np.linalg.norm(fast.v_WS, axis=1)
    for kind, i in fast.events():
        if kind == 0:
            f.propagate(fast.t_imu[i], fast.acc[i], fast.gyro[i])
        else:
            res = f.update_pose(fast.t_pose[i], fast.r_WV[i], fast.q_WV[i])
            if res.reason == "init" and f.initialised:
                k = int(round(f.time_s * P0.imu.rate_hz))
                e = f.output(f.time_s)
                assert speeds[k] > 1.0
                sig_v = np.sqrt(np.diag(e.P)[3:6])
                assert np.all(np.abs(e.v_WS - fast.v_WS[k]) < 3 * sig_v)
                assert np.linalg.norm(e.r_WS - fast.r_WS[k]) < 1e-2
            if f.initialised and fast.t_pose[i] == 0.5:
                e = f.output(f.time_s)
                k = int(round(f.time_s * P0.imu.rate_hz))
                assert np.linalg.norm(e.v_WS - fast.v_WS[k]) < 0.05
    e = f.output(fast.t_imu[-1])
    assert e.status == "ok" and np.linalg.norm(e.r_WS - fast.r_WS[-1]) < 5e-3
    # static vehicle: the gyro bias is observable from the poses alone
    bg = np.array([0.004, -0.003, 0.0025])
    still = sd.make_flight(10.0, P0, seed=12, scale=0.0, b_g0=bg, bias_walk=False)
    f, log, _ = fly(still, log_from=2.0)
    e = f.output(still.t_imu[-1])
    sig = np.sqrt(np.diag(e.P)[9:12])
    assert np.all(sig < 0.5 * P0.init.sigma_bg_rps)
    assert np.all(np.abs(e.b_g - bg) < 3 * sig) and np.linalg.norm(e.b_g - bg) < 0.5 * np.linalg.norm(bg)
    # S_r_V is not observable without rotation: only the tracked point V is accurate
    assert np.all(log.status == "ok") and rms(log.e_rV) < 0.7 * math.sqrt(3) * P0.pose.sigma_r_m
    # with the calibration states fixed (known offset) the body frame is as good as V
    fixed = build(EstimationParams, {"init.estimate_calibration": (False, "test")})
    f, log, _ = fly(still, Eskf(fixed), log_from=2.0)
    assert np.all(log.status == "ok") and rms(log.e_r) < 0.7 * math.sqrt(3) * P0.pose.sigma_r_m
    e = f.output(still.t_imu[-1])
    assert np.array_equal(e.r_SV, np.zeros(3)) and np.array_equal(e.q_SV, [0.0, 0.0, 0.0, 1.0])
    assert np.all(e.P[15:21, :] == 0.0)


def test_mocap_frame_jump_reinitialises_after_consecutive_outliers():
    fl = sd.make_flight(6.0, P0, seed=13)
    jump = np.array([0.5, 0.0, 0.0])
    f, _, res = fly(fl, replace=lambda i: (fl.r_WV[i] + jump, fl.q_WV[i]) if fl.t_pose[i] >= 3.0 else None)
    n_out = P0.pose.reinit_after_outliers
    first = min(i for i in res if fl.t_pose[i] >= 3.0)
    assert [res[first + j].reason for j in range(n_out)] == ["outlier"] * n_out
    assert f.counters["reinit"] == 1
    e = f.output(fl.t_imu[-1])
    assert e.status == "ok" and np.linalg.norm(e.r_WS - (fl.r_WS[-1] + jump)) < 1e-2
