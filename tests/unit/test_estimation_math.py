"""Estimation core: kernel math identities, trajectory generator, parameters, input rejection."""
import math

import numpy as np
import pytest

from safemav.common import quat
from safemav.common.params import ParamError, build
from safemav.estimation import Eskf, EstimationParams
from safemav.estimation import kernels as K
from safemav.estimation import simdata as sd
from safemav.estimation.core import _prm

RNG = np.random.default_rng(42)
P0 = EstimationParams()


def rand_q(rng, scale=math.pi):
    return quat.exp(rng.uniform(-1, 1, 3) * scale / math.sqrt(3))


def rand_state(rng):
    x = np.zeros(K.NX)
    x[0:3] = rng.normal(size=3)
    x[3:6] = rng.normal(size=3)
    x[6:10] = rand_q(rng)
    x[10:13] = rng.normal(size=3) * 0.02
    x[13:16] = rng.normal(size=3) * 0.2
    x[16:19] = rng.normal(size=3) * 0.1
    x[19:23] = rand_q(rng, 0.3)
    return x


def boxplus(x, dx):
    y = x.copy()
    K.inject(y, dx)
    return y


def boxminus(x1, x0):
    """x1 ⊟ x0 in the 21-dim error order."""
    d = np.empty(K.NE)
    d[0:6] = x1[0:6] - x0[0:6]
    d[6:9] = quat.boxminus(x1[6:10], x0[6:10])
    d[9:18] = x1[10:19] - x0[10:19]
    d[18:21] = quat.boxminus(x1[19:23], x0[19:23])
    return d


def test_numba_quaternions_match_common_quat():
    for _ in range(50):
        p, q = rand_q(RNG), rand_q(RNG)
        th = RNG.uniform(-2, 2, 3)
        assert np.allclose(K.qmul(p, q), quat.multiply(p, q), atol=1e-14)
        assert np.allclose(K.qmat(q), quat.to_matrix(q), atol=1e-14)
        assert np.allclose(K.qexp(th), quat.exp(th), atol=1e-14)
        assert np.allclose(K.qlog(q), quat.log(q), atol=1e-12)
        assert np.allclose(K.skew(th) @ p[:3], np.cross(th, p[:3]), atol=1e-14)


def test_transition_jacobian_matches_numerical_differentiation():
    prm = _prm(P0)
    for _ in range(5):
        x = rand_state(RNG)
        a0, a1 = RNG.normal(size=3) * 3 + [0, 0, 9.81], RNG.normal(size=3) * 3 + [0, 0, 9.81]
        w0, w1 = RNG.normal(size=3), RNG.normal(size=3)
        dt = 0.0025
        xo = np.empty(K.NX)
        F = np.empty((15, 15))
        K.transition(x, a0, w0, a1, w1, dt, prm, xo, F)
        Fn = np.zeros((15, 15))
        eps = 1e-6
        for i in range(15):
            cols = []
            for sgn in (1, -1):
                dx = np.zeros(K.NE)
                dx[i] = sgn * eps
                xp = np.empty(K.NX)
                K.transition(boxplus(x, dx), a0, w0, a1, w1, dt, prm, xp, np.empty((15, 15)))
                cols.append(boxminus(xp, xo)[:15])
            Fn[:, i] = (cols[0] - cols[1]) / (2 * eps)
        # d theta / d b_omega uses J_r(w dt) ~ I: error ~ |w| dt^2 / 2; the rest is exact
        E = np.abs(F - Fn)
        assert E[6:9, 9:12].max() < 1e-5
        E[6:9, 9:12] = 0.0
        assert E.max() < 1e-7, E.max()
        assert abs(F[6, 9] + dt) < 1e-12


