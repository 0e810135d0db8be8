"""One MPC tick in numba: state/reference transformation to frame N, feed-forward references,
three axis QPs, prediction and attitude setpoint.  Pure arithmetic on preallocated arrays.

Layout of the per-axis constant arrays: stacked and zero padded to the largest axis,
``dims[j] = (n, m, na, ns, n_init)``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .qp import axis_solve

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
             u_prev, uI, Hinvs, J1s, R1s, inits, Cps, Cis, Cvs, Fxs, FxrTs, rs, rds, lams, b0s, Bxs, los, his,
             Phis, Gams, dims, max_iter,
             gs, bs, xs, acts, us, Js, Rs, works, refbuf, x0s, Xrs, Urs,
             U, X, r_pred, q_cmd, info, qstat):
    """Returns nothing; fills U (N,3) QP inputs, X (N+1,nx), r_pred (N+1,3), q_cmd (4),
    info = [roll, pitch, yaw, slack_max, iterations, t_W_z, roll_cmd, pitch_cmd, yaw_cmd_out]
    and qstat (3) per-axis solver status.  The integral uI is added to U[0] for q_cmd only.
    """
    N = U.shape[0]
    qx, qy, qz, qw = q_WB[0], q_WB[1], q_WB[2], q_WB[3]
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
        st, q, it = axis_solve(Hinvs[j, :N, :N], J1s[j, :n, :n], R1s[j, :n, :n], inits[j, :ni],
                               Cps[j, :m + 1], Cis[j], Cvs[j], Fxs[j, :N, :na], FxrTs[j, :N, :N * na], rs[j], rds[j],
                               N, lams[j, :ns], b0s[j, :m], Bxs[j, :m, :na], los[j], his[j], uI[j],
                               x0s[j, :na], Xrs[j, :N * na], Urs[j, :N], u_prev[j], max_iter,
                               gs[j, :n], bs[j, :m], xs[j, :n], acts[j, :n], us[j, :n],
                               Js[j, :n, :n], Rs[j, :n, :n], works[j, :4 * n + m])
        qstat[j] = st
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
