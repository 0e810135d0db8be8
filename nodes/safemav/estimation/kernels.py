"""Numba kernels of the error-state EKF (thesis 2.4.1): one IMU step and one pose update.

Nominal state x (23,), stored row-wise in a history array X[slot]:
    0:3 W_r_S, 3:6 W_v_S, 6:10 q_WS [x,y,z,w], 10:13 b_omega, 13:16 b_a, 16:19 S_r_V, 19:23 q_SV
Error state dx (21,) (eq 2.23b), covariance P[slot] (21, 21):
    0:3 dr, 3:6 dv, 6:9 dtheta_WS, 9:12 db_omega, 12:15 db_a, 15:18 dr_SV, 18:21 dtheta_SV
Orientation errors are right (local) perturbations, q = q_bar ⊗ Exp(dtheta), i.e. the box-plus of
``safemav.common.quat``; bias errors are b = b_bar + db.

All kernels read their inputs into locals before writing, so input and output slots may alias.

Notes against the thesis text (2.4.1):
* eq 2.20b writes C_WB; the IMU state is of S, so C_WS is meant (and used).
* eq 2.20c has +db_omega; with b = b_bar + db and w = w~ - b the error rate is -db_omega (used here;
  checked against numerical differentiation in the tests).
* eq 2.25b/2.26b use 2 [dq]_1:3; Log(dq) is used (identical to first order, exact for large errors).
* Update step 5 uses the Joseph form (I-KH) P (I-KH)' + K R K' (same value, stays SPD).
* Q_c of eq 2.21 is discretised as the integrated white noise of a constant-acceleration model
  (dt^3/3, dt^2/2, dt blocks) and the exact bounded-random-walk variance tau/2 (1 - e^(-2 dt/tau)).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

NX = 23
NE = 21

# prm layout (float64 array)
P_SG2, P_SA2, P_SBG2, P_SBA2, P_TAU, P_G, P_SR2, P_SQ2 = range(8)
N_PRM = 8


@njit(cache=True)
def qmul(p, q):
    px, py, pz, pw = p[0], p[1], p[2], p[3]
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    out = np.empty(4)
    out[0] = pw * qx + px * qw + py * qz - pz * qy
    out[1] = pw * qy - px * qz + py * qw + pz * qx
    out[2] = pw * qz + px * qy - py * qx + pz * qw
    out[3] = pw * qw - px * qx - py * qy - pz * qz
    return out


@njit(cache=True)
def qconj(q):
    out = np.empty(4)
    out[0] = -q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = q[3]
    return out


@njit(cache=True)
def qnormalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / n


@njit(cache=True)
def qexp(th):
    a = math.sqrt(th[0] * th[0] + th[1] * th[1] + th[2] * th[2])
    out = np.empty(4)
    if a < 1e-9:
        out[0] = 0.5 * th[0]
        out[1] = 0.5 * th[1]
        out[2] = 0.5 * th[2]
        out[3] = 1.0
        return qnormalize(out)
    s = math.sin(0.5 * a) / a
    out[0] = th[0] * s
    out[1] = th[1] * s
    out[2] = th[2] * s
    out[3] = math.cos(0.5 * a)
    return out


@njit(cache=True)
def qlog(q):
    sgn = 1.0 if q[3] >= 0 else -1.0
    x, y, z, w = sgn * q[0], sgn * q[1], sgn * q[2], sgn * q[3]
    n = math.sqrt(x * x + y * y + z * z)
    out = np.empty(3)
    if n < 1e-9:
        out[0] = 2.0 * x
        out[1] = 2.0 * y
        out[2] = 2.0 * z
        return out
    f = 2.0 * math.atan2(n, w) / n
    out[0] = f * x
    out[1] = f * y
    out[2] = f * z
    return out


@njit(cache=True)
def qmat(q):
    """C_AB of q_AB."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    C = np.empty((3, 3))
    C[0, 0] = 1 - 2 * (y * y + z * z)
    C[0, 1] = 2 * (x * y - z * w)
    C[0, 2] = 2 * (x * z + y * w)
    C[1, 0] = 2 * (x * y + z * w)
    C[1, 1] = 1 - 2 * (x * x + z * z)
    C[1, 2] = 2 * (y * z - x * w)
    C[2, 0] = 2 * (x * z - y * w)
    C[2, 1] = 2 * (y * z + x * w)
    C[2, 2] = 1 - 2 * (x * x + y * y)
    return C


@njit(cache=True)
def skew(v):
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


