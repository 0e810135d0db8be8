"""Closed loop of the linear MPC against the pure plant of safemav.mpc.closedloop (model
mismatch: 5 % heavier, 2 % thrust-map error, second-order attitude loop with bias, drag,
disturbance force, measurement noise)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from safemav.common.params import build
from safemav.common.vehicle import G
from safemav.mpc import closedloop as cl
from safemav.mpc.core import LinearMpc
from safemav.mpc.params import MpcParams


@pytest.fixture(scope="module", params=["aabm", "second_order"])
def mpc(request):
    return LinearMpc(build(MpcParams, {"model": (request.param, "test")}))


def test_hover_holds(mpc):
    lg = cl.run(mpc, cl.constant_ref([0.0, 0.0, 1.0]), 20.0, seed=3)
    e = np.abs(lg.errors(10.0))
    assert np.all(lg.status == 0) and np.all(lg.qp_status == 0)
    assert e.max() < 0.01                      # within 1 cm per axis once the integral settled
    assert np.abs(lg.errors(0.0)).max() < 0.10  # the 7 % thrust deficit sags < 10 cm at start


def test_one_metre_step_converges(mpc):
    def step(t):
        r = np.zeros((len(t), 3))
        r[:, 2] = 1.0
        r[:, 0] = np.where(t >= 2.0, 1.0, 0.0)
        r[:, 1] = np.where(t >= 2.0, -1.0, 0.0)
        return r
    lg = cl.run(mpc, step, 10.0, seed=4)
    assert np.all(lg.qp_status == 0)
    final = lg.r_true[lg.t >= 8.0]
    assert np.abs(final - [1.0, -1.0, 1.0]).max() < 0.02
    assert lg.r_true[:, 0].max() < 1.15 and lg.r_true[:, 1].min() > -1.15   # overshoot < 15 %
    assert np.degrees(np.abs(lg.att_true[:, :2]).max()) < 32.0


def test_aabm_wavy_print_path_tracks_within_1p5_cm():
    """Thesis 3.7.2: 10 layers at <= 5 cm/s, per-axis error <= 1.5 cm (goal 0.5 cm)."""
    m = LinearMpc(MpcParams())
    pos, dur, t0 = cl.wavy_print_path(layers=10)
    t = np.arange(0.0, dur, 0.05)
    _, v, _ = cl.derivatives(pos, t)
    assert np.linalg.norm(v, axis=1).max() <= 0.05
    lg = cl.run(m, pos, dur, seed=5)
    e = np.abs(lg.errors(t0))
    print(f"\nAABM print path, 10 layers: max |e| per axis [cm] = {np.round(100 * e.max(0), 3)}, "
          f"rms [cm] = {np.round(100 * np.sqrt((e ** 2).mean(0)), 3)}")
    assert np.all(lg.qp_status == 0)
    assert e.max() <= 0.015
    assert e.max() <= 0.005          # the goal, with this plant mismatch


def test_reference_beyond_envelope_tracked_with_constraint_active_and_feasible():
    """A ramp whose acceleration needs ~28 deg tilt (envelope 20 deg): the QP stays feasible
    every tick, the soft constraint is active in the plans, the vehicle follows as fast as the
    envelope allows and then converges to the end point."""
    m = LinearMpc(MpcParams())
    a = G * math.tan(math.radians(28.0))
    T1 = 0.6

    def ramp(t):
        t = np.asarray(t, float)
        r = np.zeros((len(t), 3))
        r[:, 2] = 1.0
        tt = np.clip(t - 1.0, 0.0, 2 * T1)
        up = np.minimum(tt, T1)
        dn = np.clip(tt - T1, 0.0, T1)
        r[:, 0] = 0.5 * a * up ** 2 + a * T1 * dn - 0.5 * a * dn ** 2
        return r
    lg = cl.run(m, ramp, 9.0, seed=6)
    end = ramp(np.array([10.0]))[0]
    assert np.all(lg.qp_status == 0)
    lim = m.p.envelope.tilt_soft_max_deg
    # the commanded pitch rides the envelope (>= 90 % of it) for several ticks, never the 30 deg
    # hard limit for long, and the real pitch stays below the input limit
    pitch_cmd = np.degrees(lg.u_cmd[:, 1])
    assert np.sum(pitch_cmd > 0.9 * lim) >= 4
    assert np.degrees(np.abs(lg.att_true[:, 1]).max()) < 30.0
    assert abs(lg.r_true[-1, 0] - end[0]) < 0.03
