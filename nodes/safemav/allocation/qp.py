"""Numba kernels: box-constrained QPs of the control allocation, one per direction pattern.

Each pattern p (bit i set = motor i reversed) gives the strictly convex QP

    min_f  f' H_p f + 2 g_p' f + u' W u      s.t.  lo_p <= f <= hi_p,
    H_p = A_p' W A_p + lambda I,   g_p = -A_p' W u,

solved by a primal active-set method from the feasible start clip(H_p^-1 (-g_p)).  A
primal method never leaves the box, so every returned f is feasible even if the iteration
limit is hit (it then returns its last, feasible, iterate and flags it).
"""
from __future__ import annotations

import numpy as np
from numba import njit

N = 6
MAX_ITER = 40


@njit(cache=True, inline="always")
def _chol_solve(Hff, rhs, n, L, y):
    """Solve Hff x = rhs (n x n SPD, in the leading block) in place of rhs; False if not SPD."""
    for j in range(n):
        s = Hff[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 1e-300:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = Hff[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    for i in range(n):
        t = rhs[i]
        for k in range(i):
            t -= L[i, k] * y[k]
        y[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, n):
            t -= L[k, i] * rhs[k]
        rhs[i] = t / L[i, i]
    return True


@njit(cache=True)
def solve_box_qp(H, Hinv, g, lo, hi, x):
    """One box QP (n = 6).  Writes x; returns the iteration count (>= MAX_ITER: not converged)."""
    n = N
    # state: 0 free, -1 at lower bound, +1 at upper bound, 2 fixed (lo == hi)
    st = np.zeros(n, np.int64)
    for i in range(n):
        t = 0.0
        for j in range(n):
            t -= Hinv[i, j] * g[j]
        if hi[i] - lo[i] <= 0.0:
            x[i] = lo[i]
            st[i] = 2
        elif t <= lo[i]:
            x[i] = lo[i]
            st[i] = -1
        elif t >= hi[i]:
            x[i] = hi[i]
            st[i] = 1
        else:
            x[i] = t
    nfree = 0
    for i in range(n):
        if st[i] == 0:
            nfree += 1
    if nfree == n:
        return 0
    idx = np.empty(n, np.int64)
    Hff = np.empty((n, n))
    L = np.empty((n, n))
    rhs = np.empty(n)
    y = np.empty(n)
    it = 0
    while it < MAX_ITER:
        it += 1
        # --- equality-constrained minimiser over the free set
        m = 0
        for i in range(n):
            if st[i] == 0:
                idx[m] = i
                m += 1
        ok = True
        if m > 0:
            for a in range(m):
                i = idx[a]
                t = -g[i]
                for j in range(n):
                    if st[j] != 0:
                        t -= H[i, j] * x[j]
                rhs[a] = t
                for b in range(m):
                    Hff[a, b] = H[i, idx[b]]
            ok = _chol_solve(Hff, rhs, m, L, y)
        if not ok:
            return MAX_ITER + 1
        # --- step towards it; stop at the first blocking bound
        alpha = 1.0
        block = -1
        for a in range(m):
            i = idx[a]
            p = rhs[a] - x[i]
            if p < 0.0 and rhs[a] < lo[i]:
                s = (lo[i] - x[i]) / p
                if s < alpha:
                    alpha = s
                    block = a
            elif p > 0.0 and rhs[a] > hi[i]:
                s = (hi[i] - x[i]) / p
                if s < alpha:
                    alpha = s
                    block = a
        if alpha < 0.0:
            alpha = 0.0
        for a in range(m):
            i = idx[a]
            x[i] = x[i] + alpha * (rhs[a] - x[i])
        if block >= 0:
            i = idx[block]
            if rhs[block] < lo[i]:
                x[i] = lo[i]
                st[i] = -1
            else:
                x[i] = hi[i]
                st[i] = 1
            continue
        # --- at the subspace minimiser: check multipliers of the bounds held
        worst = -1
        wval = -1e-12
        for i in range(n):
            if st[i] == -1 or st[i] == 1:
                gr = g[i]
                for j in range(n):
                    gr += H[i, j] * x[j]
                mu = gr if st[i] == -1 else -gr
                if mu < wval:
                    wval = mu
                    worst = i
        if worst < 0:
            return it
        st[worst] = 0
    return it


@njit(cache=True)
def solve_patterns(u, W, Hs, Hinvs, AtWs, As, lam, lo, hi, allowed, F, cost, err, iters):
    """Solve every allowed pattern.  Fills F (P,6), cost (P,), err (P,) = |A f - u|_W^2."""
    P = Hs.shape[0]
    uWu = 0.0
    for k in range(4):
        uWu += W[k] * u[k] * u[k]
    g = np.empty(N)
    r = np.empty(4)
    for p in range(P):
        if not allowed[p]:
            cost[p] = np.inf
            err[p] = np.inf
            iters[p] = 0
            continue
        for i in range(N):
            t = 0.0
            for k in range(4):
                t -= AtWs[p, i, k] * u[k]
            g[i] = t
        iters[p] = solve_box_qp(Hs[p], Hinvs[p], g, lo[p], hi[p], F[p])
        # residual and cost evaluated directly (no cancellation)
        e = 0.0
        for k in range(4):
            t = -u[k]
            for i in range(N):
                t += As[p, k, i] * F[p, i]
            r[k] = t
            e += W[k] * t * t
        nf = 0.0
        for i in range(N):
            nf += F[p, i] * F[p, i]
        err[p] = e
        cost[p] = e + lam * nf
    return uWu


@njit(cache=True)
def select_pattern(cost, err, F, dirs, allowed, prev_dir, age, t_hyst, n_levels, eps, ztol, tie_rel, margin):
    """Cheapest pattern honouring the t_hyst hysteresis (thesis 4.5.3).

    A motor 'changes direction' in pattern p if its direction bit differs from prev_dir and its
    thrust is non-zero (a stopped motor need not reverse).  A change of motor i is allowed at
    hysteresis level t_h only if age[i] >= t_h (time since its last reversal).  Levels t_hyst,
    t_hyst/2, ..., 0; the first level whose best pattern is within eps (weighted error) of the
    global optimum's error is accepted.  Ties (relative tie_rel) go to fewer changes, then
    fewer reversed motors.  Outside the lock, a pattern that reverses any motor must beat the
    others by ``margin`` (cost units): a hysteresis band against needless reversals.
    Returns (pattern, level).
    """
    P = cost.shape[0]
    nchg = np.zeros(P, np.int64)
    nrev = np.zeros(P, np.int64)
    minage = np.empty(P)
    for p in range(P):
        ma = np.inf
        c = 0
        q = 0
        for i in range(N):
            if dirs[p, i]:
                q += 1
            if dirs[p, i] != prev_dir[i] and abs(F[p, i]) > ztol:
                c += 1
                if age[i] < ma:
                    ma = age[i]
        nchg[p] = c
        nrev[p] = q
        minage[p] = ma
    # global optimum's error (for the acceptance test)
    cbest = np.inf
    pbest = -1
    for p in range(P):
        if allowed[p] and cost[p] < cbest:
            cbest = cost[p]
            pbest = p
    if pbest < 0:
        return -1, -1
    ebest = err[pbest]
    for lev in range(n_levels + 1):
        th = t_hyst * 0.5 ** lev if lev < n_levels else 0.0
        cmin = np.inf
        for p in range(P):
            if allowed[p] and minage[p] >= th:
                ce = cost[p] + (margin if nchg[p] > 0 else 0.0)
                if ce < cmin:
                    cmin = ce
        if cmin == np.inf:
            continue
        tol = tie_rel * (1.0 + abs(cmin))
        pick = -1
        for p in range(P):
            if allowed[p] and minage[p] >= th and cost[p] + (margin if nchg[p] > 0 else 0.0) <= cmin + tol:
                if pick < 0 or nchg[p] < nchg[pick] or (nchg[p] == nchg[pick] and nrev[p] < nrev[pick]):
                    pick = p
        if lev == n_levels or err[pick] - ebest <= eps:
            return pick, lev
    return pbest, n_levels
