"""Quaternion NMPC core: model identities, linearisation, closed-loop step (thesis 4.8.1), fallback,
codegen cache."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from safemav.common import quat
from safemav.common.params import ParamError
from safemav.nmpc import closedloop as CL
from safemav.nmpc import codegen
from safemav.nmpc import model as M
from safemav.nmpc.core import NP, Nmpc, NmpcReference, build_problem, hover_state, limit_lead
from safemav.nmpc.params import (NmpcParams, PRESETS, box_corners_feasible, default_params, preset,
                                 with_)

RNG = np.random.default_rng(7)


def random_state(rng=RNG):
    x = np.zeros(13)
    x[0:3] = rng.normal(size=3)
    x[3:7] = quat.normalize(rng.normal(size=4))
    x[7:10] = rng.normal(size=3)
    x[10:13] = rng.normal(size=3) * 2
    return x


def param_vector(p: NmpcParams, dt=0.01):
    v = np.zeros(NP)
    v[33] = dt
    v[34] = p.vehicle.mass_kg
    v[35:38] = p.vehicle.inertia_kgm2
    return v


@pytest.fixture(scope="module")
def params():
    # generous deadline: on a loaded test machine a 10 ms overrun would be a (correct) fallback,
    # which would make the closed-loop assertions depend on timing
    return with_(default_params(), deadline_ms=1000.0)


@pytest.fixture(scope="module")
def nmpc(params):
    return Nmpc(params)


# ------------------------------------------------------------------ model identities

def test_quaternion_norm_rate_is_zero_and_rk4_keeps_unit_norm():
    J = np.array([0.032, 0.034, 0.062])
    for _ in range(20):
        x = random_state()
        u = RNG.normal(size=4) + [0, 0, 0, 18]
        xd = M.xdot(x, u, 1.871, J)
        assert abs(np.dot(x[3:7], xd[3:7])) < 1e-12       # d|q|²/dt = 2 q·q̇ = 0
        # without renormalisation a 1 ms RK4 step changes |q| by O(dt^5) only
        xn = M.rk4(x, u, 1e-3, 1.871, J)
        assert abs(np.linalg.norm(xn[3:7]) - 1.0) < 1e-12


def test_hover_is_equilibrium_numpy_and_casadi(params):
    dyn, *_ = build_problem()
    x = hover_state([1.0, -2.0, 3.0], yaw=0.7)
    u = np.array([0, 0, 0, params.vehicle.hover_thrust_n])
    assert np.allclose(M.xdot(x, u, params.vehicle.mass_kg, params.vehicle.J), 0.0, atol=1e-12)
    xn = np.array(dyn(x, u, param_vector(params))).ravel()
    assert np.allclose(xn, x, atol=1e-12)
    # and slightly more thrust accelerates up along world z
    xn2 = np.array(dyn(x, u + [0, 0, 0, 1.871], param_vector(params))).ravel()
    assert xn2[9] == pytest.approx(1.0 * 0.01, rel=1e-9)


def test_casadi_rk4_matches_numpy_rk4(params):
    dyn, *_ = build_problem()
    for _ in range(10):
        x = random_state()
        u = RNG.normal(size=4) + [0, 0, 0, 18]
        a = np.array(dyn(x, u, param_vector(params))).ravel()
        b = M.rk4(x.copy(), u, 0.01, params.vehicle.mass_kg, np.array(params.vehicle.inertia_kgm2))
        assert np.allclose(a, b, atol=1e-12)


def test_plus_minus_are_inverse():
    _, _, _, plus, minus = build_problem()
    for _ in range(20):
        x, y = random_state(), random_state()
        d = np.array(minus(y, x)).ravel()
        y2 = np.array(plus(x, d)).ravel()
        assert np.allclose(y2[:3], y[:3]) and np.allclose(y2[7:], y[7:])
        # the quaternions themselves, sign-free: an angle from acos near 1 resolves only ~2e-8 rad
        # (it failed at 2.98e-8 against a 1e-9 bound), a difference of unit quaternions ~1e-16
        q2, q = y2[3:7], y[3:7]
        assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-12
        assert np.linalg.norm(d[3:6]) <= math.pi + 1e-9


def test_stage_linearisation_matches_finite_differences(nmpc, params):
    """A, B of the compiled stage equal central differences of (F(x ⊞ δ, u + δu) ⊟ x_next)."""
    dyn, _, _, plus, minus = build_problem()
    x, u = random_state(), np.array([0.1, -0.2, 0.05, 20.0])
    p = param_vector(params)
    xn = np.array(plus(np.array(dyn(x, u, p)).ravel(), RNG.normal(size=12) * 0.01)).ravel()
    lin = nmpc.rti.eval_stage(x, u, p, xn)

    def g(d, du):
        return np.array(minus(dyn(plus(x, d), u + du, p), xn)).ravel()

    assert np.allclose(lin["b"], g(np.zeros(12), np.zeros(4)), atol=1e-12)
    h = 1e-6
    A = np.stack([(g(h * e, np.zeros(4)) - g(-h * e, np.zeros(4))) / (2 * h) for e in np.eye(12)], axis=1)
    B = np.stack([(g(np.zeros(12), h * e) - g(np.zeros(12), -h * e)) / (2 * h) for e in np.eye(4)], axis=1)
    assert np.allclose(lin["A"], A, atol=1e-6)
    assert np.allclose(lin["B"], B, atol=1e-6)
    # Gauss-Newton Hessian blocks are symmetric positive semidefinite
    H = np.block([[lin["Q"], lin["S"].T], [lin["S"], lin["R"]]])
    assert np.allclose(H, H.T, atol=1e-9)
    assert np.linalg.eigvalsh(H).min() > -1e-9


# ------------------------------------------------------------------ reference handling

def test_limit_lead_caps_angle_and_keeps_close_rows():
    q0 = quat.from_yaw(0.3)
    qs = np.stack([quat.from_yaw(0.3 + a) for a in (0.0, 0.5, 1.4, 2.5, math.pi)])
    out = limit_lead(q0, qs, 1.5)
    for a, q in zip((0.0, 0.5, 1.4, 2.5, math.pi), out):
        got = quat.angle_between(q0, q)
        assert got == pytest.approx(min(a, 1.5), abs=1e-9)
        assert np.linalg.norm(q) == pytest.approx(1.0)


def test_reference_from_samples_of_a_constant_equals_hover(params):
    ref = NmpcReference.from_samples(0.0, [0.0, 5.0], [[1, 2, 3], [1, 2, 3]], params)
    hov = NmpcReference.hover([1, 2, 3], 0.0, params)
    for k in ("r", "q", "v", "w", "u_ff"):
        assert np.allclose(getattr(ref, k), getattr(hov, k))
    assert ref.check(params.horizon_steps) is None


def _from_samples_per_column(t0, times, r, params, q=None, v=None, w=None, u_ff=None):
    """The reference interpolation written the plain way (np.interp per column, a loop for the
    quaternion signs): what NmpcReference.from_samples must equal."""
    tg = t0 + np.concatenate([[0.0], np.cumsum(params.time_steps())])

    def lin(a):
        a = np.asarray(a, dtype=float)
        return np.stack([np.interp(tg, times, a[:, j]) for j in range(a.shape[1])], axis=1)
    R = lin(r)
    V = lin(np.gradient(np.asarray(r, float), times, axis=0)) if v is None else lin(v)
    if q is None:
        Q = np.tile([0.0, 0.0, 0.0, 1.0], (len(tg), 1))
    else:
        qa = np.array(q, dtype=float)
        for i in range(1, len(qa)):
            if np.dot(qa[i], qa[i - 1]) < 0:
                qa[i] = -qa[i]
        Q = lin(qa)
        Q /= np.linalg.norm(Q, axis=1, keepdims=True)
    W = np.zeros_like(R) if w is None else lin(w)
    UF = (np.tile([0.0, 0.0, 0.0, params.vehicle.hover_thrust_n], (len(tg) - 1, 1)) if u_ff is None
          else lin(u_ff)[:-1])
    return R, Q, V, W, UF


@pytest.mark.parametrize("given", ["r", "rq", "rqvwu", "rvu"])
@pytest.mark.parametrize("t0", [-1.0, 0.37, 4.2, 20.0])      # before, inside, near the end, beyond the samples
def test_reference_from_samples_equals_per_column_interpolation(params, given, t0):
    rng = np.random.default_rng(len(given) * 13 + int(t0 * 10))
    K = 60
    ts = np.cumsum(rng.uniform(0.02, 0.2, K))
    r = rng.normal(size=(K, 3))
    q = rng.normal(size=(K, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[rng.random(K) > 0.5] *= -1.0                         # sign flips the interpolation must undo
    kw = {"q": q if "q" in given else None, "v": rng.normal(size=(K, 3)) if "v" in given else None,
          "w": rng.normal(size=(K, 3)) if "w" in given else None,
          "u_ff": rng.normal(size=(K, 4)) if "u" in given else None}
    ref = NmpcReference.from_samples(t0, ts, r, params, **kw)
    want = _from_samples_per_column(t0, ts, r, params, **kw)
    for got, exp in zip((ref.r, ref.q, ref.v, ref.w, ref.u_ff), want):
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-12)
    assert ref.check(params.horizon_steps) is None


def test_reference_from_one_sample_holds_it(params):
    ref = NmpcReference.from_samples(3.0, [1.0], [[1.0, 2.0, 3.0]], params, q=[[0.0, 0.0, 1.0, 0.0]])
    assert np.allclose(ref.r, [1.0, 2.0, 3.0]) and np.allclose(ref.q, [0.0, 0.0, 1.0, 0.0])
    assert np.allclose(ref.v, 0.0) and ref.check(params.horizon_steps) is None


# ------------------------------------------------------------------ closed loop (thesis 4.8.1)

def test_step_2m_180deg_settles_within_2p5s_without_bound_violation(nmpc):
    nmpc.reset()
    plant = CL.Plant(J=np.diag([0.032, 0.034, 0.062]))          # physical tensor, model keeps Table 4.2
    tr = CL.run(nmpc, CL.Scenario(duration_s=3.0), plant)
    assert tr.settled and tr.settle_time_s < 2.5, tr.settle_time_s
    assert not tr.fallback.any(), set(tr.status)
    assert np.all(tr.u >= nmpc.u_min - 1e-9) and np.all(tr.u <= nmpc.u_max + 1e-9)
    # the step is aggressive: the thrust bound is reached at some point
    assert tr.u[:, 3].max() > 0.9 * nmpc.u_max[3] or tr.u[:, 3].min() < 1.1 * nmpc.u_min[3]
    # and it ends at the goal
    assert tr.pos_err[-1] < 0.05 and tr.ang_err[-1] < math.radians(5)


def test_mass_mismatch_and_disturbance_still_converge(nmpc):
    nmpc.reset()
    plant = CL.Plant(mass_kg=1.871 * 1.05, J=np.diag([0.034, 0.036, 0.060]),
                     m_dist_B=np.array([0.01, -0.01, 0.0]))
    sc = CL.Scenario(r_start=(0, 0, 1), r_goal=(0.5, 0.5, 1.5), yaw_goal=0.5, duration_s=2.5)
    tr = CL.run(nmpc, sc, plant)
    # no integral action: a small steady offset remains, but bounded
    assert tr.pos_err[-1] < 0.15 and tr.ang_err[-1] < math.radians(5)
    assert not tr.fallback.any()


def test_attitude_preset_tracks_a_tilted_attitude():
    p = preset("attitude", horizon_steps=60, deadline_ms=1000.0)
    n = Nmpc(p)
    q_ref = quat.from_euler(0.3, 0.0, 0.0)
    ref = NmpcReference.hover([0, 0, 0], 0.0, p)
    ref.q[:] = q_ref
    x = hover_state([0, 0, 1])
    plant = CL.Plant()
    for _ in range(100):
        s = n.solve(x, ref)
        assert not s.fallback
        for _ in range(10):
            x = plant.step(x, s.u0)
    assert quat.angle_between(x[3:7], q_ref) < math.radians(2)


# ------------------------------------------------------------------ robustness

def test_fallback_on_bad_inputs_returns_shifted_previous_solution(nmpc, params):
    nmpc.reset()
    x = hover_state([0, 0, 1])
    ref = NmpcReference.hover([0.5, 0, 1], 0.0, params)
    good = nmpc.solve(x, ref)
    assert not good.fallback and good.status in ("success", "max_iter")
    bad = x.copy()
    bad[4] = np.nan
    s = nmpc.solve(bad, ref)
    assert s.fallback and "finite" in s.status
    assert np.all(np.isfinite(s.u0))
    assert np.allclose(s.u0, np.clip(good.U[1], nmpc.u_min, nmpc.u_max))   # shifted by one tick
    assert s.consecutive_fallbacks == 1
    for junk, word in ((np.zeros(12), "shape"), (np.full(13, np.inf), "finite"), ("abc", "x0"),
                       (np.zeros(13), "quaternion")):
        s = nmpc.solve(junk, ref)
        assert s.fallback and word in s.status and np.all(np.isfinite(s.u0))
    short = NmpcReference(ref.r[:5], ref.q, ref.v, ref.w, ref.u_ff)
    s = nmpc.solve(x, short)
    assert s.fallback and "ref.r" in s.status
    nanref = NmpcReference(ref.r.copy(), ref.q, ref.v, ref.w, ref.u_ff)
    nanref.r[3, 0] = np.nan
    assert nmpc.solve(x, nanref).fallback
    assert nmpc.solve(x, None).fallback
    # and it recovers at once
    s = nmpc.solve(x, ref)
    assert not s.fallback and s.consecutive_fallbacks == 0


def test_deadline_overrun_is_a_fallback(params):
    n = Nmpc(with_(params, deadline_ms=1e-6))
    s = n.solve(hover_state(), NmpcReference.hover([0, 0, 0], 0.0, params))
    assert s.fallback and "deadline" in s.status
    assert np.allclose(s.u0, [0, 0, 0, params.vehicle.hover_thrust_n])   # no previous solution: hover


def test_bad_params_raise():
    with pytest.raises(ParamError):
        with_(default_params(), u_min=[-1, -1, -0.1, 40.0])      # hover thrust outside the box
    with pytest.raises(ParamError):
        with_(default_params(), horizon_steps=1)
    with pytest.raises(ValueError):
        preset("no_such_mode")
    for name in PRESETS:
        preset(name)


def test_default_input_box_is_feasible_for_bidirectional_motors():
    assert box_corners_feasible(default_params())                        # bidirectional relaxation
    assert not box_corners_feasible(default_params(), bidirectional=False)
    assert box_corners_feasible(preset("unidirectional"), bidirectional=False)


def test_geometric_grid_sums_to_horizon():
    p = with_(default_params(), time_grid="geometric", horizon_steps=40, dt_s=0.01)
    h = p.time_steps()
    assert h.sum() == pytest.approx(2.0) and h[0] == pytest.approx(0.01, rel=1e-6)
    assert np.all(np.diff(h) > 0)


# ------------------------------------------------------------------ codegen cache

def test_second_construction_reuses_compiled_code(nmpc, params):
    before = codegen.COMPILE_COUNT
    n2 = Nmpc(params)
    assert codegen.COMPILE_COUNT == before
    assert not n2.build_info.compiled and n2.build_info.path == nmpc.build_info.path
    assert n2.build_info.path.exists()


def test_concurrent_builds_are_safe(tmp_path):
    """Two processes building the same (new) library at once both load a valid result."""
    script = textwrap.dedent("""
        import casadi as ca, ctypes, sys
        from safemav.nmpc import codegen
        x = ca.SX.sym('x', 3)
        f = ca.Function('safemav_cc_test', [x], [ca.sin(x) * 2])
        b = codegen.build('safemav_cc_test', [f])
        ctypes.CDLL(str(b.path))
        print(b.path.name)
    """)
    env = dict(os.environ, SAFEMAV_CACHE=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    names = {o[0].strip() for o in outs}
    assert len(names) == 1
    files = list((tmp_path / "codegen").glob("*.so"))
    assert len(files) == 1 and files[0].name in names
    assert not [d for d in (tmp_path / "codegen").iterdir() if d.is_dir()]   # temp dirs cleaned


def test_geometric_grid_with_fewer_nodes_flies_the_same_step():
    """Variant: 40 shooting nodes over the same 2 s horizon, first step 10 ms."""
    p = with_(default_params(), time_grid="geometric", horizon_steps=40, solver__n_cond=0,
              deadline_ms=1000.0)
    n = Nmpc(p)
    tr = CL.run(n, CL.Scenario(duration_s=3.0))
    assert tr.settled and tr.settle_time_s < 2.5
    assert not tr.fallback.any()
    assert np.all(tr.u >= n.u_min - 1e-9) and np.all(tr.u <= n.u_max + 1e-9)


def test_shift_moves_the_trajectory_by_one_tick_on_both_grids(params):
    for p in (params, with_(params, time_grid="geometric", horizon_steps=40, solver__n_cond=0)):
        n = Nmpc(p)
        n.X[:, 0] = n.times             # x position = time along the grid
        n.U[:, 3] = n.times[:-1]
        n.shift()
        expect = np.minimum(n.times + p.dt_s, n.times[-1])
        assert np.allclose(n.X[:-1, 0], expect[:-1])
        assert np.allclose(n.U[:-1, 3], np.minimum(n.times[:-2] + p.dt_s, n.times[-2]))


def test_lead_limit_escapes_the_180deg_zero_gradient_trap(params):
    """Exact 180° yaw reference [0,0,1,0] from exact hover: eq 4.3d has zero gradient, so without
    the lead limit the NMPC never turns (DESIGN trap); with it, the yaw step proceeds."""
    final = {}
    for lead in (3.1416, 1.5):
        n = Nmpc(with_(params, max_q_lead_rad=lead))
        ref = NmpcReference.hover([1, 0, 3], 0.0, n.p)
        ref.q[:] = [0.0, 0.0, 1.0, 0.0]
        x, plant = hover_state([1, 0, 3]), CL.Plant()
        for _ in range(200):
            s = n.solve(x, ref)
            for _ in range(10):
                x = plant.step(x, s.u0)
        final[lead] = math.degrees(quat.angle_between(x[3:7], [0.0, 0.0, 1.0, 0.0]))
    assert final[3.1416] > 179.0
    assert final[1.5] < 30.0


def test_recovers_from_a_tilted_tumbling_start(params):
    n = Nmpc(params)
    x = hover_state([0, 0, 5])
    x[3:7] = quat.from_euler(1.0, 0.3, 0.5)
    x[7:10] = [2.0, -1.0, -3.0]
    x[10:13] = [3.0, -2.0, 1.0]
    sc = CL.Scenario(r_start=(0, 0, 5), r_goal=(0, 0, 5), yaw_goal=0.0, t_step_s=0.0, duration_s=3.0)
    tr = CL.run(n, sc, CL.Plant(), x0=x)
    assert tr.settled and tr.settle_time_s < 2.5
    assert tr.x[:, 2].min() > 2.0             # loses less than 3 m of altitude
    assert not tr.fallback.any()


def test_runtime_weight_and_bound_changes_match_a_fresh_controller(params):
    att = preset("attitude", deadline_ms=1000.0)
    x = hover_state([0, 0, 1])
    x[3:7] = quat.from_euler(0.2, -0.1, 0.3)
    ref = NmpcReference.hover([1.0, 0.5, 1.5], 0.0, params)
    fresh = Nmpc(att).solve(x, ref)
    n = Nmpc(params)
    n.set_weights(att.weights)
    switched = n.solve(x, ref)
    assert np.allclose(fresh.u0, switched.u0, atol=1e-8)
    # shrink the box (e.g. after a motor failure): the commands respect the new box
    n.reset()
    lo, hi = [-0.3, -0.3, -0.05, 10.0], [0.3, 0.3, 0.05, 25.0]
    n.set_input_bounds(lo, hi)
    s = n.solve(x, ref)
    assert not s.fallback
    assert np.all(s.U >= np.array(lo) - 1e-8) and np.all(s.U <= np.array(hi) + 1e-8)
    with pytest.raises(ValueError):
        n.set_input_bounds(hi, lo)


def test_step_tolerates_unmodelled_motor_lag(nmpc):
    """Thesis model neglects motor dynamics; a 30 ms first-order lag must not break the step."""
    nmpc.reset()
    plant = CL.Plant(J=np.diag([0.033, 0.035, 0.067]), tau_u_s=0.03)
    tr = CL.run(nmpc, CL.Scenario(duration_s=3.0), plant)
    assert tr.settled and tr.settle_time_s < 2.5


def test_default_box_is_the_derived_propulsion_box_rounded_down():
    from safemav.nmpc.params import derive_input_box
    p = default_params()
    lo, hi = derive_input_box(p.vehicle, p.u_min[3], p.u_max[3], p.u_max[2], tol=1e-2)
    assert p.u_max[0] <= hi[0] < p.u_max[0] + 0.1
    wider = with_(p, u_min=[-hi[0] - 0.05, -hi[0] - 0.05, -0.15, 5.0], u_max=[hi[0] + 0.05, hi[0] + 0.05, 0.15, 35.0])
    assert not box_corners_feasible(wider)


def test_recovers_from_random_tumbling_starts(params):
    """Roll up to ±143°, pitch ±46°, any yaw, ~2 m/s and ~2 rad/s: back to hover, never below the
    start altitude minus 5 m (seeded; 12/12 of a wider sample recovered in development)."""
    rng = np.random.default_rng(11)
    n = Nmpc(params)
    for _ in range(3):
        n.reset()
        x = hover_state([0, 0, 5])
        x[3:7] = quat.from_euler(rng.uniform(-2.5, 2.5), rng.uniform(-0.8, 0.8), rng.uniform(-3, 3))
        x[7:10] = rng.normal(size=3) * 2
        x[10:13] = rng.normal(size=3) * 2
        sc = CL.Scenario(r_start=(0, 0, 5), r_goal=(0, 0, 5), yaw_goal=0.0, t_step_s=0.0, duration_s=2.6)
        tr = CL.run(n, sc, CL.Plant(), x0=x)
        assert tr.settled and tr.x[:, 2].min() > 0.0
        assert np.all(tr.u >= n.u_min - 1e-9) and np.all(tr.u <= n.u_max + 1e-9)


def test_tracks_a_sampled_circle_with_feedforward(params):
    """Time-varying reference via from_samples (r, v, thrust feed-forward): 1 m circle at 1.5 m/s."""
    n = Nmpc(params)
    w, R = 1.5, 1.0
    ts = np.arange(0.0, 10.0, 0.05)
    r = np.stack([R * np.cos(w * ts), R * np.sin(w * ts), np.ones_like(ts)], axis=1)
    v = np.stack([-R * w * np.sin(w * ts), R * w * np.cos(w * ts), 0 * ts], axis=1)
    a = np.stack([-R * w * w * np.cos(w * ts), -R * w * w * np.sin(w * ts), 0 * ts], axis=1)
    uff = np.zeros((len(ts), 4))
    uff[:, 3] = params.vehicle.mass_kg * np.linalg.norm(a + [0, 0, 9.81], axis=1)
    x = hover_state([R, 0, 1])
    x[7:10] = [0, R * w, 0]
    plant, errs = CL.Plant(), []
    for k in range(400):
        t = k * 0.01
        ref = NmpcReference.from_samples(t, ts, r, params, v=v, u_ff=uff)
        assert np.allclose(ref.r[0], [R * math.cos(w * t), R * math.sin(w * t), 1.0], atol=2e-2)
        s = n.solve(x, ref)
        assert not s.fallback
        for _ in range(10):
            x = plant.step(x, s.u0)
        tt = t + 0.01
        errs.append(np.linalg.norm(x[0:3] - [R * math.cos(w * tt), R * math.sin(w * tt), 1.0]))
    assert max(errs[150:]) < 0.03


def test_split_prepare_feedback_equals_solve_and_flies_the_step(params):
    """RTI preparation (stages 1..N) before the measurement + feedback (stage 0 + QP) after it gives
    the same commands as solve() when the lead limit is inactive, and flies the 4.8.1 step."""
    a, b = Nmpc(params), Nmpc(params)
    ref = NmpcReference.hover([0.5, -0.3, 1.2], 0.4, params)
    x, plant = hover_state([0, 0, 1]), CL.Plant()
    for k in range(40):
        sa = a.solve(x, ref)
        if k == 0:
            sb = b.solve(x, ref)                      # first tick: nothing to prepare from
        else:
            sb = b.feedback(x)
        assert not sa.fallback and not sb.fallback
        assert np.allclose(sa.u0, sb.u0, atol=1e-9) and np.allclose(sa.X, sb.X, atol=1e-9)
        assert b.prepare(ref) is None
        for _ in range(10):
            x = plant.step(x, sa.u0)
    # bad state in the feedback phase: fallback, then the next tick works again
    s = b.feedback(np.full(13, np.nan))
    assert s.fallback and "finite" in s.status
    assert b.prepare(ref) is None and not b.feedback(x).fallback
    # closed loop with the split scheme (180 deg: the lead limit uses the predicted attitude)
    n = Nmpc(params)
    sc = CL.Scenario(duration_s=3.0)
    xs, plant = hover_state(sc.r_start), CL.Plant()
    ra, rb = NmpcReference.hover(sc.r_start, 0.0, params), NmpcReference.hover(sc.r_goal, math.pi, params)
    qg, pe, ae = quat.from_yaw(math.pi), [], []
    n.solve(xs, ra)
    for k in range(1, 300):
        ref = rb if k * 0.01 >= sc.t_step_s else ra
        assert n.prepare(ref) is None
        s = n.feedback(xs)
        assert not s.fallback
        for _ in range(10):
            xs = plant.step(xs, s.u0)
        pe.append(np.linalg.norm(xs[0:3] - sc.r_goal))
        ae.append(quat.angle_between(xs[3:7], qg))
    t = np.arange(1, 300) * 0.01 + 0.01
    ts, ok = CL.settle_time(t, np.array(pe), np.array(ae), sc.t_step_s)
    assert ok and ts < 2.5