@njit(cache=True)
def transition(x, a0, w0, a1, w1, dt, prm, xo, F):
    """Nominal IMU step of eq 2.19 (noise-free) from x to xo and its error Jacobian F (15x15).

    The IMU signal is taken as linear between the two samples (a0, w0) at the start and (a1, w1)
    at the end of the step: the orientation turns by the mean rate, velocity and position use the
    trapezoid / exact-for-linear-acceleration rules.  F is the exact linearisation of this discrete
    map (except d q1 / d b_omega, which uses J_r(w dt) ~ I), the discrete F_k of eq 2.21-2.22.
    """
    q = x[6:10]
    bg = x[10:13]
    ba = x[13:16]
    wm = np.empty(3)
    for i in range(3):
        wm[i] = 0.5 * (w0[i] + w1[i]) - bg[i]
    dq = qexp(wm * dt)
    R = qmat(dq)
    q1 = qnormalize(qmul(q, dq))
    C0 = qmat(q)
    C1 = qmat(q1)
    ah0 = a0 - ba
    ah1 = a1 - ba
    aW0 = C0 @ ah0
    aW1 = C1 @ ah1
    aW0[2] -= prm[P_G]
    aW1[2] -= prm[P_G]
    e = math.exp(-dt / prm[P_TAU])
    dt2 = dt * dt
    for i in range(3):
        xo[i] = x[i] + x[3 + i] * dt + dt2 / 6.0 * (2.0 * aW0[i] + aW1[i])
        xo[3 + i] = x[3 + i] + 0.5 * dt * (aW0[i] + aW1[i])
        xo[10 + i] = bg[i]
        xo[13 + i] = e * ba[i]
        xo[16 + i] = x[16 + i]
    xo[6:10] = q1
    xo[19:23] = x[19:23]

    S0 = C0 @ skew(ah0)
    S1 = C1 @ skew(ah1)
    S1R = S1 @ R.T
    F[:, :] = 0.0
    for i in range(15):
        F[i, i] = 1.0
    for i in range(3):
        F[i, 3 + i] = dt
        F[9 + i, 9 + i] = 1.0
        F[12 + i, 12 + i] = e
        F[6 + i, 9 + i] = -dt
        for j in range(3):
            F[i, 6 + j] = -dt2 / 6.0 * (2.0 * S0[i, j] + S1R[i, j])
            F[3 + i, 6 + j] = -0.5 * dt * (S0[i, j] + S1R[i, j])
            F[6 + i, 6 + j] = R[j, i]
            F[i, 9 + j] = dt2 * dt / 6.0 * S1[i, j]
            F[3 + i, 9 + j] = 0.5 * dt2 * S1[i, j]
            F[i, 12 + j] = -dt2 / 6.0 * (2.0 * C0[i, j] + C1[i, j])
            F[3 + i, 12 + j] = -0.5 * dt * (C0[i, j] + C1[i, j])


@njit(cache=True)
def step(X, P, si, so, a0, w0, a1, w1, dt, prm):
    """Propagate state and covariance of slot si over dt into slot so (P = F P F' + L Q L')."""
    x = X[si].copy()
    Pin = P[si].copy()
    xo = np.empty(NX)
    F = np.empty((15, 15))
    transition(x, a0, w0, a1, w1, dt, prm, xo, F)
    X[so, :] = xo
    A = np.ascontiguousarray(Pin[0:15, 0:15])
    B = np.ascontiguousarray(Pin[0:15, 15:21])
    Pn = F @ A @ F.T
    sa2, sg2, sbg2, sba2 = prm[P_SA2], prm[P_SG2], prm[P_SBG2], prm[P_SBA2]
    tau = prm[P_TAU]
    qba = sba2 * 0.5 * tau * (1.0 - math.exp(-2.0 * dt / tau))
    for i in range(3):
        # discrete equivalent of L_c Q_c L_c' (integrated white acceleration for r, v)
        Pn[i, i] += sa2 * dt * dt * dt / 3.0
        Pn[i, 3 + i] += sa2 * dt * dt / 2.0
        Pn[3 + i, i] += sa2 * dt * dt / 2.0
        Pn[3 + i, 3 + i] += sa2 * dt
        Pn[6 + i, 6 + i] += sg2 * dt
        Pn[9 + i, 9 + i] += sbg2 * dt
        Pn[12 + i, 12 + i] += qba
    Po = P[so]
    for i in range(15):
        for j in range(i, 15):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Po[i, j] = v
            Po[j, i] = v
    FB = F @ B
    for i in range(15):
        for j in range(6):
            Po[i, 15 + j] = FB[i, j]
            Po[15 + j, i] = FB[i, j]
    for i in range(6):
        for j in range(6):
            Po[15 + i, 15 + j] = Pin[15 + i, 15 + j]


@njit(cache=True)
def residual_jacobian(x, zr, zq, y, H):
    """Residual y (6,) of eq 2.26 (orientation part as Log, = 2 vec for small errors) and H (6x21)."""
    r = x[0:3]
    q = x[6:10]
    rsv = x[16:19]
    qsv = x[19:23]
    C = qmat(q)
    Csv = qmat(qsv)
    pr = r + C @ rsv
    for i in range(3):
        y[i] = zr[i] - pr[i]
    yq = qlog(qmul(qconj(qmul(q, qsv)), zq))
    y[3:6] = yq
    H[:, :] = 0.0
    Cs = C @ skew(rsv)
    for i in range(3):
        H[i, i] = 1.0
        H[3 + i, 18 + i] = 1.0
        for j in range(3):
            H[i, 6 + j] = -Cs[i, j]
            H[i, 15 + j] = C[i, j]
            H[3 + i, 6 + j] = Csv[j, i]


