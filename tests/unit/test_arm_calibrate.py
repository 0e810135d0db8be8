"""Extrinsics calibration (thesis 5.7): T_BA (eq 5.9) and T_WT (eq 5.11) from noisy synthetic data."""
import json
import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from safemav.arm import calibrate as Cal
from safemav.arm import kinematics as K
from safemav.common import quat


def _rot_angle(A, B):
    return math.degrees(math.acos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1)))


def _arm_data(rng, n=300, mocap_sigma=1e-3, enc_sigma_deg=0.29, th_true=None):
    C_BA = quat.to_matrix(quat.from_euler(math.radians(90.0), math.radians(3.0), math.radians(-88.0)))
    r_BA = np.array([0.02, -0.18, -0.06])
    if th_true is None:
        th_true = rng.uniform(0.1, 1.0, size=(n, 3))
    r_AE_true = K.forward(th_true)
    q_WB = np.array([quat.from_euler(*rng.uniform([-0.6, -0.6, -math.pi], [0.6, 0.6, math.pi])) for _ in range(n)])
    r_WB = rng.uniform([-1, -1, 0.5], [1, 1, 2], size=(n, 3))
    r_WE = np.array([quat.to_matrix(q) @ (C_BA @ a + r_BA) + r for q, a, r in zip(q_WB, r_AE_true, r_WB)])
    r_WE += rng.normal(0, mocap_sigma, size=r_WE.shape)
    th_meas = th_true + rng.normal(0, math.radians(enc_sigma_deg), size=th_true.shape)
    return C_BA, r_BA, q_WB, r_WB, r_WE, th_meas


def test_arm_to_body_transform_recovered_from_noisy_data():
    rng = np.random.default_rng(7)
    C_BA, r_BA, q_WB, r_WB, r_WE, th = _arm_data(rng)
    res = Cal.calibrate_arm(r_WB, q_WB, r_WE, K.forward(th))
    assert _rot_angle(res.C_BA, C_BA) < 0.5
    assert np.linalg.norm(res.r_BA - r_BA) < 2e-3
    assert 1e-3 < res.rms_m < 4e-3                                   # thesis: J ~ 4 mm
    assert np.allclose(quat.to_matrix(res.q_BA), res.C_BA, atol=1e-9)
    # the closed form is the global minimum of eq 5.9: a generic local solver cannot do better
    def resid(x):
        C = quat.to_matrix(quat.exp(x[:3])) @ res.C_BA
        return np.concatenate([quat.to_matrix(q) @ (C @ a + x[3:]) + r - e
                               for q, a, r, e in zip(q_WB, K.forward(th), r_WB, r_WE)])
    ls = least_squares(resid, np.concatenate([[0.01, -0.02, 0.01], res.r_BA + 0.01]))
    assert np.mean(ls.fun.reshape(-1, 3) ** 2) * 3 >= res.J - 1e-12


def test_arm_calibration_exact_without_noise_and_rejects_degenerate_data():
    rng = np.random.default_rng(8)
    C_BA, r_BA, q_WB, r_WB, r_WE, th = _arm_data(rng, n=20, mocap_sigma=0.0, enc_sigma_deg=0.0)
    res = Cal.calibrate_arm(r_WB, q_WB, r_WE, K.forward(th))
    assert np.allclose(res.C_BA, C_BA, atol=1e-9) and np.allclose(res.r_BA, r_BA, atol=1e-9)
    with pytest.raises(ValueError):
        Cal.calibrate_arm(r_WB[:2], q_WB[:2], r_WE[:2], K.forward(th[:2]))
    a = K.forward(np.tile([0.5, 0.5, 0.5], (20, 1)))                # the arm never moved: all r_AE equal
    with pytest.raises(ValueError, match="collinear"):
        Cal.calibrate_arm(r_WB, q_WB, r_WE, a)


def _surface(rng, n=200, sigma=3e-4):
    C_WT = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])     # wall, normal -x_W
    C_WT = C_WT @ Cal.Cx(0.02) @ Cal.Cy(-0.015)
    r_WT = np.array([2.0, 0.3, 1.2])
    uv = rng.uniform(-0.4, 0.4, size=(n, 2))
    pts = r_WT + uv @ C_WT[:, :2].T + rng.normal(0, sigma, size=(n, 1)) * C_WT[:, 2]
    # initial estimate: the true one tilted by ~2°, rotated 5° about the normal and 1 cm off
    C0 = C_WT @ quat.to_matrix(quat.exp([0.03, -0.02, math.radians(5)]))
    r0 = r_WT + np.array([0.01, 0.005, -0.004])
    return C_WT, r_WT, C0, r0, pts


