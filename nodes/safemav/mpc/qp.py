"""Dense Goldfarb-Idnani dual active-set QP solver in numba (no allocation in the loop).

Solves   min 1/2 x'Hx + g'x   s.t.   C x >= b        (H symmetric positive definite)

The MPC Hessian is constant (LTI model in frame N), so its inverse Cholesky factor
J0 = L^-T (H = L L') is computed once.  A constant set of constraints that is active at the
start of every solve (the slack bounds s >= 0 of eq 3.18) is also factorised once
(:func:`gi_prefactor`); each solve then starts from that factorisation.  The method is a dual
one: it starts from the unconstrained minimum (on the initial set) and adds the most violated
constraint until the primal iterate is feasible, so every iterate is dual feasible and the
number of iterations is small when few constraints are active.

Status codes: 0 optimal, 1 infeasible (cannot happen with slack-softened state constraints and
consistent input bounds), 2 iteration limit reached (x is the last dual-feasible iterate),
3 numerical trouble (non-finite values).
"""
from __future__ import annotations

import numpy as np
from numba import njit

OPTIMAL, INFEASIBLE, MAX_ITER, NUMERICAL = 0, 1, 2, 3


@njit(cache=True, fastmath=False)
def _givens_cols(J, i, j, c, s):
    """Columns (i, j) of J <- (c J_i + s J_j, -s J_i + c J_j)."""
    n = J.shape[0]
    for r in range(n):
        a = J[r, i]
        b = J[r, j]
        J[r, i] = c * a + s * b
        J[r, j] = -s * a + c * b


@njit(cache=True)
def _add_constraint(J, R, d, q):
    """Append a constraint whose d = J' n_p is given; rotates d[q:] into d[q]. Returns False if dependent."""
    n = J.shape[0]
    for i in range(n - 1, q, -1):
        a = d[i - 1]
        b = d[i]
        if b == 0.0:
            continue
        h = np.hypot(a, b)
        c = a / h
        s = b / h
        d[i - 1] = h
        d[i] = 0.0
        _givens_cols(J, i - 1, i, c, s)
    if abs(d[q]) < 1e-13:
        return False
    for r in range(q + 1):
        R[r, q] = d[r]
    return True


@njit(cache=True)
def _drop_constraint(J, R, active, u, q, k):
    """Remove the k-th active constraint (position k of the active list)."""
    # shift columns of R left
    for col in range(k, q - 1):
        for r in range(q):
            R[r, col] = R[r, col + 1]
        active[col] = active[col + 1]
        u[col] = u[col + 1]
    for r in range(q):
        R[r, q - 1] = 0.0
    # restore triangularity: R[i+1, i] -> 0
    for i in range(k, q - 1):
        a = R[i, i]
        b = R[i + 1, i]
        if b == 0.0:
            continue
        h = np.hypot(a, b)
        c = a / h
        s = b / h
        for col in range(i, q - 1):
            ra = R[i, col]
            rb = R[i + 1, col]
            R[i, col] = c * ra + s * rb
            R[i + 1, col] = -s * ra + c * rb
        R[i + 1, i] = 0.0
        _givens_cols(J, i, i + 1, c, s)
    return q - 1


@njit(cache=True)
def gi_prefactor(J0, C, init_rows):
    """Factorisation (J, R) after adding constraints ``init_rows`` (independent of g and b)."""
    n = J0.shape[0]
    J = J0.copy()
    R = np.zeros((n, n))
    d = np.zeros(n)
    q = 0
    for p in init_rows:
        for i in range(n):
            acc = 0.0
            for r in range(n):
                acc += J[r, i] * C[p, r]
            d[i] = acc
        if not _add_constraint(J, R, d, q):
            raise ValueError("initial constraints are linearly dependent")
        q += 1
    return J, R


def to_csr(C: np.ndarray):
    """(indptr, indices, data) of a dense constraint matrix."""
    m = C.shape[0]
    indptr = np.zeros(m + 1, dtype=np.int64)
    idx, val = [], []
    for j in range(m):
        nz = np.nonzero(C[j])[0]
        idx.extend(nz.tolist())
        val.extend(C[j, nz].tolist())
        indptr[j + 1] = len(idx)
    return indptr, np.asarray(idx, dtype=np.int64), np.asarray(val, dtype=float)


