"""The emulated PixRacer's own attitude estimate (issue 19): the inner loop flies on it, not on the truth."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from safemav.common import quat
from safemav.sim.core import Plant
from safemav.sim.emulator import Px4Emulator
from safemav.sim.px4_attitude import Px4Attitude, Px4AttitudeParams

G = 9.81
DT = 0.004          # the 250 Hz rate loop


def _angle(a, b) -> float:
    e = quat.multiply(quat.conjugate(a), b)
    return 2.0 * math.degrees(math.atan2(np.linalg.norm(e[:3]), abs(e[3])))


def _tilt_yaw(q, truth):
    c = quat.to_matrix(q)[:, 2] @ quat.to_matrix(truth)[:, 2]
    return math.degrees(math.acos(min(1.0, c))), abs(math.degrees(quat.yaw(q) - quat.yaw(truth)))


def test_accelerometer_and_heading_pull_a_wrong_estimate_to_the_truth_at_their_weights():
    """Without the bias state both corrections are first order: tilt at ATT_W_ACC, heading at ATT_W_EXT_HDG."""
    p = dataclasses.replace(Px4AttitudeParams(), w_gyro_bias=0.0)
    est = Px4Attitude(p)
    truth = quat.from_euler(0.0, 0.0, 0.3)
    est.reset(quat.multiply(truth, quat.from_euler(math.radians(10.0), math.radians(-6.0), 0.2)))
    tilt0, yaw0 = _tilt_yaw(est.q_WB, truth)
    acc_B = quat.to_matrix(truth).T @ np.array([0.0, 0.0, G])
    at = {}
    for k in range(1, int(40.0 / DT) + 1):
        est.update(DT, np.zeros(3), acc_B, np.zeros(3), 0.3)
        at[k] = _tilt_yaw(est.q_WB, truth)
    assert tilt0 > 10.0 and yaw0 > 10.0
    tilt_5, _ = at[int(5.0 / DT)]
    _, yaw_10 = at[int(10.0 / DT)]
    assert abs(tilt_5 / tilt0 - math.exp(-5.0 * p.w_acc)) < 0.08, tilt_5 / tilt0
    assert abs(yaw_10 / yaw0 - math.exp(-10.0 * p.w_ext_hdg)) < 0.08, yaw_10 / yaw0
    assert at[int(40.0 / DT)][0] < 0.01 * tilt0 and at[int(40.0 / DT)][1] < 0.05 * yaw0
    # with the bias state the same error is partly learnt as a bias first, and still goes away
    est = Px4Attitude(Px4AttitudeParams())
    est.reset(quat.multiply(truth, quat.from_euler(math.radians(10.0), math.radians(-6.0), 0.2)))
    for _ in range(int(60.0 / DT)):
        est.update(DT, np.zeros(3), acc_B, np.zeros(3), 0.3)
    t, y = _tilt_yaw(est.q_WB, truth)
    assert t < 0.05 * tilt0 and y < 0.1 * yaw0 and np.abs(est.bias_B).max() < 0.003


def test_the_gyro_propagates_the_estimate_with_the_truth_in_the_body_frame():
    est = Px4Attitude(dataclasses.replace(Px4AttitudeParams(), w_acc=0.0, w_ext_hdg=0.0))
    q = quat.from_euler(0.2, -0.1, 1.0)
    est.reset(q)
    w_B = np.array([0.3, -0.5, 0.8])
    for _ in range(500):
        q = quat.multiply(q, quat.exp(w_B * DT))      # body-frame increment
        est.update(DT, w_B, np.zeros(3))
    assert _angle(est.q_WB, q) < 1e-6
    # the rate loop's gyro is low-passed at IMU_GYRO_CUTOFF: it has reached a constant rate
    assert np.allclose(est.w_B, w_B, atol=1e-9)


def test_the_rate_low_pass_delays_a_step_by_its_cutoff():
    est = Px4Attitude(Px4AttitudeParams(gyro_cutoff_hz=40.0))
    est.reset(np.array([0.0, 0.0, 0.0, 1.0]))
    dt = 0.0005
    ys = []
    for _ in range(200):
        est.update(dt, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, G]))
        ys.append(est.w_B[0])
    t63 = (np.argmax(np.array(ys) >= 1.0 - math.exp(-1.0)) + 1) * dt
    assert abs(t63 - 1.0 / (2 * math.pi * 40.0)) < 0.0006


def test_a_gyro_bias_is_learnt_and_the_acceleration_compensation_keeps_a_steady_turn_level():
    p = Px4AttitudeParams()
    bias = np.array([0.02, -0.015, 0.01])
    est = Px4Attitude(p)
    est.reset(np.array([0.0, 0.0, 0.0, 1.0]))
    acc = np.array([0.0, 0.0, G])
    for _ in range(int(120.0 / DT)):
        est.update(DT, bias, acc, np.zeros(3), 0.0)
    assert np.allclose(est.bias_B, -bias, atol=0.003), est.bias_B
    assert _angle(est.q_WB, np.array([0.0, 0.0, 0.0, 1.0])) < 0.3
    # 2 m/s^2 of sustained acceleration along x_W with the matching 11.5 deg pitch: with ATT_ACC_COMP the
    # estimate stays on the truth, without it the accelerometer drags it towards level
    a_W = np.array([2.0, 0.0, 0.0])
    f_W = a_W + [0.0, 0.0, G]
    pitch = math.atan2(f_W[0], f_W[2])
    truth = quat.from_euler(0.0, pitch, 0.0)
    f_B = quat.to_matrix(truth).T @ f_W
    out = {}
    for comp in (True, False):
        e = Px4Attitude(dataclasses.replace(p, acc_comp=comp))
        e.reset(truth)
        for _ in range(int(10.0 / DT)):
            e.update(DT, np.zeros(3), f_B, a_W, 0.0)
        out[comp] = _angle(e.q_WB, truth)
    assert out[True] < 0.05 and out[False] > 5.0, out


def test_the_emulated_inner_loop_flies_on_its_estimate_and_holds_the_hover():
    """PX4's hold controller (AUTO.LOITER after a take-off) on the flight controller's own estimate: the
    attitude it flies on differs from the plant's by its noise, and the hover still holds."""
    plant = Plant(seed=3)
    emu = Px4Emulator(plant, udp=None, bind=None)
    assert emu.p.px4.attitude.enabled
    emu.fcu.takeoff(plant.t, plant.state, 1.5)
    errs, att = [], []
    while plant.t < 12.0:
        info = emu.tick()
        if plant.t > 6.0:
            errs.append(np.linalg.norm(info.truth.r_WB - [0, 0, 1.5]))
            q_fc, w_fc = emu.fcu_attitude()
            att.append((_angle(q_fc, info.truth.q_WB), np.linalg.norm(w_fc - info.truth.w_B)))
    a = np.array(att)
    assert 0.0 < np.median(a[:, 0]) < 1.0 and np.median(a[:, 1]) > 1e-4     # an estimate, not the truth
    assert max(errs) < 0.15 and errs[-1] < 0.05
