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

import math

import numpy as np
from numba import njit

OPTIMAL, INFEASIBLE, MAX_ITER, NUMERICAL = 0, 1, 2, 3


@njit(cache=True, fastmath=False)
def _givens_cols(J, i, j, c, s):
    """Columns (i, j) of the factor <- (c J_i + s J_j, -s J_i + c J_j).

    The factor is stored transposed (row i of ``J`` is column i of J = L^-T Q) so that every
    operation on it runs over contiguous memory.
    """
    n = J.shape[1]
    for r in range(n):
        a = J[i, r]
        b = J[j, r]
        J[i, r] = c * a + s * b
        J[j, r] = -s * a + c * b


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
    # shift columns of R left (column col + 1 is nonzero in rows <= col + 1 only)
    for col in range(k, q - 1):
        for r in range(col + 2):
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
    """Factorisation (J, R) after adding constraints ``init_rows`` (independent of g and b).

    J0 = L^-1 (H = L L'), i.e. the initial factor L^-T stored transposed; returns J likewise.
    """
    n = J0.shape[0]
    J = J0.copy()
    R = np.zeros((n, n))
    d = np.zeros(n)
    q = 0
    for p in init_rows:
        for i in range(n):
            acc = 0.0
            for r in range(n):
                acc += J[i, r] * C[p, r]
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
                    acc += J[i, Ci[t]] * Cv[t]
                d[i] = acc
            for k in range(n):
                z[k] = 0.0
            for i in range(q, n):
                di = d[i]
                for k in range(n):
                    z[k] += di * J[i, k]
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
    J = np.linalg.inv(L)            # L^-T stored transposed
    R = np.zeros((n, n))
    x = -np.linalg.solve(H, g)
    active = np.zeros(n, dtype=np.int64)
    u = np.zeros(n)
    Cp, Ci, Cv = to_csr(np.asarray(C, dtype=float))
    work = np.zeros(4 * n + C.shape[0])
    st, q, it = gi_iterate(J, R, 0, Cp, Ci, Cv, np.asarray(b, dtype=float), max_iter, x, active, u, work)
    return x, int(st), active[:q].copy(), u[:q].copy(), int(it)


@njit(cache=True)
def _eq_solution(J, R, q, active, g, b, x, u, y):
    """x, u of min 1/2 x'Hx + g'x s.t. C_A x = b_A on the q rows ``active`` factorised in (J, R)
    (J'N = [R; 0], J stored transposed): with x = J y, R' y1 = b_A, y2 = -J2' g; R u = y1 + J1' g."""
    n = J.shape[0]
    for i in range(q):                      # R' y1 = b_A (R upper triangular)
        acc = b[active[i]]
        for k in range(i):
            acc -= R[k, i] * y[k]
        y[i] = acc / R[i, i]
    for k in range(n):
        x[k] = 0.0
    for i in range(n):
        jg = 0.0
        for k in range(n):
            jg += J[i, k] * g[k]
        if i < q:
            coef = y[i]
            y[n + i] = y[i] + jg            # right-hand side of R u
        else:
            coef = -jg
        for k in range(n):
            x[k] += coef * J[i, k]
    for i in range(q - 1, -1, -1):          # R u = y1 + J1' g
        acc = y[n + i]
        for k in range(i + 1, q):
            acc -= R[i, k] * u[k]
        u[i] = acc / R[i, i]


@njit(cache=True)
def shift_active(prev, nprev, N, ns, m, out):
    """The previous tick's active rows moved one stage earlier (the horizon advanced by dt): stage k's
    rows become stage k-1's, stage 0's are gone, the new last stage starts with its slack bounds.
    Row layout of :func:`safemav.mpc.model.build_axis` (slack_mode "stage"). Returns the count."""
    fsr = m - ns
    nsoft = ns // N
    c = 0
    for t in range(nprev):
        r = prev[t]
        if r < N:
            if r >= 1:
                out[c] = r - 1
                c += 1
        elif r < 2 * N:
            if r - N >= 1:
                out[c] = r - 1
                c += 1
        elif r < fsr:
            off = r - 2 * N
            pair = off // 2
            k = pair % N
            if k >= 1:
                out[c] = r - 2
                c += 1
        else:
            k = (r - fsr) % N
            if k >= 1:
                out[c] = r - 1
                c += 1
    for j in range(nsoft):                  # the new last stage: its slacks start at 0 (bound active)
        out[c] = fsr + j * N + N - 1
        c += 1
    return c


