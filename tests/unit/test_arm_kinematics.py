"""Delta arm kinematics (thesis 2.3): FK∘IK identity, impossible solutions, reprojection, servos."""

import numpy as np
import pytest

from safemav.arm import kinematics as K
from safemav.common import params as P

PAR = K.DeltaParams()
G = PAR.geometry


@pytest.fixture(scope="module")
def cloud():
    pts, _ = K.workspace_grid(PAR, 0.01, use_safe_zone=True)
    return pts


@pytest.fixture(scope="module")
def reproj():
    return K.Reprojector(PAR)


def test_fk_satisfies_sphere_equations_and_is_below_base():
    rng = np.random.default_rng(1)
    th = rng.uniform(PAR.limits.theta_min_rad, PAR.limits.theta_max_rad, size=(500, 3))
    e = K.forward(th, G)
    assert np.all(np.isfinite(e))
    J = K.sphere_centres(th, G)                                  # eq 2.10
    d = np.linalg.norm(e[:, None, :] - J, axis=-1)               # eq 2.11
    assert np.allclose(d, G.l_m, atol=1e-12)
    assert np.all(e[:, 2] < 0)                                  # the above-base solution is eliminated


def test_fk_of_ik_is_identity_over_the_workspace(cloud):
    rng = np.random.default_rng(2)
    p = cloud + rng.uniform(-0.005, 0.005, size=cloud.shape)     # random points in every cell
    ik = K.inverse(p, PAR)
    assert ik.ok.mean() > 0.9
    q = p[ik.ok]
    back = K.forward(ik.theta[ik.ok], G)
    assert np.max(np.abs(back - q)) < 1e-10
    th = ik.theta[ik.ok]
    assert np.all(th >= PAR.limits.theta_min_rad) and np.all(th <= PAR.limits.theta_max_rad)


def test_ik_of_fk_recovers_the_joint_angles_for_elbow_out_configurations():
    rng = np.random.default_rng(3)
    th = rng.uniform(0.0, 1.2, size=(300, 3))
    e = K.forward(th, G)
    ik = K.inverse(e, PAR, use_safe_zone=False)
    ok = ik.ok
    assert ok.mean() > 0.8
    assert np.max(np.abs(ik.theta[ok] - th[ok])) < 1e-9


def test_ik_rejects_unreachable_points():
    far = np.array([[0.0, 0.0, -0.40], [0.30, 0.0, -0.15], [0.0, 0.0, -0.01], [0.2, 0.2, -0.2]])
    ik = K.inverse(far, PAR, use_safe_zone=False)
    assert not ik.ok.any()
    assert np.all(np.isnan(ik.theta))
    assert ik.reason[0] == 1 and ik.reason[1] == 1              # out of reach of the rods
    # the mirrored (above-base) solution of a reachable point is mechanically impossible
    e = K.forward(np.array([0.4, 0.5, 0.6]), G)
    assert K.reachable(e, PAR)
    assert not K.reachable(e * np.array([1, 1, -1]), PAR, use_safe_zone=False)
    # NaN input is rejected, not propagated as a solution
    assert not K.inverse(np.array([np.nan, 0, -0.2]), PAR).ok


def test_joint_limits_cut_the_workspace():
    base = K.workspace_volume(PAR, 0.01)
    wide = K.DeltaParams(limits=K.JointLimits(theta_min_rad=-1.5, theta_max_rad=3.0,
                                              elbow_cone_rad=1.5707, effector_cone_rad=1.5707))
    wider = K.workspace_volume(wide, 0.01)
    assert 1e-3 < base < wider
    # a point reachable only with the link past the up-limit
    pts, _ = K.workspace_grid(wide, 0.01)
    th = K.inverse(pts, wide).theta
    idx = np.where(np.any(th < PAR.limits.theta_min_rad, axis=1) & ~np.any(th > 0.2, axis=1))[0]
    assert len(idx) > 0
    assert not K.reachable(pts[idx[0]], PAR, use_safe_zone=False)


