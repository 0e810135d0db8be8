"""Linear MPC core: model (eq 3.1-3.10), condensing (3.15), soft-constrained QP (3.17-3.19),
solver, outputs, fallbacks, thrust model (Fig 3.4)."""
from __future__ import annotations

import math

import daqp
import numpy as np
import pytest

from safemav.common import quat
from safemav.common.params import ParamError, build
from safemav.common.vehicle import G
from safemav.mpc import core
from safemav.mpc.core import LinearMpc, MpcReference, MpcState
from safemav.mpc.model import build_axis, condense, discretize, full_continuous, monolithic_qp
from safemav.mpc.params import MpcParams
from safemav.mpc.qp import gi_solve_dense


@pytest.fixture(scope="module")
def mpc_aabm():
    return LinearMpc(MpcParams())


@pytest.fixture(scope="module")
def mpc_2nd():
    return LinearMpc(build(MpcParams, {"model": ("second_order", "test")}))


def level_state(r=(0, 0, 1.0), v=(0, 0, 0), yaw=0.0):
    return MpcState(np.array(r, float), np.array(v, float), quat.from_yaw(yaw), np.zeros(3))


# ---------------------------------------------------------------- model
@pytest.mark.parametrize("model", ["second_order", "aabm"])
def test_model_structure_and_zoh(model):
    p = build(MpcParams, {"model": (model, "t")})
    A, B = full_continuous(p)
    nx = 10 if model == "second_order" else 8
    assert A.shape == (nx, nx) and B.shape == (nx, 3)
    # eq 3.3: x acceleration = g theta - c_x xdot ; y: -g phi ; z: T^r - c_z zdot
    ia = 4 if model == "second_order" else 3
    assert A[1, 2] == pytest.approx(G) and A[1, 1] == pytest.approx(-p.coeffs.c_x)
    assert A[ia + 1, ia + 2] == pytest.approx(-G)
    assert B[-1, 2] == 1.0 and A[-1, -1] == pytest.approx(-p.coeffs.c_z)
    # ZOH (eq 3.10) against a fine RK4 integration with a held input
    dt = p.dt_s
    Ad, Bd = discretize(A, B, dt)
    rng = np.random.default_rng(0)
    x0, u = rng.normal(size=nx), rng.normal(size=3)
    x = x0.copy()
    h = dt / 400
    f = lambda x: A @ x + B @ u
    for _ in range(400):
        k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(Ad @ x0 + Bd @ u, x, atol=1e-9)


def test_condensed_prediction_matches_recursion():
    p = MpcParams()
    a = build_axis(p, "lon")
    rng = np.random.default_rng(1)
    x0, U = rng.normal(size=a.na), rng.normal(size=a.N)
    X = a.Phi @ x0 + a.Gam @ U
    x = x0.copy()
    for k in range(a.N):
        x = a.Ad @ x + a.Bd[:, 0] * U[k]
        assert np.allclose(X[k * a.na:(k + 1) * a.na], x)
    Phi, Gam = condense(a.Ad, a.Bd, 3)
    assert np.allclose(Gam[2 * a.na:, :], np.hstack([a.Ad @ a.Ad @ a.Bd, a.Ad @ a.Bd, a.Bd]))


