"""Offset-free NMPC (issue 19): the disturbance observer and the NMPC that takes its estimate.

Against the pure-numpy closed loop of safemav.nmpc.closedloop (RK4 plant at 1 kHz, 30 ms motor lag),
plants that are not the controller's model: +15 % mass, a 2 N side force (wind), a 0.2 N m pitch moment
(a ~1 cm CoM offset). The thesis NMPC keeps a steady offset of 7-30 cm there (the check can fail);
with the observer the offset is gone and the thesis step (2 m + 180 deg yaw) still settles in < 2.5 s.
"""
import dataclasses

import numpy as np
import pytest

from safemav.common import params as PR
from safemav.nmpc import closedloop as CL
from safemav.nmpc.core import Nmpc, tilt_for_force
from safemav.nmpc.disturbance import DisturbanceObserver, DisturbanceParams
from safemav.nmpc.params import NmpcNodeParams
from safemav.common.vehicle import G

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def nmpc():
    p = PR.load(NmpcNodeParams, [ROOT / "params/vehicles/hex_bidir.yaml", ROOT / "params/controllers/nmpc.yaml"],
                "nmpc")
    # the wall-clock deadline is the node's business: on a loaded machine a slow solve would fall back here
    # and fail a test about control (as test_nmpc_core does)
    return Nmpc(dataclasses.replace(p, deadline_ms=1000.0))


def _observer(nm):
    v = nm.p.vehicle
    return DisturbanceObserver(nm.p.disturbance, v.mass_kg, v.inertia_kgm2)


def test_observer_finds_a_constant_force_and_moment_from_velocities_and_rates():
    """Open loop, exact model: hover thrust, a constant world force and body moment act on the body."""
    m, J = 1.871, np.array([0.032, 0.034, 0.062])
    f_true, m_true = np.array([1.5, -0.8, -2.0]), np.array([0.05, -0.1, 0.02])
    obs = DisturbanceObserver(dataclasses.replace(DisturbanceParams(), tau_u_s=0.0), m, J)
    rng = np.random.default_rng(3)
    v, w = np.zeros(3), np.zeros(3)
    u = np.array([0.0, 0.0, 0.0, m * G])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    dt = 0.01
    for k in range(300):
        v = v + dt * f_true / m                               # thrust balances gravity: only f acts
        w = w + dt * (m_true - np.cross(w, J * w)) / J
        obs.update(k * dt, v + rng.normal(0, 0.005, 3), w + rng.normal(0, 0.005, 3), q, u)
    np.testing.assert_allclose(obs.f_W, f_true, atol=0.1)
    np.testing.assert_allclose(obs.m_B, m_true, atol=0.01)


def test_observer_holds_on_the_ground_and_clips():
    obs = DisturbanceObserver(DisturbanceParams(f_max_n=2.0), 1.871, [0.032, 0.034, 0.062])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for k in range(200):                                       # landed, motors idle: the ground holds it
        obs.update(0.01 * k, np.zeros(3), np.zeros(3), q, np.zeros(4), airborne=False)
    assert not obs.f_W.any() and not obs.m_B.any()
    v = np.zeros(3)
    u_hover = np.array([0.0, 0.0, 0.0, 1.871 * G])
    for k in range(200, 600):                 # in the air, hover thrust commanded, yet it falls: f = -m g
        v = v + np.array([0.0, 0.0, -G]) * 0.01
        obs.update(0.01 * k, v, np.zeros(3), q, u_hover)
    assert obs.f_W[2] == pytest.approx(-2.0)                   # clipped at f_max_n, not -18 N
    obs.reset()
    assert not obs.f_W.any() and not obs.initialised