@njit(cache=True)
def hot_start(J, R, ns, active, u, x, g, b, Cp, Ci, Cv, prev, nprev, y, d):
    """Warm start of the dual active-set method from a guess of the optimal active set ``prev[:nprev]``
    (the previous tick's, shifted: :func:`shift_active`).

    On entry (J, R) factorise the ns slack bounds active[:ns] (the cold start).  The slack bounds not in
    ``prev`` are dropped, the other rows of ``prev`` added, then x and u are the equality-constrained
    minimiser and multipliers on that set; rows with a negative multiplier are dropped (most negative
    first) until u >= 0.  The result is a valid start for :func:`gi_iterate` (x the minimiser on the
    active set, u >= 0), which then finishes as from a cold start: the same optimum, fewer iterations
    when the guess is close.  y: (2n), d: (n) scratch.  Returns q."""
    n = J.shape[0]
    q = ns
    k = 0
    while k < q:                            # drop the slack bounds the guess leaves inactive
        keep = False
        for t in range(nprev):
            if prev[t] == active[k]:
                keep = True
                break
        if keep:
            k += 1
        else:
            q = _drop_constraint(J, R, active, u, q, k)
    for t in range(nprev):                  # add the other rows of the guess
        p = prev[t]
        there = False
        for i in range(q):
            if active[i] == p:
                there = True
                break
        if there or q >= n:
            continue
        for i in range(n):
            acc = 0.0
            for c in range(Cp[p], Cp[p + 1]):
                acc += J[i, Ci[c]] * Cv[c]
            d[i] = acc
        if _add_constraint(J, R, d, q):
            active[q] = p
            q += 1
    while True:
        _eq_solution(J, R, q, active, g, b, x, u, y)
        kmin = -1
        umin = -1e-12
        for i in range(q):
            if u[i] < umin:
                umin = u[i]
                kmin = i
        if kmin < 0:
            return q
        q = _drop_constraint(J, R, active, u, q, kmin)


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
               hi, uI, x0, Xr, Ur, u_prev, max_iter, g, b, x, active, u, J, R, work, nprev):
    """One axis QP.  Starts at the minimiser with every slack at 0 (the slack bounds active,
    multipliers = lambda, factorisation J1, R1 precomputed), then iterates.  With ``nprev`` > 0,
    active[:nprev] on entry is the previous tick's optimal active set: the start is first moved to it,
    shifted by one stage (:func:`hot_start`), unless that is the cold start's set anyway."""
    axis_qp_vectors(Fx, FxrT, r, rd, N, slack_lambda, b0, Bx, lo, hi, uI, x0, Xr, Ur, u_prev, g, b)
    n = J1.shape[0]
    ns = slack_lambda.shape[0]
    m = b.shape[0]
    guess = np.empty(max(nprev, 0) + ns, dtype=np.int64)
    ng = 0
    if nprev > 0:
        ng = shift_active(active, nprev, N, ns, m, guess)
        cold = ng == ns
        for t in range(ng):
            if guess[t] < m - ns:
                cold = False
                break
        if cold:                            # only slack bounds, all of them: the cold start
            ng = 0
    for i in range(n):
        for j in range(n):
            J[i, j] = J1[i, j]
    for i in range(ns):       # R beyond the initial block is written before it is read
        for j in range(ns):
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
    q = ns
    if ng > 0:
        q = hot_start(J, R, ns, active, u, x, g, b, Cp, Ci, Cv, guess, ng, work[:2 * n], work[2 * n:3 * n])
    return gi_iterate(J, R, q, Cp, Ci, Cv, b, max_iter, x, active, u, work)


# ============================================================================ one MPC tick
# (kept in this file on purpose: numba's on-disk cache is invalidated per source file, so the
# tick kernel must live in the same file as the solver it inlines)

G = 9.81


@njit(cache=True)
def _gradient(y, dt, out):
    """np.gradient (first-order one-sided at the ends)."""
    n = y.shape[0]
    if n == 1:
        out[0] = 0.0
        return
    out[0] = (y[1] - y[0]) / dt
    out[n - 1] = (y[n - 1] - y[n - 2]) / dt
    for k in range(1, n - 1):
        out[k] = (y[k + 1] - y[k - 1]) / (2.0 * dt)