# ---------------------------------------------------------------- solver
def test_goldfarb_idnani_matches_daqp_on_random_qps():
    rng = np.random.default_rng(2)
    for trial in range(150):
        n, m = int(rng.integers(2, 25)), int(rng.integers(1, 40))
        M = rng.normal(size=(n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        g = rng.normal(size=n) * 5
        C = np.vstack([rng.normal(size=(m, n)), np.eye(n), -np.eye(n)])
        b = np.concatenate([np.minimum(rng.normal(size=m) - 0.5, 0.0), -np.ones(2 * n)])
        x, st, act, u, it = gi_solve_dense(H, g, C, b)
        xd, _, ex, _ = daqp.solve(H, g, -C, -b, np.full(len(b), -1e30))
        assert st == 0 and ex == 1
        assert np.allclose(x, xd, atol=1e-6)
        assert np.all(C @ x - b >= -1e-7) and np.all(u >= -1e-10)


def _axis_qps(mpc):
    """(H, g, C, b) of each axis QP as the kernel built them in the last solve."""
    out = []
    for j, a in enumerate(mpc.axes):
        w = mpc._buf.work
        out.append((a.H, w[0][j, :a.n].copy(), a.C, w[1][j, :a.m].copy(), w[2][j, :a.n].copy()))
    return out


@pytest.mark.parametrize("target", [(0.3, -0.2, 1.2), (6.0, -4.0, 3.0)])
def test_per_axis_split_equals_monolithic_qp_of_eq_3_19(mpc_2nd, target):
    """The block-diagonal QP of eq 3.19 solved in one piece by daqp has the same optimum."""
    m = mpc_2nd
    m.reset()
    st = MpcState(np.array([0.0, 0.0, 1.0]), np.array([0.4, -0.3, 0.1]),
                  quat.from_euler(0.05, -0.08, 0.7), np.array([0.1, -0.2, 0.0]))
    out = m.solve(st, MpcReference(np.array(target)))
    assert out.status == core.OK
    qps = _axis_qps(m)
    H, g, C, b = monolithic_qp(m.axes, [q[1] for q in qps], [q[3] for q in qps])
    xd, _, ex, _ = daqp.solve(H, g, -C, -b, np.full(len(b), -1e30))
    assert ex == 1
    ours = np.concatenate([q[4] for q in qps])
    assert np.allclose(ours, xd, atol=1e-5 * max(1.0, np.abs(xd).max()))
    if target[0] > 1:  # the big step saturates inputs and activates the tilt constraint
        assert np.isclose(np.abs(out.u_N[:, :2]).max(), math.radians(30.0), atol=1e-6)


def test_soft_tilt_constraint_exact_when_feasible(mpc_aabm):
    """A 5 m step wants more tilt than 20 deg: the plan rides the envelope without violating it."""
    m = mpc_aabm
    m.reset()
    out = m.solve(level_state(), MpcReference(np.array([5.0, 0.0, 1.0])))
    assert out.ok
    pitch_pred = out.predicted_x_N[:, 2]
    lim = math.radians(m.p.envelope.tilt_soft_max_deg)
    assert pitch_pred.max() == pytest.approx(lim, abs=1e-6)     # active
    assert out.slack_max < 1e-6                                  # and not violated


def test_soft_constraint_violated_not_infeasible_when_state_outside(mpc_2nd):
    """Starting at 35 deg pitch with a large pitch rate (outside the envelope): a hard state
    constraint would make the QP infeasible; the slacks keep it solvable."""
    m = mpc_2nd
    m.reset()
    st = MpcState(np.zeros(3), np.array([3.0, 0, 0]), quat.from_euler(0.0, math.radians(35), 0.0),
                  np.array([0.0, 3.0, 0.0]))
    out = m.solve(st, MpcReference(np.array([0.0, 0.0, 0.0])))
    assert out.qp_status == (0, 0, 0) and out.ok
    assert out.slack_active and out.slack_max > 0.01
    # the input hard bounds hold
    assert np.all(np.abs(out.u_N[:, :2]) <= math.radians(30) + 1e-9)


def test_acceleration_reference_beyond_envelope_rides_the_envelope(mpc_aabm):
    m = mpc_aabm
    m.reset()
    a = G * math.tan(math.radians(28.0))      # needs 28 deg tilt, envelope is 20 deg
    t = np.arange(m.N + 1) * m.p.dt_s
    r = np.zeros((m.N + 1, 3)); v = np.zeros((m.N + 1, 3)); acc = np.zeros((m.N + 1, 3))
    r[:, 0], v[:, 0], acc[:, 0], r[:, 2] = 0.5 * a * t ** 2, a * t, a, 1.0
    st = MpcState(np.array([0.0, 0.0, 1.0]), np.zeros(3), quat.from_euler(0, math.radians(24), 0))
    out = m.solve(st, MpcReference(r, v, acc))
    assert out.ok and out.qp_status == (0, 0, 0)
    th = out.predicted_x_N[1:, 2]
    lim = math.radians(m.p.envelope.tilt_soft_max_deg)
    assert np.sum(np.abs(th - lim) < 1e-6) >= 5          # the tilt constraint is active for stages
    assert th.max() <= lim + 1e-6 and out.slack_max < 1e-6


# ---------------------------------------------------------------- outputs and frames
@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.5])
def test_step_in_world_x_tilts_towards_world_x_for_any_yaw(mpc_aabm, yaw):
    m = mpc_aabm
    m.reset()
    out = m.solve(level_state(yaw=yaw), MpcReference(np.array([0.1, 0.0, 1.0]), yaw_rad=yaw))
    assert out.ok
    z_B = quat.to_matrix(out.q_WB_cmd)[:, 2]
    assert z_B[0] > 0.03 and abs(z_B[1]) < 1e-6 + 1e-3 * abs(z_B[0])
    assert out.yaw_cmd_rad == pytest.approx(quat.yaw(quat.from_yaw(yaw)), abs=1e-9)
    assert out.predicted_r_WB[-1, 0] > 0.05        # prediction moves towards the target in W
    assert out.thrust_n > m.p.vehicle.mass_kg * G  # tilt compensation