@njit(cache=True)
def gi_iterate(J, R, q, Cp, Ci, Cv, b, max_iter, x, active, u, work):
    """Goldfarb-Idnani iterations from a dual-feasible start.

    On entry x is the minimiser on the active set active[:q] with multipliers u[:q] >= 0 and
    (J, R) its factorisation.  C (m x n) is given in CSR form (Cp, Ci, Cv).
    work: (4n + m).  Returns (status, q, iterations).
    """
    n = J.shape[0]
    m = Cp.shape[0] - 1
    d = work[0:n]
    z = work[n:2 * n]
    r = work[2 * n:3 * n]
    sv = work[4 * n:4 * n + m]
    it = 0
    inf = np.inf
    while True:
        for j in range(m):
            acc = -b[j]
            for t in range(Cp[j], Cp[j + 1]):
                acc += Cv[t] * x[Ci[t]]
            sv[j] = acc
        for i in range(q):
            sv[active[i]] = 0.0
        p = -1
        smin = -1e-9
        for j in range(m):
            if sv[j] < smin:
                smin = sv[j]
                p = j
        if p < 0:
            for k in range(n):
                if not np.isfinite(x[k]):
                    return NUMERICAL, q, it
            return OPTIMAL, q, it
        up = 0.0
        p0 = Cp[p]
        p1 = Cp[p + 1]
        while True:
            it += 1
            if it > max_iter:
                return MAX_ITER, q, it
            for i in range(n):
                acc = 0.0
                for t in range(p0, p1):
                    acc += J[Ci[t], i] * Cv[t]
                d[i] = acc
            for k in range(n):
                acc = 0.0
                for i in range(q, n):
                    acc += J[k, i] * d[i]
                z[k] = acc
            for i in range(q - 1, -1, -1):
                acc = d[i]
                for k in range(i + 1, q):
                    acc -= R[i, k] * r[k]
                r[i] = acc / R[i, i]
            t1 = inf
            kdrop = -1
            for i in range(q):
                if r[i] > 1e-14:
                    t = u[i] / r[i]
                    if t < t1:
                        t1 = t
                        kdrop = i
            zn = 0.0
            for i in range(q, n):
                zn += d[i] * d[i]
            sp = -b[p]
            for t in range(p0, p1):
                sp += Cv[t] * x[Ci[t]]
            if zn > 1e-14:
                t2 = -sp / zn
            else:
                t2 = inf
            if t1 == inf and t2 == inf:
                return INFEASIBLE, q, it
            if t2 == inf:
                for i in range(q):
                    u[i] -= t1 * r[i]
                up += t1
                q = _drop_constraint(J, R, active, u, q, kdrop)
                continue
            t = t1 if t1 < t2 else t2
            for k in range(n):
                x[k] += t * z[k]
            for i in range(q):
                u[i] -= t * r[i]
            up += t
            if t2 <= t1:
                if not _add_constraint(J, R, d, q):
                    return NUMERICAL, q, it
                active[q] = p
                u[q] = up
                q += 1
                break
            q = _drop_constraint(J, R, active, u, q, kdrop)


def gi_solve_dense(H, g, C, b, max_iter=1000):
    """Convenience (allocating) solve of min 1/2 x'Hx + g'x s.t. C x >= b, cold start."""
    n = H.shape[0]
    L = np.linalg.cholesky(H)
    J = np.linalg.inv(L).T.copy()
    R = np.zeros((n, n))
    x = -np.linalg.solve(H, g)
    active = np.zeros(n, dtype=np.int64)
    u = np.zeros(n)
    Cp, Ci, Cv = to_csr(np.asarray(C, dtype=float))
    work = np.zeros(4 * n + C.shape[0])
    st, q, it = gi_iterate(J, R, 0, Cp, Ci, Cv, np.asarray(b, dtype=float), max_iter, x, active, u, work)
    return x, int(st), active[:q].copy(), u[:q].copy(), int(it)


@njit(cache=True)
def axis_qp_vectors(Fx, FxrT, r, rd, N, slack_lambda, b0, Bx, lo, hi, uI, x0, Xr, Ur, u_prev, g, b):
    """g and b of one axis QP (see :class:`safemav.mpc.model.AxisQp`)."""
    na = x0.shape[0]
    nr = Xr.shape[0]
    for i in range(N):
        acc = 0.0
        for k in range(na):
            acc += Fx[i, k] * x0[k]
        for k in range(nr):
            acc -= FxrT[i, k] * Xr[k]
        g[i] = acc - r * Ur[i]
    g[0] -= rd * u_prev
    for i in range(slack_lambda.shape[0]):
        g[N + i] = slack_lambda[i]
    m = b0.shape[0]
    for j in range(m):
        acc = b0[j]
        for k in range(na):
            acc += Bx[j, k] * x0[k]
        b[j] = acc
    for i in range(N):
        b[i] = lo - uI
        b[N + i] = -(hi - uI)


@njit(cache=True)
def axis_solve(Hu_inv, J1, R1, init_rows, Cp, Ci, Cv, Fx, FxrT, r, rd, N, slack_lambda, b0, Bx, lo,
               hi, uI, x0, Xr, Ur, u_prev, max_iter, g, b, x, active, u, J, R, work):
    """One axis QP.  Starts at the minimiser with every slack at 0 (the slack bounds active,
    multipliers = lambda, factorisation J1, R1 precomputed), then iterates."""
    axis_qp_vectors(Fx, FxrT, r, rd, N, slack_lambda, b0, Bx, lo, hi, uI, x0, Xr, Ur, u_prev, g, b)
    n = J1.shape[0]
    ns = slack_lambda.shape[0]
    for i in range(n):
        for j in range(n):
            J[i, j] = J1[i, j]
            R[i, j] = R1[i, j]
    for i in range(N):
        acc = 0.0
        for k in range(N):
            acc -= Hu_inv[i, k] * g[k]
        x[i] = acc
    for i in range(ns):
        x[N + i] = 0.0
        active[i] = init_rows[i]
        u[i] = slack_lambda[i]
    return gi_iterate(J, R, ns, Cp, Ci, Cv, b, max_iter, x, active, u, work)