def test_transition_integrates_constant_rate_and_acceleration_exactly():
    """Constant body rate and constant world acceleration: closed-form solution."""
    prm = _prm(P0)
    x = rand_state(RNG)
    x[10:16] = 0.0
    w = np.array([0.3, -0.2, 0.5])
    aW = np.array([0.4, -1.0, 0.7])
    dt = 0.01
    q0 = x[6:10]
    q1 = quat.multiply(q0, quat.exp(w * dt))
    f0 = quat.to_matrix(q0).T @ (aW + [0, 0, 9.81])
    f1 = quat.to_matrix(q1).T @ (aW + [0, 0, 9.81])
    xo = np.empty(K.NX)
    K.transition(x, f0, w, f1, w, dt, prm, xo, np.empty((15, 15)))
    assert quat.angle_between(xo[6:10], q1) < 1e-12
    # the specific force is not linear in time in S, but in W it is (nearly): O(dt^3)
    assert np.allclose(xo[3:6], x[3:6] + aW * dt, atol=1e-7)
    assert np.allclose(xo[0:3], x[0:3] + x[3:6] * dt + 0.5 * aW * dt * dt, atol=1e-9)


def test_measurement_jacobian_matches_numerical_differentiation():
    for _ in range(5):
        x = rand_state(RNG)
        y = np.empty(6)
        H = np.empty((6, K.NE))

        def h(xx):
            return xx[0:3] + quat.to_matrix(xx[6:10]) @ xx[16:19], quat.multiply(xx[6:10], xx[19:23])

        zr, zq = h(x)
        K.residual_jacobian(x, zr, zq, y, H)
        assert np.allclose(y, 0.0, atol=1e-12)
        Hn = np.zeros((6, K.NE))
        eps = 1e-6
        for i in range(K.NE):
            ys = []
            for sgn in (1, -1):
                dx = np.zeros(K.NE)
                dx[i] = sgn * eps
                zr, zq = h(boxplus(x, dx))
                K.residual_jacobian(x, zr, zq, y, np.empty((6, K.NE)))
                ys.append(y.copy())
            Hn[:, i] = (ys[0] - ys[1]) / (2 * eps)
        assert np.allclose(H, Hn, atol=1e-7), np.abs(H - Hn).max()


def test_update_is_the_kalman_update_and_keeps_covariance_spd():
    prm = _prm(P0)
    x = rand_state(RNG)
    A = RNG.normal(size=(K.NE, K.NE)) * 0.05
    P = A @ A.T + np.eye(K.NE) * 1e-4
    X = x[None].copy()
    PP = P[None].copy()
    zr = x[0:3] + quat.to_matrix(x[6:10]) @ x[16:19] + [0.01, -0.02, 0.005]
    zq = quat.multiply(quat.multiply(x[6:10], x[19:23]), quat.exp([0.01, 0.0, -0.01]))
    out = np.zeros(1)
    assert K.update(X, PP, 0, zr, zq, prm, 1e9, out) == 1
    y = np.empty(6)
    H = np.empty((6, K.NE))
    K.residual_jacobian(x, zr, zq, y, H)
    R = np.diag([prm[K.P_SR2]] * 3 + [prm[K.P_SQ2]] * 3)
    S = H @ P @ H.T + R
    Kg = P @ H.T @ np.linalg.inv(S)
    assert out[0] == pytest.approx(y @ np.linalg.solve(S, y), rel=1e-9)
    assert np.allclose(PP[0], (np.eye(K.NE) - Kg @ H) @ P, atol=1e-10)
    assert np.allclose(boxminus(X[0], x), Kg @ y, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(PP[0]) > 0)
    # q and -q are the same measurement
    X3, P3 = x[None].copy(), P[None].copy()
    assert K.update(X3, P3, 0, zr, -zq, prm, 1e9, out) == 1
    assert np.allclose(X3, X, atol=1e-12) and np.allclose(P3, PP, atol=1e-12)
    # gate: a small gate rejects and leaves the state untouched
    X2, P2 = x[None].copy(), P[None].copy()
    assert K.update(X2, P2, 0, zr + 1.0, zq, prm, 22.46, out) == 0
    assert np.array_equal(X2[0], x) and np.array_equal(P2[0], P)