def test_hover_command_at_reference(mpc_aabm):
    m = mpc_aabm
    m.reset()
    out = m.solve(level_state(), MpcReference(np.array([0.0, 0.0, 1.0])))
    assert out.ok and out.iterations == 0
    assert out.thrust_n == pytest.approx(m.p.vehicle.mass_kg * G, rel=1e-9)
    assert quat.angle_between(out.q_WB_cmd, quat.IDENTITY) < 1e-9


def test_yaw_rate_command():
    m = LinearMpc(MpcParams())
    out = m.solve(level_state(yaw=0.0), MpcReference(np.zeros(3), yaw_rad=0.4, yaw_rate_rps=0.1))
    assert out.yaw_rate_cmd_rps == pytest.approx(0.1 + m.p.yaw_rate_gain * 0.4)


# ---------------------------------------------------------------- robustness
def test_bad_inputs_never_raise_and_fall_back():
    m = LinearMpc(MpcParams())
    good = MpcReference(np.array([0.5, 0.0, 1.0]), yaw_rad=0.3)
    out = m.solve(level_state(), good)
    assert out.ok
    # NaN reference -> hold the last good reference
    out = m.solve(level_state(), MpcReference(np.array([np.nan, 0.0, 1.0])))
    assert out.status & core.REF_INVALID and out.qp_status == (0, 0, 0)
    assert np.allclose(out.predicted_r_WB[-1], [0.5, 0, 1.0], atol=0.3)
    assert out.yaw_cmd_rad == pytest.approx(0.3)
    # wrong shapes, infinities, junk types
    for ref in (MpcReference(np.zeros(7)), MpcReference(np.array([np.inf, 0, 0])),
                MpcReference("abc"), MpcReference(np.zeros(3), yaw_rad=np.nan)):
        o = m.solve(level_state(), ref)
        assert o.status & core.REF_INVALID
    # invalid states -> level hover with last good yaw
    for st in (MpcState(np.array([np.nan, 0, 0]), np.zeros(3), quat.IDENTITY),
               MpcState(np.zeros(3), np.zeros(3), np.zeros(4)),
               MpcState(np.zeros(2), np.zeros(3), quat.IDENTITY),
               MpcState(np.zeros(3), np.zeros(3), quat.from_euler(0, math.radians(89), 0)),
               MpcState(None, None, None)):
        o = m.solve(st, good)
        assert o.status & core.STATE_INVALID and o.status & core.FALLBACK_HOVER
        assert o.thrust_n == pytest.approx(m.p.vehicle.mass_kg * G)
        assert np.all(np.isfinite(o.q_WB_cmd))
    # recovers
    assert m.solve(level_state(), good).ok


def test_qp_failure_uses_shifted_previous_solution():
    p = build(MpcParams, {"max_iterations": (10, "t")})
    m = LinearMpc(p)
    out = m.solve(level_state(), MpcReference(np.array([0.05, 0.0, 1.0])))
    assert out.ok
    prev = out.u_N.copy()
    out = m.solve(level_state(), MpcReference(np.array([50.0, -50.0, 10.0])))  # needs > 10 iterations
    assert out.status & core.QP_FAILED and out.status & core.FALLBACK_SHIFTED
    assert np.allclose(out.u_N[:-1], prev[1:], atol=1e-9)
    for _ in range(core.SHIFT_MAX):
        out = m.solve(level_state(), MpcReference(np.array([50.0, -50.0, 10.0])))
    assert out.status & core.FALLBACK_HOVER


def test_integral_bounds_eq_3_27():
    m = LinearMpc(MpcParams())
    for k in range(500):   # persistent 8 cm error in x, y, z
        m.solve(MpcState(np.array([0.08, 0.08, 0.92]), np.zeros(3), quat.IDENTITY, stamp_s=0.05 * k),
                MpcReference(np.array([0.0, 0.0, 1.0])))
    uI = m.u_I
    assert uI[0] == pytest.approx(-math.radians(1.5))   # x too far -> pitch back
    assert uI[1] == pytest.approx(math.radians(1.5))    # y too far -> roll right
    assert uI[2] == pytest.approx(1.0 * G / m.p.vehicle.mass_kg)  # 1 kg equivalent


