"""Numba kernel of the motor-health EKF (thesis 4.7, eq 4.10-4.12).

State x = [w_B (3), f (6), h (6), d_B (3)] (rad/s, N, -, N m); d_B is an external torque.  One call = predict over dt with the
reference thrusts f_ref, then an iterated (Gauss-Newton) EKF update with the three gyro axes
and the collective thrust m a_z.  Everything is in place on x (15,) and P (15, 15).

Discretisation (exact for the linear first-order parts):
    a_i = exp(-dt/tau_i),  f_i+ = f_ref_i + (f_i - f_ref_i) a_i
    fbar_i = f_ref_i + (f_i - f_ref_i) c_i,  c_i = tau_i/dt (1 - a_i)   (mean over the step)
    h+ = hbar + (h - hbar) b,  b = exp(-dt/tau_h)
    w+ = w + dt J^-1 (A3(d) (L(h) * fbar) + d_B - w x J w),   d_B+ = exp(-dt/tau_d) d_B
The moment coefficient of each motor follows the sign of its thrust (direction-aware A(d)).
"""
from __future__ import annotations

import numpy as np
from numba import njit

NX = 18
IW, IF, IH, ID = 0, 3, 9, 15

# layout of the parameter vector
(K_LMAX, K_HBAR, K_TAUH, K_SW, K_SWZ, K_SH, K_RG, K_RT, K_MASS, K_JX, K_JY, K_JZ,
 K_GATE, K_HMIN, K_HMAX, K_TAUD, K_SDXY, K_SDZ, K_NIT) = range(19)
NPAR = 19


@njit(cache=True, inline="always")
def logistic(h, lmax):
    return lmax / (1.0 + np.exp(-h))


@njit(cache=True, inline="always")
def dlogistic(h, lmax):
    e = np.exp(-h)
    d = 1.0 + e
    return lmax * e / (d * d)


