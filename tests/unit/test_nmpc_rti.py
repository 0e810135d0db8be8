"""Generic multiple-shooting RTI machinery (reused by the ch. 5 MAV-arm NMPC): on a linear-quadratic
problem one Gauss-Newton step is the exact QP optimum, with and without partial condensing."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from safemav.nmpc.rti import MultipleShootingRTI, QpOptions

NX, NU, NP, N = 4, 7, 1, 12
rng = np.random.default_rng(3)
A_ = np.eye(NX) + 0.1 * rng.normal(size=(NX, NX))
B_ = 0.1 * rng.normal(size=(NX, NU))
W_X = np.array([1.0, 2.0, 0.5, 1.5])
W_U = np.linspace(0.1, 0.7, NU)


def problem():
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP)
    dyn = ca.Function("f", [x, u, p], [ca.DM(A_) @ x + ca.DM(B_) @ u])
    res = ca.Function("r", [x, u, p], [ca.vertcat(x - p[0], u), ca.vertcat(ca.DM(W_X), ca.DM(W_U))])
    term = ca.Function("t", [x, p], [x - p[0], ca.DM(10 * W_X)])
    return dyn, res, term


def dense_solution(x0, ref, lb, ub):
    """Condense by hand and solve the box QP with CasADi's qrqp (active set)."""
    # x_k = A^k x0 + sum_j A^(k-1-j) B u_j
    Phi = [np.linalg.matrix_power(A_, k) for k in range(N + 1)]
    G = np.zeros(((N + 1) * NX, N * NU))
    for k in range(1, N + 1):
        for j in range(k):
            G[k * NX:(k + 1) * NX, j * NU:(j + 1) * NU] = Phi[k - 1 - j] @ B_
    xfree = np.concatenate([Phi[k] @ x0 for k in range(N + 1)])
    wx = np.concatenate([W_X] * N + [10 * W_X])
    wu = np.tile(W_U, N)
    H = 2 * (G.T @ (wx[:, None] * G) + np.diag(wu))
    g = 2 * G.T @ (wx * (xfree - ref))
    qp = ca.conic("q", "qrqp", {"h": ca.Sparsity.dense(N * NU, N * NU), "a": ca.Sparsity(0, N * NU)},
                  {"print_iter": False, "print_header": False, "print_info": False})
    r = qp(h=H, g=g, lbx=np.tile(lb, N), ubx=np.tile(ub, N))
    u = np.array(r["x"]).ravel()
    return u.reshape(N, NU), (xfree + G @ u).reshape(N + 1, NX)


@pytest.mark.parametrize("n_cond", [0, 4])
@pytest.mark.parametrize("box", [10.0, 0.3])
def test_one_rti_step_solves_a_linear_quadratic_problem_exactly(n_cond, box):
    dyn, res, term = problem()
    rti = MultipleShootingRTI("safemav_test_lq7", dyn, res, term, N,
                              qp=QpOptions(n_cond=n_cond, tol=1e-10, iter_max=100, mu0=10.0))
    x0 = np.array([1.0, -2.0, 0.5, 3.0])
    ref = 0.2
    X = np.zeros((N + 1, NX))
    U = np.zeros((N, NU))
    P = np.full((N + 1, NP), ref)
    lbu = np.full((N, NU), -box)
    ubu = np.full((N, NU), box)
    info = rti.step(x0, X, U, P, lbu, ubu)
    assert info["ok"], info
    U_ref, X_ref = dense_solution(x0, ref, -box * np.ones(NU), box * np.ones(NU))
    assert np.allclose(U, U_ref, atol=1e-6)
    assert np.allclose(X, X_ref, atol=1e-6)
    if box < 1:
        assert np.isclose(np.abs(U).max(), box, atol=1e-7)   # bounds active and respected
    # a second step from the optimum does not move (Gauss-Newton fixed point of an LQ problem)
    U1, X1 = U.copy(), X.copy()
    info2 = rti.step(x0, X, U, P, lbu, ubu)
    assert info2["ok"] and np.allclose(U, U1, atol=1e-6) and np.allclose(X, X1, atol=1e-6)


def test_wrong_buffer_shapes_are_rejected():
    dyn, res, term = problem()
    rti = MultipleShootingRTI("safemav_test_lq7", dyn, res, term, N)
    with pytest.raises(ValueError):
        rti.step(np.zeros(NX), np.zeros((N, NX)), np.zeros((N, NU)), np.zeros((N + 1, NP)),
                 np.zeros((N, NU)), np.zeros((N, NU)))