@njit(cache=True)
def _quat_from_axes(x0, x1, x2, y0, y1, y2, z0, z1, z2, q):
    """[x, y, z, w] (w >= 0) of the rotation matrix with columns x, y, z."""
    tr = x0 + y1 + z2
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q[0] = (y2 - z1) / s
        q[1] = (z0 - x2) / s
        q[2] = (x1 - y0) / s
        q[3] = 0.25 * s
    elif x0 > y1 and x0 > z2:
        s = math.sqrt(1.0 + x0 - y1 - z2) * 2
        q[0] = 0.25 * s
        q[1] = (y0 + x1) / s
        q[2] = (z0 + x2) / s
        q[3] = (y2 - z1) / s
    elif y1 > z2:
        s = math.sqrt(1.0 + y1 - x0 - z2) * 2
        q[0] = (y0 + x1) / s
        q[1] = 0.25 * s
        q[2] = (z1 + y2) / s
        q[3] = (z0 - x2) / s
    else:
        s = math.sqrt(1.0 + z2 - x0 - y1) * 2
        q[0] = (z0 + x2) / s
        q[1] = (z1 + y2) / s
        q[2] = 0.25 * s
        q[3] = (x1 - y0) / s
    if q[3] < 0:
        for i in range(4):
            q[i] = -q[i]