@njit(cache=True)
def inject(x, dx):
    """x ⊞ dx (eq 2.23, 'update the state estimate' step 4)."""
    for i in range(3):
        x[i] += dx[i]
        x[3 + i] += dx[3 + i]
        x[10 + i] += dx[9 + i]
        x[13 + i] += dx[12 + i]
        x[16 + i] += dx[15 + i]
    x[6:10] = qnormalize(qmul(x[6:10], qexp(dx[6:9])))
    x[19:23] = qnormalize(qmul(x[19:23], qexp(dx[18:21])))


@njit(cache=True)
def update(X, P, s, zr, zq, prm, gate, out):
    """Pose update of slot s in place.  out[0] = NIS.  Returns 1 accepted, 0 gated, -1 numerical."""
    x = X[s]
    Pm = P[s]
    y = np.empty(6)
    H = np.empty((6, NE))
    residual_jacobian(x, zr, zq, y, H)
    PHt = Pm @ H.T
    S = H @ PHt
    sr2 = prm[P_SR2]
    sq2 = prm[P_SQ2]
    for i in range(3):
        S[i, i] += sr2
        S[3 + i, 3 + i] += sq2
    for i in range(6):
        for j in range(6):
            if not math.isfinite(S[i, j]):
                out[0] = np.nan
                return -1
    Sinv = np.linalg.inv(S)
    nis = y @ (Sinv @ y)
    out[0] = nis
    if not math.isfinite(nis) or nis < 0.0:
        return -1
    if gate > 0.0 and nis > gate:
        return 0
    K = PHt @ Sinv
    dx = K @ y
    # Joseph form (I - K H) P (I - K H)' + K R K' for numerical robustness
    IKH = -K @ H
    for i in range(NE):
        IKH[i, i] += 1.0
    Pn = IKH @ Pm @ IKH.T
    KR = K.copy()
    for j in range(3):
        for i in range(NE):
            KR[i, j] *= sr2
            KR[i, 3 + j] *= sq2
    Pn += KR @ K.T
    for i in range(NE):
        for j in range(i, NE):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pm[i, j] = v
            Pm[j, i] = v
    inject(x, dx)
    return 1


@njit(cache=True)
def body_output(x, P, a_S, w_meas, dt, prm, q_BS, r_BS, gyro_var):
    """State of the body frame B from the IMU state (optionally extrapolated by dt with the last
    IMU sample) and the Odometry covariances.  Returns
    (r_WS, v_WS, q_WS, r_WB, v_WB, v_B, q_WB, w_B, pose_cov (6x6), twist_cov (6x6)).
    pose_cov: [dr_WB; dphi] with the rotation error dphi about the W axes (q = Exp(dphi) ⊗ q_bar);
    twist_cov: [v_B; w_B] in B (lever-arm term of v_B neglected; w_B includes gyro white noise)."""
    r_WS = x[0:3].copy()
    v_WS = x[3:6].copy()
    q_WS = x[6:10].copy()
    w_S = w_meas - x[10:13]
    if dt > 0.0:
        aW = qmat(q_WS) @ (a_S - x[13:16])
        aW[2] -= prm[P_G]
        for i in range(3):
            r_WS[i] += v_WS[i] * dt + 0.5 * aW[i] * dt * dt
            v_WS[i] += aW[i] * dt
        q_WS = qnormalize(qmul(q_WS, qexp(w_S * dt)))
    C_WS = qmat(q_WS)
    C_BS = qmat(q_BS)
    q_WB = qnormalize(qmul(q_WS, qconj(q_BS)))
    C_WB = C_WS @ C_BS.T
    w_B = C_BS @ w_S
    lever = C_WB @ r_BS
    r_WB = r_WS - lever
    wxr = np.empty(3)
    wxr[0] = w_B[1] * r_BS[2] - w_B[2] * r_BS[1]
    wxr[1] = w_B[2] * r_BS[0] - w_B[0] * r_BS[2]
    wxr[2] = w_B[0] * r_BS[1] - w_B[1] * r_BS[0]
    v_WB = v_WS - C_WB @ wxr
    v_B = C_WB.T @ v_WB
    Jp = np.zeros((6, NE))
    Sl = skew(lever) @ C_WS
    Jt = np.zeros((6, NE))
    CBW = C_BS @ C_WS.T
    Sv = C_BS @ skew(C_WS.T @ v_WS)
    for i in range(3):
        Jp[i, i] = 1.0
        for j in range(3):
            Jp[i, 6 + j] = Sl[i, j]
            Jp[3 + i, 6 + j] = C_WS[i, j]
            Jt[i, 3 + j] = CBW[i, j]
            Jt[i, 6 + j] = Sv[i, j]
            Jt[3 + i, 9 + j] = -C_BS[i, j]
    pc = Jp @ P @ Jp.T
    tc = Jt @ P @ Jt.T
    for i in range(3):
        tc[3 + i, 3 + i] += gyro_var
    pose_cov = 0.5 * (pc + pc.T)
    twist_cov = 0.5 * (tc + tc.T)
    return r_WS, v_WS, q_WS, r_WB, v_WB, v_B, q_WB, w_B, pose_cov, twist_cov