def test_trajectory_generator_is_self_consistent():
    tr = sd.Trajectory(seed=3)
    t = np.linspace(0.5, 9.5, 40)
    h = 1e-5
    q, w = tr.attitude(t)
    qp, _ = tr.attitude(t + h)
    qm, _ = tr.attitude(t - h)
    for i in range(len(t)):
        qd = (qp[i] - qm[i]) / (2 * h)
        w_fd = 2 * quat.multiply(quat.conjugate(q[i]), qd)[:3]
        assert np.allclose(w_fd, w[i], atol=1e-7)
    r, v, a = tr.position(t)
    rp, vp, _ = tr.position(t + h)
    rm, vm, _ = tr.position(t - h)
    assert np.allclose((rp - rm) / (2 * h), v, atol=1e-7)
    assert np.allclose((vp - vm) / (2 * h), a, atol=1e-6)
    # noise-free IMU integrated by the filter's own transition stays on the truth
    fl = sd.make_flight(2.0, P0, seed=3, imu_noise=False, pose_noise=False, bias_walk=False)
    prm = _prm(P0)
    x = np.zeros(K.NX)
    x[0:3], x[3:6], x[6:10], x[22] = fl.r_WS[0], fl.v_WS[0], fl.q_WS[0], 1.0
    for k in range(1, len(fl.t_imu)):
        xo = np.empty(K.NX)
        K.transition(x, fl.acc[k - 1], fl.gyro[k - 1], fl.acc[k], fl.gyro[k], 1 / 400, prm, xo,
                     np.empty((15, 15)))
        x = xo
    assert np.linalg.norm(x[0:3] - fl.r_WS[-1]) < 1e-4
    assert quat.angle_between(x[6:10], fl.q_WS[-1]) < 1e-5


def test_parameters_defaults_and_validation():
    p = build(EstimationParams, {})
    assert p.imu.rate_hz == 400.0 and p.gravity_mps2 == 9.81
    with pytest.raises(ParamError, match="lost_s"):
        build(EstimationParams, {"timeouts.lost_s": (0.05, "f.yaml")})
    with pytest.raises(ParamError, match="q_BS"):
        build(EstimationParams, {"extrinsics.q_BS": ([0.0, 0.0, 0.5, 0.5], "f.yaml")})
    with pytest.raises(ParamError, match="imu.gyro_noise_density"):
        build(EstimationParams, {"imu.gyro_noise_density": (-1.0, "f.yaml")})
    with pytest.raises(ParamError, match="exactly 3"):
        build(EstimationParams, {"extrinsics.r_BS_m": ([0.0, 0.0], "f.yaml")})


def _started_filter():
    fl = sd.make_flight(1.0, P0, seed=1)
    f = Eskf(P0)
    sd.run_filter(f, fl)
    return f, fl


def test_bad_inputs_are_rejected_without_touching_the_state():
    f, fl = _started_filter()
    t = f.time_s
    before = f.output(t)
    X, P = f._X.copy(), f._P.copy()
    bad_imu = [
        (math.nan, [0, 0, 9.81], [0, 0, 0]),
        (t + 0.0025, [0, math.nan, 9.81], [0, 0, 0]),
        (t + 0.0025, [0, 0, 9.81], [0, math.inf, 0]),
        (t + 0.0025, [0, 0, 9.81, 0], [0, 0, 0]),
        (t + 0.0025, [0, 0], [0, 0, 0]),
        (t + 0.0025, "abc", [0, 0, 0]),
        (t + 0.0025, [0, 0, 1e4], [0, 0, 0]),          # beyond the accelerometer range
        (t + 0.0025, [0, 0, 9.81], [0, 0, 100.0]),      # beyond the gyro range
        (t, [0, 0, 9.81], [0, 0, 0]),                   # repeated stamp
        (t - 0.01, [0, 0, 9.81], [0, 0, 0]),            # going back in time
        (None, [0, 0, 9.81], [0, 0, 0]),
    ]
    for args in bad_imu:
        assert f.propagate(*args) is False
    assert f.counters["imu_rejected"] == len(bad_imu)
    r, q = fl.r_WV[-1], fl.q_WV[-1]
    bad_pose = [
        (math.nan, r, q), (t, [0, math.nan, 0], q), (t, r, [0, 0, 0, math.inf]), (t, r[:2], q),
        (t, r, q[:3]), (t, r, 2 * q), (t, r, [0, 0, 0, 0]), (t, [1e9, 0, 0], q), ("x", r, q),
    ]
    for args in bad_pose:
        res = f.update_pose(*args)
        assert not res.accepted and res.reason == "invalid"
    assert f.counters["pose_rejected"] == len(bad_pose)
    assert np.array_equal(f._X, X) and np.array_equal(f._P, P)
    after = f.output(t)
    assert np.array_equal(before.r_WB, after.r_WB) and np.array_equal(before.P, after.P)
    # and it keeps working
    assert f.propagate(t + 0.0025, fl.acc[-1], fl.gyro[-1])


