"""Control allocation (thesis 4.5.3): optimality, bounds, hysteresis, failure strategies."""
from __future__ import annotations

import dataclasses

import daqp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from safemav.allocation.core import (N_PATTERNS, PATTERN_DIRS, STRATEGIES, AllocationParams,
                                     Allocator, pattern_index)
from safemav.common import params as P
from safemav.common.vehicle import Propulsion, allocation_matrix, opposite_motor

MG = 1.871 * 9.81


@pytest.fixture(scope="module")
def alloc():
    return Allocator()


def _random_u(rng, n):
    U = np.empty((n, 4))
    U[:, :2] = rng.normal(0, 1.2, (n, 2))
    U[:, 2] = rng.normal(0, 0.25, n)
    U[:, 3] = rng.uniform(-15, 60, n)
    return U


def _daqp_best(al, u):
    """Reference: global optimum over the allowed patterns, each QP solved by daqp."""
    A0 = np.zeros((0, 6))
    sense = np.zeros(6, dtype=np.intc)
    best, fbest = np.inf, None
    uWu = float(u @ (al._W * u))
    for p in al.allowed_patterns:
        lo, hi = al._lo[p].copy(), al._hi[p].copy()
        x, fval, flag, _ = daqp.solve(2.0 * al._Hs[p], -2.0 * (al._AtWs[p] @ u), A0, hi, lo, sense)
        assert flag == 1
        if fval + uWu < best:
            best, fbest = fval + uWu, np.asarray(x)
    return best, fbest


def test_unconstrained_solution_when_feasible(alloc):
    """Feasible u: the QP solution is the closed-form regularised LS solution, ~ A^+ u."""
    A = allocation_matrix(0.26, Propulsion())
    W = np.diag(alloc.params.weights)
    lam = alloc.params.lam
    rng = np.random.default_rng(3)
    n_checked = 0
    for _ in range(200):
        u = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), rng.normal(0, 0.05), MG + rng.normal(0, 3)])
        f_reg = np.linalg.solve(A.T @ W @ A + lam * np.eye(6), A.T @ W @ u)
        if f_reg.min() < 1e-3 or f_reg.max() > 7.5 - 1e-3:
            continue
        al = Allocator()
        r = al.allocate(u, 0.0)
        np.testing.assert_allclose(r.f, f_reg, atol=1e-9)
        np.testing.assert_allclose(r.f, np.linalg.pinv(A) @ u, atol=2e-3)  # lambda-induced bias only
        np.testing.assert_allclose(r.u_achieved, u, atol=2e-4)
        assert r.pattern == 0 and not r.reversed.any() and not r.saturated
        n_checked += 1
    assert n_checked > 100
    r = Allocator().allocate([0, 0, 0, MG], 0.0)
    np.testing.assert_allclose(r.f, MG / 6, atol=1e-6)