def test_reprojection_lands_on_the_boundary_and_is_nearest(reproj, cloud):
    rng = np.random.default_rng(4)
    cmds = [np.array([0.2, 0.0, -0.2]), np.array([0.0, 0.0, -0.05]), np.array([0.0, 0.0, -0.35]),
            np.array([0.05, 0.1, -0.12])]
    for _ in range(4):
        c = rng.uniform([-0.25, -0.25, -0.32], [0.25, 0.25, 0.0])
        if not K.reachable(c, PAR):
            cmds.append(c)
    for c in cmds:
        p, th, projected = reproj.project(c)
        assert projected
        assert K.reachable(p, PAR)                                    # feasible
        assert np.allclose(K.forward(th, G), p, atol=1e-9)
        d = np.linalg.norm(p - c)
        u = (c - p) / d
        assert not K.reachable(p + 1e-3 * u, PAR)                      # on the boundary
        # nearest: no feasible point (dense local sampling + the whole 1 cm cloud) is closer
        local = p + rng.uniform(-0.02, 0.02, size=(20000, 3))
        feas = np.concatenate([local[K.reachable(local, PAR)], cloud])
        dmin = np.min(np.linalg.norm(feas - c, axis=1))
        assert dmin >= d - 5e-4, (c, p, d, dmin)


def test_feasible_commands_pass_unchanged_and_nan_goes_to_nominal(reproj):
    p0 = K.nominal_position(PAR)
    c = p0 + np.array([0.01, -0.02, 0.01])
    p, th, projected = reproj.project(c)
    assert not projected and np.array_equal(p, c)
    p, th, projected = reproj.project(np.array([np.nan, 0.0, 0.0]))
    assert projected and np.allclose(p, p0)


def test_servo_units_round_trip_clip_and_speed_limit():
    s = PAR.servo
    th = np.array([-0.5, 0.0, 1.2])
    u = K.joint_to_units(th, s)
    assert u.dtype.kind == "i" and u[1] == 512
    assert np.all(np.abs(K.units_to_joint(u, s) - th) <= 0.5 * s.rad_per_unit + 1e-12)
    assert list(K.joint_to_units([10.0, -10.0, 0.0], s)) == [1023, 0, 512]
    rev = K.ServoParams(direction=[-1, 1, 1])
    assert K.joint_to_units([0.3, 0, 0], rev)[0] < 512
    lim = K.rate_limit([0.0, 0.0, 0.0], [1.0, -1.0, 0.001], 0.01, 6.0)
    assert np.allclose(lim, [0.06, -0.06, 0.001])
    assert K.speed_units(1.0) < K.speed_units(6.0) <= 1023


def test_arm_command_is_rate_limited_and_reprojected():
    arm = K.DeltaArm(PAR)
    th0 = arm.theta.copy()
    cmd = arm.command([0.3, 0.0, -0.2], 0.01)                           # infeasible, far away
    assert cmd.projected and K.reachable(cmd.p_AE, PAR)
    assert np.max(np.abs(cmd.theta - th0)) <= PAR.servo.max_speed_radps * 0.01 + 1e-12
    for _ in range(200):
        cmd = arm.command(cmd.p_AE, 0.01)
    assert np.allclose(K.forward(cmd.theta, G), cmd.p_AE, atol=1e-9)


def test_parameters_validated():
    with pytest.raises(P.ParamError):
        P.build(K.DeltaParams, {"limits.theta_min_rad": (0.5, "f.yaml"), "limits.theta_max_rad": (0.2, "f.yaml")})
    with pytest.raises(P.ParamError):
        P.build(K.DeltaParams, {"geometry.l_m": (-1.0, "f.yaml")})
    assert P.build(K.DeltaParams, {}).geometry.l_m == 0.202


def test_scalar_fast_path_agrees_with_vectorised_ik(reproj):
    rng = np.random.default_rng(5)
    pts = rng.uniform([-0.2, -0.2, -0.3], [0.2, 0.2, 0.0], size=(3000, 3))
    ok = K.reachable(pts, PAR)
    assert 0.05 < ok.mean() < 0.95
    fast = np.array([reproj.feasible(p) for p in pts])
    assert np.array_equal(ok, fast)