def test_observer_restarts_from_a_kept_force():
    """At a motor failure the NMPC node keeps the force from before it (a payload does not change when a
    motor stops): reset(f_W=...) starts from that force, clipped, with the moment zero; fed data that the
    force explains, it stays there."""
    m, J = 1.871, np.array([0.032, 0.034, 0.062])
    obs = DisturbanceObserver(dataclasses.replace(DisturbanceParams(f_max_n=6.0), tau_u_s=0.0), m, J)
    obs.reset(f_W=[0.5, -0.2, -3.8])
    np.testing.assert_allclose(obs.f_W, [0.5, -0.2, -3.8])
    assert not obs.m_B.any()
    q, u = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, m * G])
    v = np.zeros(3)
    for k in range(200):
        v = v + 0.01 * np.array([0.5, -0.2, -3.8]) / m
        obs.update(0.01 * k, v, np.zeros(3), q, u)
    np.testing.assert_allclose(obs.f_W, [0.5, -0.2, -3.8], atol=0.1)
    obs.reset(f_W=[0.0, 0.0, -20.0])
    assert obs.f_W[2] == -6.0                                  # clipped as every estimate


def test_tilted_reference_balances_the_force():
    q = np.tile([0.0, 0.0, np.sin(0.3), np.cos(0.3)], (3, 1))   # yawed 0.6 rad
    T = np.full(3, 18.0)
    f = np.array([2.0, -1.0, -3.0])
    q2, T2 = tilt_for_force(q, T, f)
    for qq, tt in zip(q2, T2):
        x, y, z, w = qq
        zb = np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])
        np.testing.assert_allclose(tt * zb + f, T[0] * np.array([0, 0, 1.0]), atol=1e-9)  # forces balance
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        assert abs(yaw - 0.6) < 0.05                           # smallest rotation: yaw kept


CASES = {
    "mass +15 %": dict(mass_kg=1.15 * 1.871),
    "thrust coefficients -15 %": dict(thrust_scale=0.85),
    "2 N side force": dict(f_dist_W=np.array([2.0, 0.0, 0.0])),
    "0.2 N m pitch moment (CoM ~1 cm off)": dict(m_dist_B=np.array([0.0, 0.2, 0.0])),
}


@pytest.mark.parametrize("case", list(CASES))
def test_hover_is_offset_free_with_the_observer(nmpc, case):
    sc = CL.Scenario(r_start=(0, 0, 2), r_goal=(0, 0, 2), yaw_goal=0.0, t_step_s=100, duration_s=5.0)
    offsets = {}
    for with_obs in (False, True):
        nmpc.reset()
        nmpc.set_disturbance(np.zeros(3), np.zeros(3))
        tr = CL.run(nmpc, sc, CL.Plant(tau_u_s=0.03, **CASES[case]), observer=_observer(nmpc) if with_obs else None)
        offsets[with_obs] = float(np.linalg.norm(tr.x[-100:, 0:3].mean(axis=0) - [0, 0, 2]))
        assert not tr.fallback.any()
    assert offsets[False] > 0.05, offsets                      # the thesis NMPC: a steady offset
    assert offsets[True] < 0.005, offsets                      # with the observer: none (5 mm target)
    nmpc.set_disturbance(np.zeros(3), np.zeros(3))


@pytest.mark.parametrize("case", ["nominal", "mass +15 %", "0.2 N m pitch moment (CoM ~1 cm off)"])
def test_thesis_step_still_settles_with_the_observer(nmpc, case):
    nmpc.reset()
    nmpc.set_disturbance(np.zeros(3), np.zeros(3))
    sc = CL.Scenario(duration_s=6.0, t_step_s=2.0)
    tr = CL.run(nmpc, sc, CL.Plant(tau_u_s=0.03, **CASES.get(case, {})), observer=_observer(nmpc))
    assert tr.settled and tr.settle_time_s < 2.5, tr.settle_time_s
    assert tr.pos_err[-1] < 0.01 and not tr.fallback.any()
    nmpc.set_disturbance(np.zeros(3), np.zeros(3))