def test_each_pattern_qp_matches_bvls(alloc):
    """Every one of the 64 QPs agrees with scipy's bounded least squares (BVLS)."""
    rng = np.random.default_rng(11)
    W = np.array(alloc.params.weights)
    lam = alloc.params.lam
    worst = 0.0
    for u in _random_u(rng, 25):
        F, cost, err = alloc.solve_all(u)
        for p in range(N_PATTERNS):
            M = np.vstack([np.sqrt(W)[:, None] * alloc._As[p], np.sqrt(lam) * np.eye(6)])
            b = np.r_[np.sqrt(W) * u, np.zeros(6)]
            s = lsq_linear(M, b, bounds=(alloc._lo[p], alloc._hi[p]), method="bvls", tol=1e-13)
            cref = float(np.sum((M @ s.x - b) ** 2))
            assert cost[p] <= cref + 1e-9 * (1 + cref)
            worst = max(worst, (cost[p] - cref) / (1 + cref))
            assert np.all(F[p] >= alloc._lo[p]) and np.all(F[p] <= alloc._hi[p])
    assert worst < 1e-9


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_property_bounds_and_daqp_optimality(strategy):
    """Thousands of random u (many infeasible), random failed motors: bounds never violated,
    cost equals daqp's global optimum over the allowed patterns when the hysteresis is not
    holding a pattern."""
    rng = np.random.default_rng(hash(strategy) % 2**32)
    prm = AllocationParams(failure_strategy=strategy, switch_margin=0.0)
    prm_band = AllocationParams(failure_strategy=strategy)
    prop = prm.vehicle.propulsion
    for trial in range(4):
        al = Allocator(prm)
        band = Allocator(prm_band)
        failed = []
        if trial > 0:
            failed = list(rng.choice(6, size=min(trial, 2), replace=False))
            for i in failed:
                al.set_failed(int(i))
                band.set_failed(int(i))
        U = _random_u(rng, 500)
        for k, u in enumerate(U):
            r = al.allocate(u, 0.37 * k)  # 0.37 s > t_hyst: the hysteresis never binds
            assert r.f.shape == (6,) and np.isfinite(r.f).all()
            assert np.all(r.f >= prop.f_min_neg - 1e-12) and np.all(r.f <= prop.f_max_pos + 1e-12)
            lo, hi = prop.bounds(r.reversed)
            assert np.all(r.f >= lo - 1e-12) and np.all(r.f <= hi + 1e-12)
            for i in failed:
                assert r.f[i] == 0.0 and not r.reversed[i]
            if strategy == "drop_yaw" and failed:
                assert not r.reversed.any()
            if strategy == "reverse_opposite" and failed:
                allowed_rev = {opposite_motor(int(i)) for i in failed} - set(int(i) for i in failed)
                assert set(np.flatnonzero(r.reversed)) <= allowed_rev
            A = allocation_matrix(0.26, prop, r.reversed)
            np.testing.assert_allclose(r.u_achieved, A @ r.f, atol=1e-9)
            if k % 5 == 0:
                best, _ = _daqp_best(al, u)
                assert not r.hysteresis_held
                assert abs(r.cost - best) <= 1e-7 * (1 + best), (u, r.cost, best)
                rb = band.allocate(u, 0.37 * k)
                assert best - 1e-7 * (1 + best) <= rb.cost <= best + prm_band.switch_margin + 1e-7 * (1 + best)
        assert al.n_not_converged == 0


def test_more_freedom_never_costs_more():
    """Allowed-pattern supersets give lower or equal cost (same W)."""
    rng = np.random.default_rng(5)
    uni = Allocator(AllocationParams(healthy_bidirectional=False))
    bi = Allocator(AllocationParams())
    ro = Allocator(AllocationParams(failure_strategy="reverse_opposite"))
    ab = Allocator(AllocationParams(failure_strategy="all_bidirectional"))
    ro.set_failed(2)
    ab.set_failed(2)
    assert uni.allowed_patterns.tolist() == [0] and len(bi.allowed_patterns) == 64
    assert len(ro.allowed_patterns) == 2 and len(ab.allowed_patterns) == 32
    strict = 0
    for u in _random_u(rng, 400):
        c_uni, c_bi = uni.solve_all(u)[1].min(), bi.solve_all(u)[1].min()
        c_ro, c_ab = ro.solve_all(u)[1].min(), ab.solve_all(u)[1].min()
        assert c_bi <= c_uni + 1e-9 and c_ab <= c_ro + 1e-9
        strict += c_bi < c_uni - 1e-3
    assert strict > 50  # reversal really adds authority (e.g. negative thrust)


@pytest.mark.parametrize("failed", range(6))
def test_reverse_opposite_at_hover(failed):
    """After a failure, hover with the yaw moment that the failed motor used to provide needs
    the opposite motor reversed; with reverse_opposite it is reversed and u is achieved."""
    odd = failed % 2 == 0            # 0-based even index = thesis odd motor = +Mz for +f
    mz = 0.05 if odd else -0.05
    u = np.array([0.0, 0.0, mz, MG])
    al = Allocator(AllocationParams(failure_strategy="reverse_opposite"))
    al.set_failed(failed)
    r = al.allocate(u, 0.0)
    opp = opposite_motor(failed)
    assert r.reversed[opp] and r.reversed.sum() == 1 and r.f[opp] < -0.1
    assert r.f[failed] == 0.0
    np.testing.assert_allclose(r.u_achieved, u, atol=5e-4)
    assert not r.saturated
    # the same input without reversal (drop_yaw): roll, pitch and thrust kept, yaw sacrificed
    dy = Allocator(AllocationParams(failure_strategy="drop_yaw"))
    dy.set_failed(failed)
    r2 = dy.allocate(u, 0.0)
    assert not r2.reversed.any() and r2.f[failed] == 0.0
    np.testing.assert_allclose(r2.u_achieved[[0, 1, 3]], u[[0, 1, 3]], atol=1e-2)
    assert abs(r2.u_achieved[2] - mz) > 0.05
    # healthy unidirectional vehicle cannot do it either: error in the reduced 4-D cost
    un = Allocator(AllocationParams(allow_reversal=False))
    un.set_failed(failed)
    assert un.effective_strategy == "drop_yaw"
    assert not un.allocate(u, 0.0).reversed.any()


