"""numba kernel of the plant: one 1 kHz step of motors, battery, wind and rigid body.

Everything lives in two flat float64 arrays so a step is one cheap call:
``S`` (state, layout ``S_*``) and ``P`` (parameters, layout ``P_*``), both built by
:mod:`safemav.sim.core`.  Frames: W is ENU, B is FLU at the CoM, quaternions [x, y, z, w].

Physics per step (dt):
1. motors: eq 2.9 target speed from the command at the battery terminal voltage, first-order
   response with separate up/down time constants; a commanded direction change brakes with the
   slow reversal time constant, stops, waits for the ESC restart, then spins up (thesis 4.5.3);
   eq 2.8 thrust/moment with per-direction coefficients, per-motor efficiency (faults).
2. battery: mechanical power k_M |f| |omega| / efficiency + avionics, equivalent circuit
   V = OCV(SoC) - I R0 - V1, with V1 the RC polarisation voltage.
3. wind: steady + first-order (Dryden-like) gusts.
4. rigid body (eq 4.1 + rotor drag, body drag, rotor gyroscopic and spin-up reaction moments),
   RK4 with motor speeds held over the step.
5. ground contact: resting vehicle held still until the vertical force exceeds its weight;
   touchdown is inelastic (no tunnelling, no bounce), attitude levelled, yaw kept.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

G = 9.81
NPWM = 16   # max voltage points of the eq 2.9 lookup
NOCV = 11

# ------------------------------------------------------------------ state layout
S_R, S_V, S_Q, S_W = 0, 3, 6, 10
S_OMEGA = 13          # 6 signed motor speeds (rad/s)
S_F = 19              # 6 signed motor thrusts (N)
S_RESTART = 25        # 6 restart timers (s)
S_T = 31
S_CHARGE = 32         # charge drawn (C)
S_V1 = 33             # RC polarisation voltage
S_VTERM = 34
S_CURRENT = 35
S_GUST = 36           # 3 gust velocity (W)
S_GROUND = 39         # 1.0 when resting on the ground
S_CRASHED = 40
S_SF = 41             # 3 specific force in B
S_ACC = 44            # 3 acceleration in W
S_ETA = 47            # 6 motor efficiencies
S_IMPACT = 53         # last touchdown speed
S_MEXT = 54           # 3 external moment (B)
S_FEXT = 57           # 3 external force (W)
S_POWER = 60          # electrical power (W)
S_MTOT = 61           # 3 total moment on the body (B), last step
S_FTOT = 64           # 3 total non-gravity force (B), last step
S_DV = 67             # 3 velocity change of contact impulses (W) not yet seen by an IMU sample
S_SIZE = 70

# ------------------------------------------------------------------ parameter layout
P_MASS = 0
P_J = 1               # 9
P_JINV = 10           # 9
P_RPOS = 19           # 18: motor i at P_RPOS + 3 i (relative to CoM)
P_SPIN = 37           # 6
P_KTP = 43            # 6 per-motor k_T+ (scaled)
P_KTN = 49            # 6 per-motor k_T-
P_KMP = 55
P_KMN = 56
P_BIDIR = 57
P_NV = 58
P_PWMV = 59           # 16
P_A2 = 75             # 16
P_A1 = 91             # 16
P_A0 = 107            # 16
P_TAU_UP = 123
P_TAU_DOWN = 124
P_TAU_REV = 125
P_OMEGA_STALL = 126
P_RESTART = 127
P_JROT = 128
P_KRD = 129
P_CDA = 130           # 3
P_RHO = 133
P_WIND = 134          # 3
P_GSIG = 137          # 3
P_GLEN = 140          # 3
P_GROUND_ON = 143
P_GROUND_Z = 144
P_GEAR_H = 145
P_CRASH_V = 146
P_CELLS = 147
P_CAP_C = 148
P_R0 = 149
P_R1 = 150
P_C1 = 151
P_OCV = 152           # 11
P_DRIVE_EFF = 163
P_AVIONICS = 164
P_SIZE = 165


@njit(cache=True)
def omega_target(c, volt, P):
    """|omega| of eq 2.9 for |c| in [0, 1] at terminal voltage volt (sign of c kept).

    Inside the voltage table this equals Propulsion.omega_from_command; below the table the
    lowest-voltage curve is scaled by volt / V_min (an ESC delivers a fixed fraction of V).
    """
    n = int(P[P_NV])
    m = abs(c)
    if m > 1.0:
        m = 1.0
    if m <= 0.0:
        return 0.0
    scale = 1.0
    v = volt
    if v <= P[P_PWMV]:
        scale = max(v, 0.0) / P[P_PWMV]
        v = P[P_PWMV]
    if v >= P[P_PWMV + n - 1]:
        v = P[P_PWMV + n - 1]
    a2 = P[P_A2]
    a1 = P[P_A1]
    a0 = P[P_A0]
    for k in range(n - 1):
        v0 = P[P_PWMV + k]
        v1 = P[P_PWMV + k + 1]
        if v <= v1:
            s = (v - v0) / (v1 - v0)
            a2 = P[P_A2 + k] + s * (P[P_A2 + k + 1] - P[P_A2 + k])
            a1 = P[P_A1 + k] + s * (P[P_A1 + k + 1] - P[P_A1 + k])
            a0 = P[P_A0 + k] + s * (P[P_A0 + k + 1] - P[P_A0 + k])
            break
    else:
        a2 = P[P_A2 + n - 1]
        a1 = P[P_A1 + n - 1]
        a0 = P[P_A0 + n - 1]
    w = a2 * m * m + a1 * m + a0
    if w < 0.0:
        w = 0.0
    w *= scale
    return w if c > 0 else -w


@njit(cache=True)
def _ocv(soc, P):
    s = min(max(soc, 0.0), 1.0) * (NOCV - 1)
    k = int(s)
    if k >= NOCV - 1:
        return P[P_OCV + NOCV - 1] * P[P_CELLS]
    fr = s - k
    return (P[P_OCV + k] + fr * (P[P_OCV + k + 1] - P[P_OCV + k])) * P[P_CELLS]


@njit(cache=True)
def _deriv(x, f, absw, mz_extra, H, S, P, out, fb_out, mb_out):
    """x' of [r, v, q, w] (13) with motor thrusts f held; also total force/moment in B."""
    qx, qy, qz, qw = x[6], x[7], x[8], x[9]
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx /= n
    qy /= n
    qz /= n
    qw /= n
    c00 = 1 - 2 * (qy * qy + qz * qz)
    c01 = 2 * (qx * qy - qz * qw)
    c02 = 2 * (qx * qz + qy * qw)
    c10 = 2 * (qx * qy + qz * qw)
    c11 = 1 - 2 * (qx * qx + qz * qz)
    c12 = 2 * (qy * qz - qx * qw)
    c20 = 2 * (qx * qz - qy * qw)
    c21 = 2 * (qy * qz + qx * qw)
    c22 = 1 - 2 * (qx * qx + qy * qy)
    # air-relative velocity
    awx = x[3] - P[P_WIND] - S[S_GUST]
    awy = x[4] - P[P_WIND + 1] - S[S_GUST + 1]
    awz = x[5] - P[P_WIND + 2] - S[S_GUST + 2]
    abx = c00 * awx + c10 * awy + c20 * awz
    aby = c01 * awx + c11 * awy + c21 * awz
    abz = c02 * awx + c12 * awy + c22 * awz
    fbx = 0.0
    fby = 0.0
    fbz = 0.0
    mbx = 0.0
    mby = 0.0
    mbz = mz_extra
    krd = P[P_KRD]
    for i in range(6):
        rx = P[P_RPOS + 3 * i]
        ry = P[P_RPOS + 3 * i + 1]
        rz = P[P_RPOS + 3 * i + 2]
        fx = -krd * absw[i] * abx
        fy = -krd * absw[i] * aby
        fz = f[i]
        fbx += fx
        fby += fy
        fbz += fz
        mbx += ry * fz - rz * fy
        mby += rz * fx - rx * fz
        mbz += rx * fy - ry * fx
    va = math.sqrt(abx * abx + aby * aby + abz * abz)
    hr = 0.5 * P[P_RHO] * va
    fbx -= hr * P[P_CDA] * abx
    fby -= hr * P[P_CDA + 1] * aby
    fbz -= hr * P[P_CDA + 2] * abz
    wx, wy, wz = x[10], x[11], x[12]
    # rotor gyroscopic moment: -w x (0, 0, H)
    mbx += -wy * H
    mby += wx * H
    mbx += S[S_MEXT]
    mby += S[S_MEXT + 1]
    mbz += S[S_MEXT + 2]
    m = P[P_MASS]
    # world acceleration
    fwx = c00 * fbx + c01 * fby + c02 * fbz + S[S_FEXT]
    fwy = c10 * fbx + c11 * fby + c12 * fbz + S[S_FEXT + 1]
    fwz = c20 * fbx + c21 * fby + c22 * fbz + S[S_FEXT + 2]
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = fwx / m
    out[4] = fwy / m
    out[5] = fwz / m - G
    # q' = 1/2 q (x) [w, 0]
    out[6] = 0.5 * (x[9] * wx + x[7] * wz - x[8] * wy)
    out[7] = 0.5 * (x[9] * wy - x[6] * wz + x[8] * wx)
    out[8] = 0.5 * (x[9] * wz + x[6] * wy - x[7] * wx)
    out[9] = 0.5 * (-x[6] * wx - x[7] * wy - x[8] * wz)
    # Euler: J w' = M - w x J w
    J = P[P_J:P_J + 9]
    jw0 = J[0] * wx + J[1] * wy + J[2] * wz
    jw1 = J[3] * wx + J[4] * wy + J[5] * wz
    jw2 = J[6] * wx + J[7] * wy + J[8] * wz
    tx = mbx - (wy * jw2 - wz * jw1)
    ty = mby - (wz * jw0 - wx * jw2)
    tz = mbz - (wx * jw1 - wy * jw0)
    Ji = P[P_JINV:P_JINV + 9]
    out[10] = Ji[0] * tx + Ji[1] * ty + Ji[2] * tz
    out[11] = Ji[3] * tx + Ji[4] * ty + Ji[5] * tz
    out[12] = Ji[6] * tx + Ji[7] * ty + Ji[8] * tz
    # non-gravity force in B (specific force * m) and moment
    ex = S[S_FEXT]
    ey = S[S_FEXT + 1]
    ez = S[S_FEXT + 2]
    fb_out[0] = fbx + c00 * ex + c10 * ey + c20 * ez
    fb_out[1] = fby + c01 * ex + c11 * ey + c21 * ez
    fb_out[2] = fbz + c02 * ex + c12 * ey + c22 * ez
    mb_out[0] = mbx
    mb_out[1] = mby
    mb_out[2] = mbz