@njit(cache=True)
def mpc_tick(coef, n_att, dt, r_WB, v_WB, q_WB, w_B, has_w, r_ref, v_ref, a_ref, yaw_cmd,
             u_prev, uI, integ, Hinvs, J1s, R1s, inits, Cps, Cis, Cvs, Fxs, FxrTs, rs, rds, lams, b0s, Bxs, los, his,
             Phis, Gams, dims, max_iter,
             gs, bs, xs, acts, us, Js, Rs, works, refbuf, x0s, Xrs, Urs,
             U, X, r_pred, q_cmd, info, qstat, qprev, hot):
    """Returns nothing; fills U (N,3) QP inputs, X (N+1,nx), r_pred (N+1,3), q_cmd (4),
    info = [roll, pitch, yaw, slack_max, iterations, t_W_z, roll_cmd, pitch_cmd, yaw_cmd_out,
    state_bad, ref_bad, near_gimbal_lock] and qstat (3) per-axis solver status.

    Input checks happen here (cheap in numba): a non-finite / absurd state sets info[9] and a
    non-finite / absurd reference info[10], |pitch| > 85 deg info[11]; the tick then returns
    without touching anything.  Otherwise the bounded integral uI (eq 3.27) is advanced with
    integ = [enabled, k_att, k_thrust, att_max, thrust_max, err_max, dt] and the QPs solved;
    uI is added to U[0] for q_cmd only.
    """
    N = U.shape[0]
    info[9] = 0.0
    info[10] = 0.0
    info[11] = 0.0
    acc = 0.0
    big = 0.0
    for i in range(3):
        acc += r_WB[i] + v_WB[i] + q_WB[i]
        big = max(big, abs(r_WB[i]))
        if has_w:
            acc += w_B[i]
    acc += q_WB[3]
    nq = math.sqrt(q_WB[0] ** 2 + q_WB[1] ** 2 + q_WB[2] ** 2 + q_WB[3] ** 2)
    if not (math.isfinite(acc) and big <= 1e6 and nq > 0.5 and nq < 1.5):
        info[9] = 1.0
        return
    acc = yaw_cmd
    big = 0.0
    for k in range(N + 1):
        for i in range(3):
            acc += r_ref[k, i] + v_ref[k, i] + a_ref[k, i]
            big = max(big, abs(r_ref[k, i]))
    if not (math.isfinite(acc) and big <= 1e6):
        info[10] = 1.0
        return
    qx, qy, qz, qw = q_WB[0] / nq, q_WB[1] / nq, q_WB[2] / nq, q_WB[3] / nq
    if abs(2 * (qw * qy - qz * qx)) > 0.996:
        info[11] = 1.0
        return
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    sp_ = 2 * (qw * qy - qz * qx)
    sp_ = min(1.0, max(-1.0, sp_))
    pitch = math.asin(sp_)
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    vNx = cy * v_WB[0] + sy * v_WB[1]
    vNy = -sy * v_WB[0] + cy * v_WB[1]
    vNz = v_WB[2]
    if has_w:
        sr = math.sin(roll)
        cr = math.cos(roll)
        tp = math.tan(pitch)
        droll = w_B[0] + sr * tp * w_B[1] + cr * tp * w_B[2]
        dpitch = cr * w_B[1] - sr * w_B[2]
    else:
        droll = 0.0
        dpitch = 0.0
    cx_, cy_, cz_ = coef[0], coef[1], coef[2]
    # refbuf rows: 0 px,1 vx,2 th,3 dth,4 ddth, 5 py,6 vy,7 ph,8 dph,9 ddph, 10 pz, 11 vz, 12 T
    for k in range(N + 1):
        dx = r_ref[k, 0] - r_WB[0]
        dy = r_ref[k, 1] - r_WB[1]
        refbuf[0, k] = cy * dx + sy * dy
        refbuf[5, k] = -sy * dx + cy * dy
        refbuf[10, k] = r_ref[k, 2] - r_WB[2]
        vx = cy * v_ref[k, 0] + sy * v_ref[k, 1]
        vy = -sy * v_ref[k, 0] + cy * v_ref[k, 1]
        ax = cy * a_ref[k, 0] + sy * a_ref[k, 1]
        ay = -sy * a_ref[k, 0] + cy * a_ref[k, 1]
        refbuf[1, k] = vx
        refbuf[6, k] = vy
        refbuf[11, k] = v_ref[k, 2]
        refbuf[2, k] = (ax + cx_ * vx) / G
        refbuf[7, k] = -(ay + cy_ * vy) / G
        refbuf[12, k] = a_ref[k, 2] + cz_ * v_ref[k, 2]
    _gradient(refbuf[2, :N + 1], dt, refbuf[3, :N + 1])
    _gradient(refbuf[7, :N + 1], dt, refbuf[8, :N + 1])
    if n_att == 2:
        _gradient(refbuf[3, :N + 1], dt, refbuf[4, :N + 1])
        _gradient(refbuf[8, :N + 1], dt, refbuf[9, :N + 1])
    # integral terms, eq 3.27: error N_r_B - N_r_B^r = -(reference relative to the body, k = 0)
    if integ[0] > 0.0:
        ex = -refbuf[0, 0]
        ey = -refbuf[5, 0]
        ez = -refbuf[10, 0]
        if math.sqrt(ex * ex + ey * ey + ez * ez) <= integ[5]:
            dti = integ[6]
            uI[0] = min(max(uI[0] - integ[1] * ex * dti, -integ[3]), integ[3])
            uI[1] = min(max(uI[1] + integ[1] * ey * dti, -integ[3]), integ[3])
            uI[2] = min(max(uI[2] - integ[2] * ez * dti, -integ[4]), integ[4])
    else:
        uI[0] = 0.0
        uI[1] = 0.0
        uI[2] = 0.0
    # x0, Xr, Ur per axis
    for j in range(2):
        o = 0 if j == 0 else 5
        b0 = coef[3 + 3 * j]
        b1 = coef[4 + 3 * j]
        br = coef[5 + 3 * j]
        na = dims[j, 2]
        x0s[j, 0] = 0.0
        x0s[j, 1] = vNx if j == 0 else vNy
        x0s[j, 2] = pitch if j == 0 else roll
        if n_att == 2:
            x0s[j, 3] = dpitch if j == 0 else droll
        for k in range(1, N + 1):
            base = (k - 1) * na
            Xrs[j, base + 0] = refbuf[o + 0, k]
            Xrs[j, base + 1] = refbuf[o + 1, k]
            Xrs[j, base + 2] = refbuf[o + 2, k]
            if n_att == 2:
                Xrs[j, base + 3] = refbuf[o + 3, k]
        for k in range(N):
            if n_att == 2:
                Urs[j, k] = (refbuf[o + 4, k] + b1 * refbuf[o + 3, k] + b0 * refbuf[o + 2, k]) / br
            else:
                Urs[j, k] = (refbuf[o + 3, k] + b0 * refbuf[o + 2, k]) / br
    x0s[2, 0] = 0.0
    x0s[2, 1] = vNz
    for k in range(1, N + 1):
        Xrs[2, 2 * (k - 1)] = refbuf[10, k]
        Xrs[2, 2 * (k - 1) + 1] = refbuf[11, k]
    for k in range(N):
        Urs[2, k] = refbuf[12, k]
    # three QPs
    slack_max = 0.0
    iters = 0
    col = 0
    for j in range(3):
        n = dims[j, 0]
        m = dims[j, 1]
        na = dims[j, 2]
        ns = dims[j, 3]
        ni = dims[j, 4]
        nprev = qprev[j] if hot else 0
        st, q, it = axis_solve(Hinvs[j, :N, :N], J1s[j, :n, :n], R1s[j, :n, :n], inits[j, :ni],
                               Cps[j, :m + 1], Cis[j], Cvs[j], Fxs[j, :N, :na], FxrTs[j, :N, :N * na], rs[j], rds[j],
                               N, lams[j, :ns], b0s[j, :m], Bxs[j, :m, :na], los[j], his[j], uI[j],
                               x0s[j, :na], Xrs[j, :N * na], Urs[j, :N], u_prev[j], max_iter,
                               gs[j, :n], bs[j, :m], xs[j, :n], acts[j, :n], us[j, :n],
                               Js[j, :n, :n], Rs[j, :n, :n], works[j, :4 * n + m], nprev)
        qstat[j] = st
        qprev[j] = q if st == OPTIMAL else 0       # the next tick starts from this optimum
        iters += it
        for k in range(N):
            U[k, j] = xs[j, k]
        for i in range(ns):
            if xs[j, N + i] > slack_max:
                slack_max = xs[j, N + i]
        # prediction X[:, col:col+na]
        for i in range(na):
            X[0, col + i] = x0s[j, i]
        for k in range(N):
            for i in range(na):
                row = k * na + i
                acc = 0.0
                for l in range(na):
                    acc += Phis[j, row, l] * x0s[j, l]
                for l in range(k + 1):
                    acc += Gams[j, row, l] * xs[j, l]
                X[k + 1, col + i] = acc
        col += na
    ia = dims[0, 2]
    ib = ia + dims[1, 2]
    for k in range(N + 1):
        px = X[k, 0]
        py = X[k, ia]
        r_pred[k, 0] = r_WB[0] + cy * px - sy * py
        r_pred[k, 1] = r_WB[1] + sy * px + cy * py
        r_pred[k, 2] = r_WB[2] + X[k, ib]
    # attitude setpoint from the thrust axis of Ry(theta) Rx(phi) in N, heading yaw_cmd
    th = U[0, 0] + uI[0]
    ph = U[0, 1] + uI[1]
    tNx = math.cos(ph) * math.sin(th)
    tNy = -math.sin(ph)
    tNz = math.cos(ph) * math.cos(th)
    z0 = cy * tNx - sy * tNy
    z1 = sy * tNx + cy * tNy
    z2 = tNz
    # ZYX-consistent heading: x_B = y_c x z_B / |.|, y_c = [-sin yaw, cos yaw, 0]; y_B = z_B x x_B
    yc0 = -math.sin(yaw_cmd)
    yc1 = math.cos(yaw_cmd)
    x0_ = yc1 * z2
    x1_ = -yc0 * z2
    x2_ = yc0 * z1 - yc1 * z0
    nx_ = math.sqrt(x0_ * x0_ + x1_ * x1_ + x2_ * x2_)
    x0_ /= nx_
    x1_ /= nx_
    x2_ /= nx_
    y0 = z1 * x2_ - z2 * x1_
    y1 = z2 * x0_ - z0 * x2_
    y2 = z0 * x1_ - z1 * x0_
    _quat_from_axes(x0_, x1_, x2_, y0, y1, y2, z0, z1, z2, q_cmd)
    a, b_, c_, d_ = q_cmd[0], q_cmd[1], q_cmd[2], q_cmd[3]
    info[0] = roll
    info[1] = pitch
    info[2] = yaw
    info[3] = slack_max
    info[4] = iters
    info[5] = z2
    info[6] = math.atan2(2 * (d_ * a + b_ * c_), 1 - 2 * (a * a + b_ * b_))
    info[7] = math.asin(min(1.0, max(-1.0, 2 * (d_ * b_ - c_ * a))))
    info[8] = math.atan2(2 * (d_ * c_ + a * b_), 1 - 2 * (b_ * b_ + c_ * c_))