# ---------------------------------------------------------------- parameters
def test_params_validation():
    with pytest.raises(ParamError):
        build(MpcParams, {"horizon_steps": (0, "f.yaml")})
    with pytest.raises(ParamError):
        build(MpcParams, {"model": ("third_order", "f.yaml")})
    with pytest.raises(ParamError):
        build(MpcParams, {"envelope.tilt_soft_max_deg": (85.0, "f.yaml")})
    with pytest.raises(ParamError):
        build(MpcParams, {"coeffs.c_q": (1.0, "f.yaml")})
    p = build(MpcParams, {"horizon_steps": (10, "f"), "envelope.slack_mode": ("horizon", "f")})
    m = LinearMpc(p)
    out = m.solve(level_state(), MpcReference(np.array([4.0, 0, 1])))
    assert out.ok and out.u_N.shape == (10, 3) and out.predicted_x_N.shape == (11, 8)
    assert p.integral_thrust_max == pytest.approx(G / p.vehicle.mass_kg)


def test_fuzz_random_states_and_references_never_raise():
    m = LinearMpc(MpcParams())
    rng = np.random.default_rng(9)
    N1 = m.N + 1
    for i in range(300):
        q = rng.normal(size=4)
        if i % 7 == 0:
            q[rng.integers(4)] = rng.choice([np.nan, np.inf, 1e30])
        st = MpcState(rng.normal(size=3) * 10 ** rng.uniform(-2, 4), rng.normal(size=3) * 5,
                      q, rng.normal(size=3) * 3 if i % 2 else None,
                      stamp_s=float(i) * 0.05)
        kind = i % 4
        rows = int(rng.integers(1, N1 + 5))
        r = rng.normal(size=(rows, 3)) * 10 ** rng.uniform(-2, 3) if kind else rng.normal(size=3)
        ref = MpcReference(r, rng.normal(size=3) if kind == 2 else None,
                           rng.normal(size=(rows, 3)) * 20 if kind == 3 else None,
                           yaw_rad=float(rng.uniform(-10, 10)), yaw_rate_rps=float(rng.normal()))
        out = m.solve(st, ref)
        assert np.all(np.isfinite(out.q_WB_cmd)) and abs(np.linalg.norm(out.q_WB_cmd) - 1) < 1e-9
        assert np.isfinite(out.thrust_n) and 0.0 <= out.thrust_n <= 6 * m.p.vehicle.propulsion.f_max_pos
        assert np.all(np.abs(out.u_N[:, :2]) <= math.radians(30.0) + math.radians(1.5) + 1e-6)
        if out.status == core.OK:
            assert out.qp_status == (0, 0, 0)


def test_short_reference_is_held_after_its_last_sample(mpc_aabm):
    m = mpc_aabm
    m.reset()
    short = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.2, 0.0, 1.0]])
    full = np.vstack([short, np.tile(short[-1], (m.N + 1 - 3, 1))])
    a = m.solve(level_state(), MpcReference(short))
    m.reset()
    b = m.solve(level_state(), MpcReference(full))
    assert a.ok and np.allclose(a.u_N, b.u_N)


def test_warm_start_from_the_shifted_active_set_gives_the_same_optimum_in_fewer_iterations():
    """The axis QPs start from the previous tick's optimal active set one stage on (qp.shift_active /
    hot_start): over the benchmark's steps and print path the solutions equal the cold starts' and
    the active-set iterations drop where constraints stay active over several ticks."""
    from safemav.mpc import bench as B
    from safemav.mpc import closedloop as CL
    pos, dur = B._scenario(quick=True)
    runs = {}
    for warm in (False, True):
        mpc = LinearMpc(build(MpcParams, {"warm_start": (warm, "test")}))
        xs = []
        log = CL.run(mpc, pos, dur, seed=7, qp_hook=lambda m: xs.append(
            np.concatenate([m._buf.work[2][j, :a.n] for j, a in enumerate(m.axes)])))
        assert (log.qp_status == 0).all()
        runs[warm] = (np.array(xs), log.iterations)
    (x_cold, it_cold), (x_warm, it_warm) = runs[False], runs[True]
    assert np.abs(x_cold - x_warm).max() < 1e-7
    assert it_cold.sum() > 500                              # the scenario does activate constraints
    assert it_warm.sum() < 0.6 * it_cold.sum(), (it_warm.sum(), it_cold.sum())
    assert (it_warm > 50).sum() < (it_cold > 50).sum()