def test_hysteresis_prevents_flip_flopping():
    """Noisy yaw demand alternating each 10 ms tick around the reversal point of motor 4
    (motor 1 failed): +Mz needs motor 4 reversed, the small -Mz is best done unreversed."""
    def run(t_hyst, margin, mz_neg):
        prm = AllocationParams(switch_margin=margin)
        prm = dataclasses.replace(prm, vehicle=dataclasses.replace(
            prm.vehicle, propulsion=dataclasses.replace(prm.vehicle.propulsion, t_hyst_s=t_hyst)))
        al = Allocator(prm)
        al.set_failed(0)
        changes, prev, t_last_change, min_gap, errs = 0, None, -1.0, np.inf, []
        for k in range(200):
            t = 0.01 * k
            u = np.array([0.0, 0.0, 0.02 if k % 2 == 0 else mz_neg, MG])
            r = al.allocate(u, t)
            errs.append(r.error_w)
            if prev is not None and r.reversed[3] != prev:
                changes += 1
                min_gap = min(min_gap, t - t_last_change)
                t_last_change = t
            prev = r.reversed[3]
        return changes, min_gap, max(errs)
    c0, _, _ = run(0.0, 0.0, -0.015)
    assert c0 >= 150            # no hysteresis: motor 4 reverses nearly every tick
    c1, gap1, err1 = run(0.1, 0.0, -0.015)
    assert c1 <= 21 and gap1 >= 0.1 - 1e-9   # thesis lock: at most one reversal per t_hyst
    assert err1 < 1e-3          # ... at an error within hyst_eps of the optimum
    c2, _, err2 = run(0.1, 2.5e-4, -0.012)
    assert c2 <= 1              # lock + band: reversed once, then held (f4 = 0 on -Mz ticks)
    assert err2 < 2.5e-4


def test_hysteresis_released_when_needed():
    """A held direction is given up when keeping it would cost more than hyst_eps."""
    al = Allocator()
    al.set_failed(0)
    r = al.allocate([0, 0, 0.05, MG], 0.0)
    assert r.reversed[3]
    # strong -Mz demand right after the reversal: reversed f4 <= 0 makes it unreachable
    r = al.allocate([0, 0, -0.25, MG], 0.01)
    assert not r.reversed[3] and r.hysteresis_level > 0 and r.f[3] > 0


def test_invalid_inputs_return_previous():
    al = Allocator()
    good = al.allocate([0.1, 0.0, 0.0, MG], 0.0)
    for bad in ([np.nan, 0, 0, MG], [0, 0, np.inf, MG], [1, 2, 3], np.zeros(5), "x", None, [[1, 2], [3, 4]]):
        r = al.allocate(bad, 0.01)
        assert r.rejected and np.array_equal(r.f, good.f)
    assert al.allocate([0, 0, 0, MG], float("nan")).rejected
    assert al.n_rejected == 8
    r = al.allocate([0.0, 0.0, 0.0, MG], 0.02)
    assert not r.rejected
    fresh = Allocator()
    r0 = fresh.allocate([np.nan] * 4, 0.0)
    assert r0.rejected and np.all(r0.f == 0.0)


def test_time_going_backwards_and_params():
    al = Allocator()
    al.set_failed(0)
    assert al.allocate([0, 0, 0.05, MG], 10.0).reversed[3]
    r = al.allocate([0, 0, -0.05, MG], 1.0)  # clock reset: timers forgotten, no lock-up
    assert al.n_time_resets == 1 and not r.rejected
    assert pattern_index([True, False, False, True, False, False]) == 9
    assert PATTERN_DIRS[9].tolist() == [True, False, False, True, False, False]
    with pytest.raises(P.ParamError):
        P.build(AllocationParams, {"failure_strategy": ("fly_away", "test.yaml")})
    with pytest.raises(P.ParamError):
        P.build(AllocationParams, {"weights": ([1.0, 1.0, 1.0], "test.yaml")})
    with pytest.raises(P.ParamError):
        P.build(AllocationParams, {"lam": (0.0, "test.yaml")})
    prm = P.build(AllocationParams, {"allow_reversal": (False, "w.yaml")})
    assert Allocator(prm).allowed_patterns.tolist() == [0]