def test_delay_compensation_predicts_the_state_under_the_command_in_force():
    """safemav.nmpc.model.predict: constant inputs over tau, against the closed forms."""
    from safemav.nmpc.model import predict
    m, J = 1.871, np.array([0.032, 0.034, 0.062])
    x = np.zeros(13)
    x[6] = 1.0
    x[0:3] = [1.0, 2.0, 3.0]
    x[7:10] = [0.5, 0.0, -0.2]
    u = np.array([0.0, 0.0, 0.0, 1.2 * m * G])               # 0.2 g up
    tau = 0.006
    xp = predict(x, u, tau, m, J)
    np.testing.assert_allclose(xp[7:10], x[7:10] + [0, 0, 0.2 * G * tau], atol=1e-12)
    np.testing.assert_allclose(xp[0:3], x[0:3] + x[7:10] * tau + 0.5 * np.array([0, 0, 0.2 * G]) * tau ** 2,
                               atol=1e-12)
    # a roll moment spins it up: w = M / J tau; and a world force adds f / m tau
    xp = predict(x, np.array([0.1, 0.0, 0.0, m * G]), tau, m, J, f_W=np.array([0.0, 1.0, 0.0]))
    assert xp[10] == pytest.approx(0.1 / J[0] * tau, rel=1e-6)
    assert xp[8] == pytest.approx(1.0 / m * tau, rel=1e-3)
    np.testing.assert_array_equal(predict(x, u, 0.0, m, J), x)


class _ArrayObserver:
    """The observer as first written (numpy arrays per axis): what DisturbanceObserver must equal."""

    def __init__(self, p, mass_kg, inertia_kgm2):
        self.p, self.m = p, float(mass_kg)
        J = np.asarray(inertia_kgm2, dtype=float)
        self.J = np.diag(J) if J.ndim == 1 else J
        self.J_diag = np.diag(self.J).copy()
        self.x = np.zeros((6, 2))
        self.P = np.tile(np.diag([1.0, 1.0]), (6, 1, 1))
        self.P[:3, 1, 1] = (0.5 * p.f_max_n) ** 2
        self.P[3:, 1, 1] = (0.5 * p.m_max_nm) ** 2
        self.u_eff, self.t, self.initialised = None, None, False

    update = None


def _array_update(self, t_s, v_W, w_B, q_WB, u_cmd, airborne=True):
    """One step at time t_s (s) with the measured v_W (m/s), w_B (rad/s), q_WB [x,y,z,w] and the
    command [M_B (N m), T (N)] in force since the last call. Returns (f_W N, m_B N m)."""
    v = np.asarray(v_W, dtype=float)
    w = np.asarray(w_B, dtype=float)
    u = np.asarray(u_cmd, dtype=float)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w)) and np.all(np.isfinite(u))
            and np.all(np.isfinite(q_WB))):
        return self.x[:3, 1].copy(), self.x[3:, 1].copy()
    p = self.p
    if self.t is None or not airborne or t_s <= self.t or t_s - self.t > 0.5:
        # first sample, on the ground or after a gap: re-anchor the measured states, keep the
        # disturbances (held on the ground, as they were in the air)
        self.t = t_s
        self.x[:3, 0], self.x[3:, 0] = v, w
        self.u_eff = u.copy()
        return self.x[:3, 1].copy(), self.x[3:, 1].copy()
    dt = t_s - self.t
    self.t = t_s
    # the produced wrench lags the command (motors); the command held over dt
    a_lag = 1.0 if p.tau_u_s <= 0 else 1.0 - np.exp(-dt / p.tau_u_s)
    self.u_eff = self.u_eff + a_lag * (u - self.u_eff)
    M, T = self.u_eff[0:3], self.u_eff[3]
    qx, qy, qz, qw = (float(c) for c in q_WB)
    z_B = np.array([2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy)])
    a_known = z_B * (T / self.m) - np.array([0.0, 0.0, G])              # m/s^2, world
    wp = self.x[3:, 0]
    wdot_known = np.linalg.solve(self.J, M - np.cross(wp, self.J @ wp))  # rad/s^2, body
    # predict: [y, d] -> [y + dt (known + d / k), d], k = m (force) or J_ii (moment)
    k = np.concatenate([np.full(3, self.m), self.J_diag])
    known = np.concatenate([a_known, wdot_known])
    b = dt / k
    self.x[:, 0] += dt * known + b * self.x[:, 1]
    q_d = np.concatenate([np.full(3, p.sigma_f_n ** 2), np.full(3, p.sigma_m_nm ** 2)]) * dt
    P = self.P
    P00, P01, P11 = P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]
    n00 = P00 + 2 * b * P01 + b * b * P11
    n01 = P01 + b * P11
    n11 = P11 + q_d
    # update with the measured velocity / rate
    r = np.concatenate([np.full(3, p.sigma_v_mps ** 2), np.full(3, p.sigma_w_radps ** 2)])
    S = n00 + r
    K0, K1 = n00 / S, n01 / S
    e = np.concatenate([v, w]) - self.x[:, 0]
    self.x[:, 0] += K0 * e
    self.x[:, 1] += K1 * e
    P[:, 0, 0] = (1 - K0) * n00
    P[:, 0, 1] = P[:, 1, 0] = (1 - K0) * n01
    P[:, 1, 1] = n11 - K1 * n01
    np.clip(self.x[:3, 1], -p.f_max_n, p.f_max_n, out=self.x[:3, 1])
    np.clip(self.x[3:, 1], -p.m_max_nm, p.m_max_nm, out=self.x[3:, 1])
    self.initialised = True
    return self.x[:3, 1].copy(), self.x[3:, 1].copy()


