"""The one frames layer (safemav.common.frames) and the quaternion/angle helpers (safemav.common.quat):
ENU/FLU <-> NED/FRD, the row forms against the single-quaternion forms, angle wrapping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from safemav.common import frames, quat
from safemav.common.frames import enu_to_ned, q_enu_flu_to_ned_frd, q_ned_frd_to_enu_flu
from safemav.mavlink import core as MC


def test_frame_conversions():
    # ENU/FLU identity = nose east: NED yaw +90 deg, level
    q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))
    r, p, y = quat.to_euler(q)
    assert abs(r) < 1e-12 and abs(p) < 1e-12 and y == pytest.approx(math.pi / 2)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = quat.normalize(rng.normal(size=4))
        q_nf = q_enu_flu_to_ned_frd(q)
        back = q_ned_frd_to_enu_flu(q_nf)
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12
        # a body vector maps consistently: C_NF (FRD v) = NED (C_EF v)
        v = rng.normal(size=3)
        lhs = quat.to_matrix(q_nf) @ (v * [1, -1, -1])
        rhs = enu_to_ned(quat.to_matrix(q) @ v)
        np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    # positive ENU yaw (CCW from above) is negative NED yaw change
    y1 = quat.to_euler(q_enu_flu_to_ned_frd(quat.from_yaw(0.3)))[2]
    assert y1 == pytest.approx(math.pi / 2 - 0.3)


def test_the_links_and_the_emulator_use_the_one_frames_layer():
    """The MAVLink link, the px4_dds link and the emulator convert through safemav.common.frames, not copies."""
    from safemav.sim import emulator, px4_dds
    assert MC.enu_to_ned is frames.enu_to_ned and MC.frd_to_flu is frames.frd_to_flu
    assert emulator.q_enu_flu_to_ned_frd is frames.q_enu_flu_to_ned_frd and emulator.enu_to_ned is frames.enu_to_ned
    assert px4_dds.q_ned_frd_to_enu_flu is frames.q_ned_frd_to_enu_flu
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(frames.enu_to_ned(v), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frames.flu_to_frd(v), v * frames.FLU_FRD)
    np.testing.assert_array_equal(frames.C_NE @ v, frames.enu_to_ned(v))
    # MAVLink's [w, x, y, z] forms are the same map as the layer's
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_nf = quat.normalize(rng.normal(size=4))
        got = MC.q_enu_flu_from_px4([q_nf[3], q_nf[0], q_nf[1], q_nf[2]])
        np.testing.assert_allclose(got, q_ned_frd_to_enu_flu(q_nf), atol=1e-15)


def test_row_forms_equal_the_single_quaternion_forms():
    rng = np.random.default_rng(7)
    P = rng.normal(size=(30, 4))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    Qr = rng.normal(size=(30, 4))
    Qr /= np.linalg.norm(Qr, axis=1, keepdims=True)
    th = rng.normal(size=(30, 3))
    eul = rng.uniform(-1.2, 1.2, size=(30, 3))
    M = quat.multiply_rows(P, Qr)
    R = quat.to_matrix_rows(P)
    Rn = quat.to_matrix_rows(3.0 * P, normalise=True)
    E = quat.exp_rows(th)
    L = quat.log_rows(P)
    F = quat.from_euler_rows(eul[:, 0], eul[:, 1], eul[:, 2])
    U = quat.to_euler_rows(P)
    C = quat.conjugate_rows(P)
    for i in range(30):
        np.testing.assert_allclose(M[i], quat.multiply(P[i], Qr[i]), atol=1e-14)
        np.testing.assert_allclose(R[i], quat.to_matrix(P[i]), atol=1e-14)
        np.testing.assert_allclose(Rn[i], quat.to_matrix(P[i]), atol=1e-14)
        np.testing.assert_allclose(E[i], quat.exp(th[i]), atol=1e-14)
        np.testing.assert_allclose(quat.exp_rows(L[i]), P[i] if P[i, 3] >= 0 else -P[i], atol=1e-12)
        np.testing.assert_allclose(F[i], quat.from_euler(*eul[i]), atol=1e-14)
        np.testing.assert_allclose(U[i], quat.to_euler(P[i]), atol=1e-12)
        np.testing.assert_allclose(C[i], quat.conjugate(P[i]), atol=0)
    np.testing.assert_allclose(quat.exp_rows(np.zeros(3)), quat.IDENTITY)     # the small-angle branch
    np.testing.assert_allclose(quat.log_rows(quat.IDENTITY), np.zeros(3))


def test_wrap_pi():
    for a in (0.0, 1.0, math.pi - 1e-9, -math.pi, 3 * math.pi + 0.25, -7.5, 1e3):
        w = quat.wrap_pi(a)
        assert -math.pi <= w < math.pi and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9) \
            and math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    a = np.array([[0.0, 4.0], [-4.0, 10.0]])
    np.testing.assert_allclose(quat.wrap_pi_rows(a), [[quat.wrap_pi(x) for x in row] for row in a])
    assert quat.wrap_pi(math.pi) == pytest.approx(-math.pi)
