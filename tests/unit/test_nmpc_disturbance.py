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
from safemav.nmpc.node import NmpcNodeParams
from safemav.common.vehicle import G

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def nmpc():
    p = PR.load(NmpcNodeParams, [ROOT / "params/vehicles/hex_bidir.yaml", ROOT / "params/controllers/nmpc.yaml"],
                "nmpc")
    return Nmpc(p)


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