_ArrayObserver.update = _array_update


@pytest.mark.parametrize("inertia", [[0.02, 0.025, 0.04], [[0.02, 0.001, -0.0005], [0.001, 0.025, 0.0008],
                                                           [-0.0005, 0.0008, 0.04]]])
def test_observer_equals_the_array_form(inertia):
    p = DisturbanceParams(f_max_n=3.0)
    a, b = DisturbanceObserver(p, 2.1, inertia), _ArrayObserver(p, 2.1, inertia)
    rng = np.random.default_rng(5)
    t = 0.0
    for k in range(600):
        t += 0.01 if k != 300 else 0.7                              # one gap: both re-anchor
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v, w, u = rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3), np.concatenate([rng.normal(0, 0.1, 3), [21.0 + k * 0.01]])
        airborne = not (100 <= k < 120)
        fa, ma = a.update(t, v, w, q, u, airborne)
        fb, mb = b.update(t, v, w, q, u, airborne)
        np.testing.assert_allclose(fa, fb, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ma, mb, rtol=0, atol=1e-12)
    assert np.abs(fa).max() > 0.1                                  # it did learn something


def _tilt_for_force_arrays(q, T, f_W):
    """tilt_for_force as first written, in numpy arrays: what the kernel must equal."""
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    z = np.stack([2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy)], axis=1)
    t = T[:, None] * z - f_W[None, :]
    Tn = np.linalg.norm(t, axis=1)
    n = t / np.maximum(Tn, 1e-9)[:, None]
    a = np.cross(z, n)
    s = np.linalg.norm(a, axis=1)
    half = 0.5 * np.arctan2(s, np.sum(z * n, axis=1))
    k = np.where(s > 1e-12, np.sin(half) / np.maximum(s, 1e-12), 0.5)
    p = np.concatenate([a * k[:, None], np.cos(half)[:, None]], axis=1)
    px, py, pz, pw = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    out = np.stack([pw * qx + px * qw + py * qz - pz * qy, pw * qy - px * qz + py * qw + pz * qx,
                    pw * qz + px * qy - py * qx + pz * qw, pw * qw - px * qx - py * qy - pz * qz], axis=1)
    return out, Tn


@pytest.mark.parametrize("f_W", [[0.0, 0.0, 0.0], [0.5, -0.2, -2.0], [30.0, 0.0, 0.0], [0.0, 0.0, 19.62]])
def test_tilt_kernel_equals_the_array_form(f_W):
    rng = np.random.default_rng(11)
    q = rng.normal(size=(51, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[0] = [0.0, 0.0, 0.0, 1.0]                         # level: z_B parallel to a vertical force
    T = rng.uniform(0.0, 40.0, 51)
    T[0] = 19.62
    got_q, got_T = tilt_for_force(q, T, np.array(f_W))
    want_q, want_T = _tilt_for_force_arrays(q, T, np.array(f_W))
    np.testing.assert_allclose(got_q, want_q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_T, want_T, rtol=0, atol=1e-12)