@njit(cache=True)
def _inv4(S, Si):
    """Inverse of a 4x4 SPD matrix via Cholesky."""
    L = np.zeros((4, 4))
    for j in range(4):
        t = S[j, j]
        for k in range(j):
            t -= L[j, k] * L[j, k]
        d = np.sqrt(max(t, 1e-300))
        L[j, j] = d
        for i in range(j + 1, 4):
            t = S[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    # inverse of L, then Si = Linv' Linv
    Li = np.zeros((4, 4))
    for i in range(4):
        Li[i, i] = 1.0 / L[i, i]
        for j in range(i):
            t = 0.0
            for k in range(j, i):
                t -= L[i, k] * Li[k, j]
            Li[i, j] = t / L[i, i]
    for i in range(4):
        for j in range(4):
            t = 0.0
            for k in range(max(i, j), 4):
                t += Li[k, i] * Li[k, j]
            Si[i, j] = t


@njit(cache=True)
def ekf_step(x, P, dt, f_ref, gyro, T_meas, par, Apos, Aneg, tau, sig_f, fixed, out_y):
    """Predict + update in place.  Apos/Aneg (3, 6): moment rows of A for +/- thrust.

    tau (6,), sig_f (6,): per-motor thrust time constant and noise density for this step
    (the caller makes them direction-aware).  fixed (6,) bool: failed motors (f = 0, h frozen).
    out_y (4,): normalised innovations (gyro x, y, z, thrust).  Returns the number of updates
    whose influence was limited by the gate."""
    lmax = par[K_LMAX]
    hbar = par[K_HBAR]
    J0, J1, J2 = par[K_JX], par[K_JY], par[K_JZ]
    w0, w1, w2 = x[0], x[1], x[2]
    # ---------------------------------------------------------------- predict
    F = np.zeros((NX, NX))
    Q = np.zeros(NX)
    fbar = np.empty(6)
    c = np.empty(6)
    Lh = np.empty(6)
    dL = np.empty(6)
    M = np.zeros(3)
    A3 = np.empty((3, 6))
    for i in range(6):
        if fixed[i]:
            fr = 0.0
            x[IF + i] = 0.0
        else:
            fr = f_ref[i]
        a = np.exp(-dt / tau[i])
        ci = tau[i] / dt * (1.0 - a)
        fi = x[IF + i]
        fbar[i] = fr + (fi - fr) * ci
        c[i] = ci
        x[IF + i] = fr + (fi - fr) * a
        F[IF + i, IF + i] = a
        if fixed[i]:
            Q[IF + i] = 0.0
        else:
            Q[IF + i] = sig_f[i] * sig_f[i] * tau[i] * 0.5 * (1.0 - a * a)
        hi = x[IH + i]
        Lh[i] = logistic(hi, lmax)
        dL[i] = dlogistic(hi, lmax)
        for k in range(3):
            A3[k, i] = Aneg[k, i] if fbar[i] < 0.0 else Apos[k, i]
            M[k] += A3[k, i] * Lh[i] * fbar[i]
    b = np.exp(-dt / par[K_TAUH])
    qh = par[K_SH] * par[K_SH] * par[K_TAUH] * 0.5 * (1.0 - b * b)
    for i in range(6):
        if fixed[i]:
            F[IH + i, IH + i] = 1.0
            Q[IH + i] = 0.0
        else:
            x[IH + i] = hbar + (x[IH + i] - hbar) * b
            F[IH + i, IH + i] = b
            Q[IH + i] = qh
    # angular rate: w+ = w + dt Jinv (M - w x Jw)
    Jw0, Jw1, Jw2 = J0 * w0, J1 * w1, J2 * w2
    g0 = w1 * Jw2 - w2 * Jw1
    g1 = w2 * Jw0 - w0 * Jw2
    g2 = w0 * Jw1 - w1 * Jw0
    d0, d1, d2 = x[ID], x[ID + 1], x[ID + 2]
    x[0] = w0 + dt * (M[0] + d0 - g0) / J0
    x[1] = w1 + dt * (M[1] + d1 - g1) / J1
    x[2] = w2 + dt * (M[2] + d2 - g2) / J2
    # external torque: first-order Gauss-Markov
    bd = np.exp(-dt / par[K_TAUD])
    for k in range(3):
        x[ID + k] *= bd
        F[ID + k, ID + k] = bd
    qd = par[K_TAUD] * 0.5 * (1.0 - bd * bd)
    Q[ID] = par[K_SDXY] * par[K_SDXY] * qd
    Q[ID + 1] = Q[ID]
    Q[ID + 2] = par[K_SDZ] * par[K_SDZ] * qd
    # d(w x Jw)/dw
    D = np.empty((3, 3))
    D[0, 0] = 0.0
    D[0, 1] = Jw2 - w2 * J1
    D[0, 2] = w1 * J2 - Jw1
    D[1, 0] = w2 * J0 - Jw2
    D[1, 1] = 0.0
    D[1, 2] = Jw0 - w0 * J2
    D[2, 0] = Jw1 - w1 * J0
    D[2, 1] = w0 * J1 - Jw0
    D[2, 2] = 0.0
    Jd = (J0, J1, J2)
    for k in range(3):
        for j in range(3):
            F[k, j] = (1.0 if k == j else 0.0) - dt * D[k, j] / Jd[k]
        F[k, ID + k] = dt / Jd[k]
        for i in range(6):
            F[k, IF + i] = dt * A3[k, i] * Lh[i] * c[i] / Jd[k]
            F[k, IH + i] = dt * A3[k, i] * dL[i] * fbar[i] / Jd[k]
    qw = par[K_SW] * par[K_SW] * dt
    Q[0] = qw
    Q[1] = qw
    Q[2] = par[K_SWZ] * par[K_SWZ] * dt
    # P = F P F' + Q   (F is sparse but 15x15 dense products are cheap)
    FP = np.zeros((NX, NX))
    for i in range(NX):
        for k in range(NX):
            fik = F[i, k]
            if fik != 0.0:
                for j in range(NX):
                    FP[i, j] += fik * P[k, j]
    for i in range(NX):
        for j in range(i, NX):
            t = 0.0
            for k in range(NX):
                fjk = F[j, k]
                if fjk != 0.0:
                    t += FP[i, k] * fjk
            P[i, j] = t
            P[j, i] = t
        P[i, i] += Q[i]
    for i in range(6):
        if fixed[i]:
            for j in range(NX):
                P[IF + i, j] = 0.0
                P[j, IF + i] = 0.0
                P[IH + i, j] = 0.0
                P[j, IH + i] = 0.0
    # ---------------------------------------------------------------- update
    # iterated EKF (Gauss-Newton) over z = [gyro (3), T]; Huber-inflated R from the first pass
    n_it = int(par[K_NIT])
    xbar = x.copy()
    R = np.empty(4)
    R[0] = par[K_RG]
    R[1] = par[K_RG]
    R[2] = par[K_RG]
    R[3] = par[K_RT]
    z = np.empty(4)
    z[0] = gyro[0]
    z[1] = gyro[1]
    z[2] = gyro[2]
    z[3] = T_meas
    Hm = np.zeros((4, NX))
    PHt = np.empty((NX, 4))
    S = np.empty((4, 4))
    Si = np.empty((4, 4))
    Kg = np.empty((NX, 4))
    hx = np.empty(4)
    r = np.empty(4)
    ngated = 0
    gate = par[K_GATE]
    for it in range(n_it):
        # measurement model at the current iterate
        for j in range(NX):
            for m in range(4):
                Hm[m, j] = 0.0
        for k in range(3):
            Hm[k, k] = 1.0
            hx[k] = x[k]
        That = 0.0
        for i in range(6):
            if fixed[i]:
                continue
            hi = x[IH + i]
            fi = x[IF + i]
            Li = logistic(hi, lmax)
            That += Li * fi
            Hm[3, IF + i] = Li
            Hm[3, IH + i] = dlogistic(hi, lmax) * fi
        hx[3] = That
        for a in range(NX):
            for m in range(4):
                t = 0.0
                for j in range(NX):
                    hmj = Hm[m, j]
                    if hmj != 0.0:
                        t += P[a, j] * hmj
                PHt[a, m] = t
        for m in range(4):
            for q in range(4):
                t = 0.0
                for j in range(NX):
                    t += Hm[m, j] * PHt[j, q]
                S[m, q] = t
        if it == 0:
            for m in range(4):
                y = (z[m] - hx[m]) / np.sqrt(S[m, m] + R[m])
                out_y[m] = y
                if abs(y) > gate:
                    ngated += 1
                    R[m] = (S[m, m] + R[m]) * abs(y) / gate - S[m, m]
        for m in range(4):
            S[m, m] += R[m]
        _inv4(S, Si)
        for a in range(NX):
            for m in range(4):
                t = 0.0
                for q in range(4):
                    t += PHt[a, q] * Si[q, m]
                Kg[a, m] = t
        # r = z - h(x_i) - H_i (xbar - x_i)
        for m in range(4):
            t = z[m] - hx[m]
            for j in range(NX):
                t -= Hm[m, j] * (xbar[j] - x[j])
            r[m] = t
        for a in range(NX):
            t = xbar[a]
            for m in range(4):
                t += Kg[a, m] * r[m]
            x[a] = t
        for i in range(6):
            if x[IH + i] < par[K_HMIN]:
                x[IH + i] = par[K_HMIN]
            elif x[IH + i] > par[K_HMAX]:
                x[IH + i] = par[K_HMAX]
    # P = P - K H P  (with the last linearisation)
    for a in range(NX):
        for b in range(a, NX):
            t = 0.0
            for m in range(4):
                t += Kg[a, m] * PHt[b, m]
            P[a, b] -= t
            if b != a:
                P[b, a] -= t
    # keep h in a range where the logistic is not flat (observability) and P symmetric
    for i in range(6):
        if x[IH + i] < par[K_HMIN]:
            x[IH + i] = par[K_HMIN]
        elif x[IH + i] > par[K_HMAX]:
            x[IH + i] = par[K_HMAX]
    for i in range(NX):
        for j in range(i + 1, NX):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s
    return ngated


# constants vector of full_step
(C_FLO, C_FHI, C_ZERO, C_HOLD, C_TAUF, C_TAUR, C_SIGF, C_SIGR, C_MASS, C_NSIG, C_THR, C_MINF, C_LMAX,
 C_STOP, C_TAUS, C_SIGS, C_TAUFD) = range(17)
NC = 17


@njit(cache=True)
def full_step(x, P, dt, f_ref, gyro, acc_z, par, Apos, Aneg, failed, last_sign, rev_timer, count, cst,
              out_y, L, L_lo, L_hi, sig):
    """Direction-aware noise, predict + update, failure test.  Returns (ok, n_gated).

    ok is False when the step produced a non-finite state; x and P are then restored."""
    fr = np.empty(6)
    tau = np.empty(6)
    sgf = np.empty(6)
    for i in range(6):
        v = f_ref[i]
        if v < cst[C_FLO]:
            v = cst[C_FLO]
        elif v > cst[C_FHI]:
            v = cst[C_FHI]
        fr[i] = v
        s = 1.0 if v > cst[C_ZERO] else (-1.0 if v < -cst[C_ZERO] else 0.0)
        if s != 0.0 and last_sign[i] != 0.0 and s != last_sign[i]:
            rev_timer[i] = cst[C_HOLD]          # reference changed sign: the motor is reversing
        elif abs(v) < cst[C_STOP] and rev_timer[i] <= 0.0:
            rev_timer[i] = -cst[C_HOLD]         # commanded to a stop (negative timer): spin-down and
                                                # restart are slower (f ~ w^2 from rest)
        elif rev_timer[i] > 0.0:
            rev_timer[i] = max(rev_timer[i] - dt, 0.0)
        elif rev_timer[i] < 0.0 and abs(v) >= cst[C_STOP]:
            rev_timer[i] = min(rev_timer[i] + dt, 0.0)
        if s != 0.0:
            last_sign[i] = s
        if rev_timer[i] > 0.0:
            tau[i] = cst[C_TAUR]
            sgf[i] = cst[C_SIGR]
        elif rev_timer[i] < 0.0:
            tau[i] = cst[C_TAUS]
            sgf[i] = cst[C_SIGS]
        else:
            # spin-down (|f_ref| below the thrust state) has its own time constant if given
            tau[i] = cst[C_TAUFD] if cst[C_TAUFD] > 0.0 and abs(v) < abs(x[IF + i]) else cst[C_TAUF]
            sgf[i] = cst[C_SIGF]
    x0 = x.copy()
    P0 = P.copy()
    ng = ekf_step(x, P, dt, fr, gyro, cst[C_MASS] * acc_z, par, Apos, Aneg, tau, sgf, failed, out_y)
    ok = True
    for i in range(NX):
        if not np.isfinite(x[i]):
            ok = False
        for j in range(NX):
            if not np.isfinite(P[i, j]):
                ok = False
    if not ok:
        x[:] = x0
        P[:, :] = P0
    lmax = cst[C_LMAX]
    for i in range(6):
        h = x[IH + i]
        s = np.sqrt(max(P[IH + i, IH + i], 0.0))
        sig[i] = s
        L[i] = logistic(h, lmax)
        L_lo[i] = logistic(h - cst[C_NSIG] * s, lmax)
        L_hi[i] = logistic(h + cst[C_NSIG] * s, lmax)
        if ok and (not failed[i]) and L_hi[i] < cst[C_THR] and abs(fr[i]) >= cst[C_MINF]:
            count[i] += 1
        else:
            count[i] = 0
    return ok, ng


@njit(cache=True)
def replay(x, P, last_sign, rev_timer, failed, ring_in, idx, par, Apos, Aneg, cst, gate, weights, out_s, save_x,
           save_P):
    """Run buffered steps ``ring_in[idx]`` (rows dt, acc_z, f_ref (6), gyro (3)) through full_step
    from (x, P, last_sign, rev_timer) in place; out_s[q] = Huber score of step q's normalised
    innovations weighted per measurement (the isolation's model comparison).  If save_x has rows, the state before each
    step is saved there (and P in save_P)."""
    save = save_x.shape[0] >= idx.shape[0]
    count = np.zeros(6, np.int64)
    y = np.zeros(4)
    L = np.empty(6)
    L_lo = np.empty(6)
    L_hi = np.empty(6)
    sig = np.empty(6)
    for q in range(idx.shape[0]):
        if save:
            save_x[q] = x
            save_P[q] = P
        row = ring_in[idx[q]]
        full_step(x, P, row[0], row[2:8], row[8:11], row[1], par, Apos, Aneg, failed, last_sign, rev_timer,
                  count, cst, y, L, L_lo, L_hi, sig)
        sc = 0.0
        for m in range(4):
            a = abs(y[m])
            sc += weights[m] * (a * a if a < gate else 2.0 * gate * a - gate * gate)
        out_s[q] = sc