def test_warmup_and_reset():
    from safemav.estimation import warmup
    warmup()
    f, _ = _started_filter()
    assert f.initialised
    f.reset()
    assert not f.initialised and f.time_s != f.time_s and f.output(0.0).status == "init"
    assert all(v == 0 for v in f.counters.values())


def test_status_before_initialisation_and_without_imu():
    f = Eskf(P0)
    assert f.output(0.0).status == "init"
    assert f.update_pose(0.0, [0, 0, 1], [0, 0, 0, 1]).reason == "no_imu"
    f.propagate(0.0, [0, 0, 9.81], [0, 0, 0])
    assert f.update_pose(0.0, [0, 0, 1], [0, 0, 0, 1]).reason == "init"
    assert f.output(0.0).status == "init"
    f.propagate(0.01, [0, 0, 9.81], [0, 0, 0])
    assert f.update_pose(0.01, [0, 0, 1], [0, 0, 0, 1]).reason == "init"
    assert f.initialised and f.output(0.01).status == "ok"
    # IMU silent for longer than timeouts.imu_s -> lost
    assert f.output(0.01 + 2 * P0.timeouts.imu_s).status == "lost"


def test_body_output_transforms_and_covariances_match_numerical_jacobians():
    prm = _prm(P0)
    for _ in range(3):
        x = rand_state(RNG)
        q_BS = rand_q(RNG, 0.5)
        r_BS = RNG.normal(size=3) * 0.1
        a, w = RNG.normal(size=3) + [0, 0, 9.81], RNG.normal(size=3)
        A = RNG.normal(size=(K.NE, K.NE)) * 0.01
        P = A @ A.T

        def body(xx):
            out = K.body_output(xx, P, a, w, 0.0, prm, q_BS, r_BS, 0.0)
            return out[3], out[6], out[5], out[7]       # r_WB, q_WB, v_B, w_B

        r_WB, q_WB, v_B, w_B = body(x)
        # frames: B pose from the S pose and T_BS
        C_WS = quat.to_matrix(x[6:10])
        assert np.allclose(r_WB + quat.to_matrix(q_WB) @ r_BS, x[0:3], atol=1e-12)
        assert np.allclose(quat.to_matrix(q_WB) @ quat.to_matrix(q_BS), C_WS, atol=1e-12)
        assert np.allclose(w_B, quat.to_matrix(q_BS) @ (w - x[10:13]), atol=1e-12)
        Jp, Jt = np.zeros((6, K.NE)), np.zeros((6, K.NE))   # numerical d(body)/d(dx)
        eps = 1e-6
        for i in range(K.NE):
            d = np.zeros(K.NE)
            d[i] = eps
            rp, qp, vp, wp = body(boxplus(x, d))
            rm, qm, vm, wm = body(boxplus(x, -d))
            Jp[0:3, i] = (rp - rm) / (2 * eps)
            Jp[3:6, i] = quat.log(quat.multiply(qp, quat.conjugate(qm))) / (2 * eps)   # about W axes
            Jt[0:3, i] = (vp - vm) / (2 * eps)
            Jt[3:6, i] = (wp - wm) / (2 * eps)
        out = K.body_output(x, P, a, w, 0.0, prm, q_BS, r_BS, 0.0)
        assert np.allclose(out[8], Jp @ P @ Jp.T, atol=1e-9)
        # twist: only the lever-arm term (w x r_BS) of v_B is neglected -> exact for r_BS = 0
        assert np.allclose(out[9][3:6, 3:6], (Jt @ P @ Jt.T)[3:6, 3:6], atol=1e-9)
        out0 = K.body_output(x, P, a, w, 0.0, prm, q_BS, np.zeros(3), 0.0)
        Jt0 = np.zeros((6, K.NE))
        for i in range(K.NE):
            d = np.zeros(K.NE)
            d[i] = eps
            o1 = K.body_output(boxplus(x, d), P, a, w, 0.0, prm, q_BS, np.zeros(3), 0.0)
            o2 = K.body_output(boxplus(x, -d), P, a, w, 0.0, prm, q_BS, np.zeros(3), 0.0)
            Jt0[0:3, i] = (o1[5] - o2[5]) / (2 * eps)
            Jt0[3:6, i] = (o1[7] - o2[7]) / (2 * eps)
        assert np.allclose(out0[9], Jt0 @ P @ Jt0.T, atol=1e-9)


