"""Hybrid MAV-arm NMPC (thesis 5.5-5.6): model terms of eq 5.1-5.4, tracking flag, closed loop."""
import math

import casadi as ca
import numpy as np
import pytest

from safemav.arm import closedloop as CL
from safemav.arm import nmpc as AN
from safemav.common import quat
from safemav.common.vehicle import G

C_WT, R_WT = CL.wall_frame(CL.Scenario())


@pytest.fixture(scope="module")
def nm():
    # deadline far away: a loaded test machine must not turn slow solves into fallbacks (no timed assertions)
    return AN.ArmNmpc(AN.ArmNmpcParams(deadline_ms=1000.0), C_WT, R_WT)


def _xdot(nm, x, u):
    xs, us, ps = ca.SX.sym("x", AN.NX), ca.SX.sym("u", AN.NU), ca.SX.sym("p", AN.NP)
    f = ca.Function("f", [xs, us, ps], [AN.ca_xdot(xs, us, ps)])
    return np.array(f(x, u, nm.P[0])).ravel()


def _facing(nm):
    from safemav.arm import writing as W
    return W.facing_attitude(C_WT, nm.r_BE0)


def test_hover_equilibrium_and_com_displacement_moment(nm):
    q = _facing(nm)
    x = AN.hover_state([1.0, 0.0, 1.5], q)                  # 0.5 m from the wall: no contact
    m_c = nm.p.model.mass_kg + nm.p.model.m_e_kg
    u = np.concatenate([[0, 0, 0, m_c * G], nm.r_AE0])
    assert np.allclose(_xdot(nm, x, u), 0.0, atol=1e-9)     # nominal arm: no CoM moment, no contact
    d_A = np.array([0.03, -0.02, 0.01])
    u2 = u.copy()
    u2[4:7] = nm.r_AE0 + d_A
    wd = _xdot(nm, x, u2)[10:13]
    d_B = nm.C_BA @ d_A
    M_exp = np.cross(d_B, quat.to_matrix(q).T @ np.array([0, 0, -nm.p.model.m_e_kg * G]))   # eq 5.3b
    J = np.array(nm.p.model.inertia_kgm2)
    Jc = J + nm.p.model.m_e_kg * np.array([d_B[1] ** 2 + d_B[2] ** 2, d_B[0] ** 2 + d_B[2] ** 2,
                                           d_B[0] ** 2 + d_B[1] ** 2])
    assert np.allclose(wd, M_exp / Jc, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(M_exp) > 1e-3


def test_contact_spring_along_the_normal(nm):
    q = _facing(nm)
    m_c = nm.p.model.mass_kg + nm.p.model.m_e_kg
    u = np.concatenate([[0, 0, 0, m_c * G], nm.r_AE0])
    x = AN.hover_state([0.0, 0.0, 1.5], q)
    r_WE, r_TE, _ = nm.end_effector(x, u)
    for depth, f_exp in ((0.005, 42.95 * 0.005), (-0.03, 0.0)):
        x1 = x.copy()
        x1[0:3] += C_WT[:, 2] * (-(r_TE[2] + depth))          # put the pen depth into the wall
        _, rte, fc = nm.end_effector(x1, u)
        assert rte[2] == pytest.approx(-depth, abs=1e-12)
        eps = nm.p.model.contact_smoothing_m                 # one-sided softplus of the penetration
        assert fc == pytest.approx(42.95 * (max(depth, 0) + eps * math.log1p(math.exp(-abs(depth) / eps))), rel=1e-9)
        assert fc == pytest.approx(f_exp, abs=3e-4 if depth > 0 else 1e-9)
        acc = _xdot(nm, x1, u)[7:10]
        assert np.allclose(acc, C_WT[:, 2] * fc / m_c, atol=1e-9)   # pushed out along z_T
        if depth > 0:
            wd = _xdot(nm, x1, u)[10:13]
            r_BE = nm.C_BA @ nm.r_AE0 + nm.r_BA
            M = np.cross(r_BE, quat.to_matrix(q).T @ (C_WT[:, 2] * fc))
            assert np.allclose(wd * np.array(nm.p.model.inertia_kgm2), M, atol=1e-9)


def _hover_ref(nm, r_B, q, r_E, track):
    N = nm.N
    return AN.ArmNmpcReference(r_B=np.tile(r_B, (N + 1, 1)), q=np.tile(q, (N + 1, 1)),
                               v_B=np.zeros((N + 1, 3)), w=np.zeros((N + 1, 3)), r_E=np.tile(r_E, (N + 1, 1)),
                               f=np.zeros(N + 1), track_E=np.full(N + 1, float(track)))


def test_tracking_flag_moves_the_arm_not_the_mav(nm):
    q = _facing(nm)
    r_B = np.array([1.0, 0.0, 1.5])
    x = AN.hover_state(r_B, q)
    r_E0 = r_B + quat.to_matrix(q) @ nm.r_BE0
    offset_W = np.array([0.0, 0.02, -0.015])                 # 2.5 cm sideways/down from nominal
    res = {}
    for track in (0, 1):
        nm.reset()
        for _ in range(5):
            sol = nm.solve(x, _hover_ref(nm, r_B, q, r_E0 + offset_W, track))
            assert not sol.fallback, sol.status
        res[track] = sol.u0
    d_arm_B = nm.C_BA @ (res[1][4:7] - nm.r_AE0)
    assert np.linalg.norm(res[0][4:7] - nm.r_AE0) < 1e-3                   # off: arm stays nominal
    assert np.allclose(quat.to_matrix(q) @ d_arm_B, offset_W, atol=3e-3)    # on: the arm reaches
    assert abs(res[1][3] - (nm.p.model.mass_kg + nm.p.model.m_e_kg) * G) < 1.0


def test_bad_inputs_fall_back_without_raising(nm):
    nm.reset()
    q = _facing(nm)
    ref = _hover_ref(nm, [1, 0, 1.5], q, [1.4, 0, 1.4], 1)
    sol = nm.solve(np.full(13, np.nan), ref)
    assert sol.fallback and np.all(np.isfinite(sol.u0))
    bad = _hover_ref(nm, [1, 0, 1.5], q, [1.4, 0, 1.4], 1)
    bad.r_E = bad.r_E[:-1]
    sol = nm.solve(AN.hover_state([1, 0, 1.5], q), bad)
    assert sol.fallback and "r_E" in sol.status
    assert np.all(sol.u0 >= nm.u_min) and np.all(sol.u0 <= nm.u_max)


def test_closed_loop_writing_on_a_wall(nm):
    """First 9 s of "RSS" (approach + R stem in contact) with noise, disturbances, thrust and T_BA
    mismatch: the end effector stays within the ±5 mm goal per contact-frame axis (thesis ±10 mm)."""
    tr = CL.run(CL.Scenario(max_time_s=9.0), controller=nm)
    s = tr.summary
    assert s["contact_ticks"] > 300
    assert max(s["ee_max_abs_mm"]) < 5.0, s
    assert s["contact_lost_ticks"] == 0
    assert abs(s["force_mean_n"] - s["force_ref_n"]) < 0.1
    # the MAV itself is much less accurate than the end effector (thesis 5.9.1)
    assert max(s["mav_max_abs_mm"]) > 2 * max(s["ee_max_abs_mm"])
    assert s["fallbacks"] < 0.05 * s["ticks"]