def test_contact_frame_refinement_recovers_the_plane():
    rng = np.random.default_rng(9)
    C_WT, r_WT, C0, r0, pts = _surface(rng)
    res = Cal.calibrate_surface(pts, C0, r0)
    n_true, n_est = C_WT[:, 2], res.C_WT[:, 2]
    assert math.degrees(math.acos(np.clip(n_true @ n_est, -1, 1))) < 0.1
    assert abs((res.r_WT - r_WT) @ n_true) < 3e-4                   # offset along the normal
    assert res.rms_m < 5e-4                                          # thesis: J < 0.5 mm
    # eq 5.10: the rotation about the normal is that of the initial estimate (unobservable)
    x0_in_plane = C0[:, 0] - (C0[:, 0] @ n_est) * n_est
    assert np.degrees(np.arccos(np.clip(res.C_WT[:, 0] @ x0_in_plane / np.linalg.norm(x0_in_plane), -1, 1))) < 0.2
    # and the refinement is of the form T_WT0 [Cx(φ) Cy(θ), (0,0,z)]
    assert np.allclose(res.C_WT, C0 @ Cal.Cx(res.phi) @ Cal.Cy(res.theta))
    assert np.allclose(res.r_WT, r0 + C0 @ [0, 0, res.z])


def test_markley_average_and_synchronisation():
    rng = np.random.default_rng(10)
    q = quat.from_euler(0.3, -0.2, 2.5)
    qs = np.array([quat.multiply(q, quat.exp(rng.normal(0, 0.01, 3))) * rng.choice([-1, 1]) for _ in range(100)])
    r, qa = Cal.average_pose(rng.normal([1, 2, 3], 0.001, size=(100, 3)), qs)
    assert quat.angle_between(qa, q) < 0.005 and np.allclose(r, [1, 2, 3], atol=1e-3)
    v = Cal.synchronise(np.array([0.5, 1.25]), np.array([0.0, 1.0, 2.0]), np.array([[0.0], [1.0], [3.0]]))
    assert np.allclose(v[:, 0], [0.5, 1.5])
    with pytest.raises(ValueError):
        Cal.synchronise(np.array([0.5]), np.array([0.0, 0.0]), np.zeros((2, 1)))


def test_command_line(tmp_path, capsys):
    rng = np.random.default_rng(11)
    # smooth joint motion; the encoders are read at 50 Hz at other instants than the 100 Hz mocap
    t = np.arange(200) * 0.01
    phase = np.array([0.0, 2.1, 4.2])

    def th_of(tt):
        return 0.55 + 0.4 * np.sin(2.0 * tt[:, None] + phase)
    C_BA, r_BA, q_WB, r_WB, r_WE, _ = _arm_data(rng, n=200, th_true=th_of(t))
    t_enc = t[::2] + 0.003
    th_enc = th_of(t_enc)
    f = tmp_path / "arm.npz"
    np.savez(f, r_WB=r_WB[:-2], q_WB=q_WB[:-2], r_WE=r_WE[:-2], t=t[:-2], t_enc=t_enc, theta_enc=th_enc)
    assert Cal.main(["arm", str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert quat.angle_between(np.array(out["q_BA"]), quat.from_matrix(C_BA)) < math.radians(0.5)
    assert np.linalg.norm(np.array(out["r_BA_m"]) - r_BA) < 3e-3
    C_WT, r_WT, C0, r0, pts = _surface(rng)
    q_obj = np.tile(quat.from_matrix(C0), (10, 1))
    f2 = tmp_path / "surf.npz"
    np.savez(f2, r_WT=pts, q_obj=q_obj, r_obj=np.tile(r0, (10, 1)))
    assert Cal.main(["surface", str(f2)]) == 0
    assert "rms_mm" in capsys.readouterr().out
    bad = tmp_path / "bad.npz"
    np.savez(bad, r_WT=pts)
    assert Cal.main(["surface", str(bad)]) == 2
    assert "need q_WT0" in capsys.readouterr().err