def test_imu_clock_reset_restarts_the_time_base_and_keeps_calibration():
    fl = sd.make_flight(6.0, P0, seed=2, r_SV=[0.02, 0.0, -0.01])
    f = Eskf(P0)
    sd.run_filter(f, fl)
    before = f.output(f.time_s)
    n = P0.imu.clock_reset_after
    # a single stale sample is only rejected; a run of them (sensor rebooted) restarts
    assert not f.propagate(0.0, fl.acc[0], fl.gyro[0])
    assert f.initialised and f.counters["clock_resets"] == 0
    for k in range(1, n - 1):
        assert not f.propagate(k * 0.0025, fl.acc[k], fl.gyro[k])
    assert f.propagate((n - 1) * 0.0025, fl.acc[n - 1], fl.gyro[n - 1])   # n-th in a row: restart
    assert f.counters["clock_resets"] == 1 and f.counters["imu_rejected"] == n - 1
    assert not f.initialised and f.output(n * 0.0025).status == "init"
    # the restarted filter re-initialises from poses and kept the learnt S_r_V
    fl2 = sd.make_flight(1.0, P0, seed=3, r_SV=[0.02, 0.0, -0.01])
    at_init = None
    for kind, i in fl2.events():
        if kind == 0 and fl2.t_imu[i] > n * 0.0025:
            f.propagate(fl2.t_imu[i], fl2.acc[i], fl2.gyro[i])
        elif kind == 1 and fl2.t_pose[i] > n * 0.0025:
            f.update_pose(fl2.t_pose[i], fl2.r_WV[i], fl2.q_WV[i])
            if f.initialised and at_init is None:
                at_init = f.output(f.time_s)
    assert np.array_equal(at_init.r_SV, before.r_SV) and np.array_equal(at_init.b_g, before.b_g)
    assert np.allclose(at_init.P[15:21, 15:21], before.P[15:21, 15:21], rtol=1e-12, atol=0)
    assert f.output(f.time_s).status == "ok" and f.counters["reinit"] == 0


def test_imu_gaps_are_counted_and_far_future_poses_rejected_before_init():
    f = Eskf(P0)
    f.propagate(0.0, [0, 0, 9.81], [0, 0, 0])
    assert f.update_pose(1.0, [0, 0, 1], [0, 0, 0, 1]).reason == "future"
    assert f.propagate(0.0025, [0, 0, 9.81], [0, 0, 0])
    f.update_pose(0.0, [0, 0, 1], [0, 0, 0, 1])
    f.update_pose(0.0025, [0, 0, 1], [0, 0, 0, 1])
    assert f.initialised
    assert f.propagate(0.2, [0, 0, 9.81], [0, 0, 0]) and f.counters["imu_gaps"] == 1
    e = f.output(0.2)
    assert np.isfinite(e.P).all() and np.linalg.norm(e.r_WB - [0, 0, 1]) < 1e-2