def test_pattern_qps_are_eq_4_8_for_every_pattern_and_a_failure_leaves_other_allocators_alone():
    """The 64 pattern QPs are built at once from a geometry shared by every allocator of a vehicle (a
    reconfiguration runs in the control chain at the moment of a failure): each H_k must still be
    A(d_k)^T W A(d_k) + lambda I with the eq 4.7b bounds, and pinning a failed motor in one allocator
    must not leak into another's bounds."""
    p = dataclasses.replace(AllocationParams(), weights=(7.0, 9.0, 0.3, 2.0))
    healthy, failed = Allocator(p), Allocator(p)
    failed.set_failed(2, True)
    W = np.diag(p.weights)
    prop = p.vehicle.propulsion
    for k in range(N_PATTERNS):
        A = allocation_matrix(p.vehicle.arm_length_m, prop, PATTERN_DIRS[k])
        for al in (healthy, failed):
            assert np.allclose(al._As[k], A)
            assert np.allclose(al._Hs[k], A.T @ W @ A + p.lam * np.eye(6))
            assert np.allclose(al._Hinvs[k] @ al._Hs[k], np.eye(6), atol=1e-8)
            assert np.allclose(al._AtWs[k], A.T @ W)
        lo, hi = prop.bounds(PATTERN_DIRS[k])
        assert np.array_equal(healthy._lo[k], lo) and np.array_equal(healthy._hi[k], hi)
        assert failed._lo[k][2] == failed._hi[k][2] == 0.0
        others = [i for i in range(6) if i != 2]
        assert np.array_equal(failed._lo[k][others], lo[others])


def _with_t_reverse(t_rev: float, **kw) -> AllocationParams:
    prm = AllocationParams(**kw)
    return dataclasses.replace(prm, vehicle=dataclasses.replace(
        prm.vehicle, propulsion=dataclasses.replace(prm.vehicle.propulsion, t_reverse_s=t_rev)))


def test_a_reversing_motor_is_counted_out_until_it_has_reversed():
    """Motor 1 failed: +Mz at hover reverses motor 4. For t_reverse_s the wrench is made without it (its
    command stays in the new direction so that the ESC reverses), then it is used again."""
    u = np.array([0.2, -0.1, 0.05, MG])
    plain = Allocator(_with_t_reverse(0.0, failure_strategy="reverse_opposite"))
    slow = Allocator(_with_t_reverse(0.3, failure_strategy="reverse_opposite"))
    for al in (plain, slow):
        al.set_failed(0)
    r0, r1 = plain.allocate(u, 1.0), slow.allocate(u, 1.0)
    assert r0.reversed[3] and r1.reversed[3] and r1.f[3] == r0.f[3] < -0.1   # the ESC is told to reverse
    # the other motors alone: the best box-QP solution with f1 = f4 = 0
    lo, hi = slow._lo[r1.pattern].copy(), slow._hi[r1.pattern].copy()
    lo[3] = hi[3] = 0.0
    A, W = slow._As[r1.pattern], slow._W
    ref = lsq_linear(np.vstack([np.sqrt(W)[:, None] * A, np.sqrt(slow.params.lam) * np.eye(6)]),
                     np.concatenate([np.sqrt(W) * u, np.zeros(6)]), bounds=(lo, hi + 1e-12))
    others = [1, 2, 4, 5]
    np.testing.assert_allclose(r1.f[others], ref.x[others], atol=1e-6)
    f_made = r1.f.copy()
    f_made[3] = 0.0
    np.testing.assert_allclose(r1.u_achieved, A @ f_made, atol=1e-9)
    assert not np.allclose(r1.f[others], r0.f[others], atol=1e-3)
    assert slow.n_transition_ticks == 1
    r2 = slow.allocate(u, 1.2)                                # still reversing
    assert r2.f[3] < -0.1 and np.allclose(r2.f[others], r1.f[others])
    r3 = slow.allocate(u, 1.31)                               # reversed: the plain allocation again
    np.testing.assert_allclose(r3.f, r0.f, atol=1e-9)
    np.testing.assert_allclose(r3.u_achieved, r0.u_achieved, atol=1e-9)
    assert slow.n_transition_ticks == 2