@njit(cache=True)
def step(S, P, cmd, noise, dt):
    """Advance S by dt with normalised motor commands cmd (6,) in [-1, 1]; noise (3,) N(0,1)."""
    volt = S[S_VTERM]
    f = np.empty(6)
    absw = np.empty(6)
    mz = 0.0
    H = 0.0
    macc = 0.0
    pmech = 0.0
    for i in range(6):
        c = cmd[i]
        if not (c == c):        # NaN -> motor off
            c = 0.0
        if c > 1.0:
            c = 1.0
        elif c < -1.0:
            c = -1.0
        if P[P_BIDIR] < 0.5 and c < 0.0:
            c = 0.0
        eta = S[S_ETA + i]
        tgt = omega_target(c, volt, P) if eta > 0.0 else 0.0
        w = S[S_OMEGA + i]
        w0 = w
        stall = P[P_OMEGA_STALL]
        if S[S_RESTART + i] > 0.0:
            S[S_RESTART + i] -= dt
            w = 0.0
        elif abs(w) >= stall and tgt * w < 0.0:
            w = w * math.exp(-dt / P[P_TAU_REV])
            if abs(w) < stall:
                w = 0.0
                S[S_RESTART + i] = P[P_RESTART]
        else:
            tau = P[P_TAU_UP] if abs(tgt) > abs(w) else P[P_TAU_DOWN]
            w = tgt + (w - tgt) * math.exp(-dt / tau)
        S[S_OMEGA + i] = w
        if w >= 0.0:
            fi = eta * P[P_KTP + i] * w * w
            km = P[P_KMP]
        else:
            fi = -eta * P[P_KTN + i] * w * w
            km = P[P_KMN]
        f[i] = fi
        S[S_F + i] = fi
        absw[i] = abs(w)
        s = P[P_SPIN + i]
        mz += s * km * fi
        # rotor spin vector is -s * omega * e_z; body reaction to its acceleration is +J_r s dw/dt
        H += -P[P_JROT] * s * w
        macc += P[P_JROT] * s * (w - w0) / dt
        pmech += km * abs(fi) * abs(w)
    # ---------------- battery
    pel = pmech / P[P_DRIVE_EFF] + P[P_AVIONICS]
    cur = pel / max(volt, 1.0)
    tau1 = P[P_R1] * P[P_C1]
    a1 = math.exp(-dt / tau1)
    S[S_V1] = S[S_V1] * a1 + P[P_R1] * (1.0 - a1) * cur
    S[S_CHARGE] += cur * dt
    soc = 1.0 - S[S_CHARGE] / P[P_CAP_C]
    S[S_VTERM] = max(_ocv(soc, P) - cur * P[P_R0] - S[S_V1], 0.0)
    S[S_CURRENT] = cur
    S[S_POWER] = pel
    # ---------------- gusts (first-order, Dryden-like)
    vair = math.sqrt((S[S_V] - P[P_WIND]) ** 2 + (S[S_V + 1] - P[P_WIND + 1]) ** 2
                     + (S[S_V + 2] - P[P_WIND + 2]) ** 2)
    vref = max(vair, 1.0)
    for k in range(3):
        sig = P[P_GSIG + k]
        if sig > 0.0:
            a = math.exp(-dt * vref / P[P_GLEN + k])
            S[S_GUST + k] = a * S[S_GUST + k] + sig * math.sqrt(1.0 - a * a) * noise[k]
        else:
            S[S_GUST + k] = 0.0
    # ---------------- rigid body, RK4
    x = S[0:13].copy()
    k1 = np.empty(13)
    k2 = np.empty(13)
    k3 = np.empty(13)
    k4 = np.empty(13)
    xt = np.empty(13)
    fb = np.empty(3)
    mb = np.empty(3)
    mzx = mz + macc
    _deriv(x, f, absw, mzx, H, S, P, k1, fb, mb)
    grounded = S[S_GROUND] > 0.5
    if grounded and k1[5] <= 0.0:
        # resting: contact balances everything; stay put
        S[S_V:S_V + 3] = 0.0
        S[S_W:S_W + 3] = 0.0
        qx, qy, qz, qw = S[6], S[7], S[8], S[9]
        S[S_SF] = 2 * (qx * qz - qy * qw) * G
        S[S_SF + 1] = 2 * (qy * qz + qx * qw) * G
        S[S_SF + 2] = (1 - 2 * (qx * qx + qy * qy)) * G
        S[S_ACC:S_ACC + 3] = 0.0
        S[S_MTOT:S_MTOT + 3] = mb
        S[S_FTOT:S_FTOT + 3] = fb
        S[S_T] += dt
        return
    S[S_GROUND] = 0.0
    for j in range(13):
        xt[j] = x[j] + 0.5 * dt * k1[j]
    _deriv(xt, f, absw, mzx, H, S, P, k2, fb, mb)
    for j in range(13):
        xt[j] = x[j] + 0.5 * dt * k2[j]
    _deriv(xt, f, absw, mzx, H, S, P, k3, fb, mb)
    for j in range(13):
        xt[j] = x[j] + dt * k3[j]
    _deriv(xt, f, absw, mzx, H, S, P, k4, fb, mb)
    for j in range(13):
        x[j] = x[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    qn = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    for j in range(6, 10):
        x[j] /= qn
    S[0:13] = x
    S[S_T] += dt
    # ---------------- ground contact
    if P[P_GROUND_ON] > 0.5:
        zc = P[P_GROUND_Z] + P[P_GEAR_H]
        if S[2] < zc:
            vimp = math.sqrt(S[3] ** 2 + S[4] ** 2 + S[5] ** 2)
            S[S_IMPACT] = vimp
            if vimp > P[P_CRASH_V]:
                S[S_CRASHED] = 1.0
            S[2] = zc
            for j in range(3):               # the impulse stops the body: the next IMU sample sees it
                S[S_DV + j] -= S[S_V + j]
            S[S_V:S_V + 3] = 0.0
            S[S_W:S_W + 3] = 0.0
            # level the attitude, keep yaw
            qx, qy, qz, qw = S[6], S[7], S[8], S[9]
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            S[6] = 0.0
            S[7] = 0.0
            S[8] = math.sin(0.5 * yaw)
            S[9] = math.cos(0.5 * yaw)
            S[S_GROUND] = 1.0
            qx, qy, qz, qw = S[6], S[7], S[8], S[9]
            S[S_SF] = 2 * (qx * qz - qy * qw) * G
            S[S_SF + 1] = 2 * (qy * qz + qx * qw) * G
            S[S_SF + 2] = (1 - 2 * (qx * qx + qy * qy)) * G
            S[S_ACC:S_ACC + 3] = 0.0
            return
    # specific force and acceleration at the new state
    _deriv(x, f, absw, mzx, H, S, P, k1, fb, mb)
    m = P[P_MASS]
    S[S_SF] = fb[0] / m
    S[S_SF + 1] = fb[1] / m
    S[S_SF + 2] = fb[2] / m
    S[S_ACC] = k1[3]
    S[S_ACC + 1] = k1[4]
    S[S_ACC + 2] = k1[5]
    S[S_MTOT:S_MTOT + 3] = mb
    S[S_FTOT:S_FTOT + 3] = fb


@njit(cache=True)
def step_n(S, P, cmd, noise, dt, n):
    """n steps with a constant command; noise is (n, 3)."""
    for k in range(n):
        step(S, P, cmd, noise[k], dt)