def test_pending_future_poses_are_bounded():
    f, fl = _started_filter()
    t = f.time_s
    res = [f.update_pose(t + 5e-5 * (i + 1), fl.r_WV[-1], fl.q_WV[-1]).reason for i in range(40)]
    assert res[:32] == ["deferred"] * 32 and res[32:] == ["future"] * 8
    assert f.propagate(t + 0.0025, fl.acc[-1], fl.gyro[-1])
    assert f._pending == [] and f.counters["deferred"] == 32


def test_fuzzed_input_stream_never_raises_or_corrupts_the_state():
    """Random mix of good, late, early, duplicated, out-of-order, outlying and garbage inputs."""
    rng = np.random.default_rng(5)
    fl = sd.make_flight(10.0, P0, seed=21)
    f = Eskf(P0)
    garbage = [None, "x", [1, 2], [math.nan] * 3, [math.inf] * 4, np.zeros((3, 3)), 1e300, -1.0]
    k = 0
    j = 0
    for step in range(6000):
        u = rng.random()
        if u < 0.6 and k < len(fl.t_imu):
            jitter = rng.choice([0.0, 0.0, 0.0, -0.01, -3.0, 1e-12])
            f.propagate(fl.t_imu[k] + jitter, fl.acc[k], fl.gyro[k])
            k += 1
        elif u < 0.8 and j < len(fl.t_pose):
            i = max(0, min(len(fl.t_pose) - 1, j - int(rng.integers(0, 40))))
            r, q = fl.r_WV[i].copy(), fl.q_WV[i].copy()
            if rng.random() < 0.1:
                r += rng.normal(size=3)
            if rng.random() < 0.05:
                q = -q
            f.update_pose(fl.t_pose[i] + rng.choice([0.0, 0.0, 0.004, 0.5, -1.0]), r, q)
            j = min(len(fl.t_pose), j + 1) if fl.t_pose[min(j, len(fl.t_pose) - 1)] <= f.time_s else j
        else:
            g = [garbage[rng.integers(len(garbage))] for _ in range(3)]
            if rng.random() < 0.5:
                assert f.propagate(*g) is False
            else:
                assert not f.update_pose(*g).accepted
        if step % 50 == 0:
            e = f.output(f.time_s if f._n else 0.0)
            for a in (e.r_WB, e.v_WB, e.q_WB, e.w_B, e.pose_cov, e.twist_cov, e.P):
                assert np.isfinite(a).all()
            assert e.status in ("init", "ok", "degraded", "lost")
            if f.initialised:
                assert abs(np.linalg.norm(e.q_WB) - 1) < 1e-9
                assert np.all(np.linalg.eigvalsh(e.P) > -1e-12)
    assert f.initialised and sum(f.counters.values()) > 0
    # and after the abuse, clean data brings it back onto the truth
    t_end = f.time_s
    for kind, i in fl.events():
        if kind == 0 and fl.t_imu[i] > t_end:
            f.propagate(fl.t_imu[i], fl.acc[i], fl.gyro[i])
        elif kind == 1 and fl.t_pose[i] > t_end:
            f.update_pose(fl.t_pose[i], fl.r_WV[i], fl.q_WV[i])
    e = f.output(f.time_s)
    k_end = int(round(f.time_s * P0.imu.rate_hz))
    assert e.status == "ok", f.counters
    rV = e.r_WS + quat.to_matrix(e.q_WS) @ e.r_SV
    assert np.linalg.norm(rV - fl.r_WS[k_end]) < 0.02 and quat.angle_between(e.q_WS, fl.q_WS[k_end]) < 0.03
