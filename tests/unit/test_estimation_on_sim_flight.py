"""Estimation core on flights of the project's simulator (safemav.sim), against its ground truth.

What flies: the simulated hexacopter of ``params/vehicles/hex_bidir.yaml`` (``safemav.sim.core.Plant``
at 1 kHz; IMU at 400 Hz and mocap at 100 Hz with 8 ms latency, with the vehicle file's noise and
bias models), controlled by the emulated PX4 stack (``safemav.sim.px4.FlightStack``) in OFFBOARD
position mode at the emulator's rates (setpoints 100 Hz, attitude/rate loop 250 Hz).  The position
loop is closed on the estimate (as the project's controllers use /odometry); the attitude/rate
loop uses the true attitude and rate (PX4's own attitude estimate, as in the emulator).  The
vehicle starts hovering at 1.5 m; after 1 s a Lissajous reference (0.4 m at 0.45 Hz in x, 0.3 m at
0.6 Hz in y, 0.2 m at 0.5 Hz in z) with a +-1.5 rad yaw sweep at 0.3 Hz fades in over 2 s (C2
smooth): tilt up to ~40 deg (below PX4's 45 deg limit), body rates up to 2.2-2.7 rad/s about every
axis, which makes the calibration observable.  The mocap marker frame V is offset from the body
(= IMU) frame by a true r_BV = (2, -1, 1.5) cm and q_BV = Exp((0.02, -0.015, 0.025)) (2.0 deg);
the estimator starts from the zero calibration with its default prior (1 cm / 0.03 rad, "known
from CAD").

Every IMU and mocap sample goes to the estimator core (``Eskf.propagate`` / ``Eskf.update_pose``
with the capture stamp, as the estimation node does).  Two estimators run on the same samples:

* MATCHED: ``params/controllers/estimation.yaml`` with calibration estimation on and the noise
  model of the simulated sensors (read from the vehicle file's ``sim.plant.imu`` / ``mocap``).
  It closes the position loop.
* SHIPPED: ``params/controllers/estimation.yaml`` + defaults as shipped, calibration estimation
  on; open loop, alongside.  Its noise parameters (real PixRacer, inflated for vibration) exceed
  the simulator's 1.5-5x (gyro 3e-3 vs 1e-3, acc 3e-2 vs 2e-2, gyro bias walk 1e-4 vs 2e-5, pose
  2 mm / 5 mrad vs 0.5 mm / 2 mrad).

Bounds (5 seeds x 16 s, errors from t = 3 s; measured values in brackets):

* RMSE of the body position < 6 mm per flight, max < 12 mm  [MATCHED 1.4-4.4 mm, max 7.9 mm;
  SHIPPED 1.6-4.2 mm]; orientation < 2 mrad  [0.9-1.5 mrad; SHIPPED 0.9-1.7 mrad].
* MATCHED calibration at 16 s: |r_SV - r_BV| < 4 mm  [0.7-2.3 mm], angle(q_SV, q_BV) < 1 mrad
  [0.14-0.41 mrad], each axis within 4 sigma, sigma below 15 % / 2 % of the prior
  [0.8-0.9 mm, 0.16-0.25 mrad]; from a 27 mm / 35 mrad initial error.
* MATCHED consistency: the time average (t >= 3 s) of the NEES of each flight, averaged over the
  flights, is inside the chi-square 95 % band (runs x dof degrees of freedom, one sample per run
  as in test_estimation_flight): full 21-dim error state  [21.6 in 15.7-27.1; per flight
  18.4-28.9] and the published 6-dof pose covariance of B  [6.8 in 3.4-9.4; per flight 4.6-12.0].
* SHIPPED is conservative on the simulator, not consistent: NEES 21-dim 5.4, pose 1.7 (below the
  band's lower end, because its noise parameters exceed the simulator's).  Asserted: never
  overconfident (below the upper end).

A 0.5 s pose dropout in the middle of the manoeuvre (mocap captured at 8.0-8.5 s not delivered)
keeps the vehicle flying: status "degraded" during it and "ok" after, never "lost"; the position
sigma grows (x4.3 measured); estimate error < 15 mm and within 3 sigma + 2 mm  [max 6.9 mm]; the
flown path stays within 20 mm of the same seed's flight without the dropout  [4.4 mm].
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from safemav.common import quat
from safemav.common.params import build, collect, load
from safemav.estimation import Eskf, EstimationParams
from safemav.sim.core import Periodic, Plant
from safemav.sim.px4 import MAIN_OFFBOARD, FlightStack, Setpoint
from safemav.sim.schema import SimConfig

ROOT = Path(__file__).resolve().parents[2]
VEHICLE_FILE = ROOT / "params" / "vehicles" / "hex_bidir.yaml"
ESTIMATION_FILE = ROOT / "params" / "controllers" / "estimation.yaml"

R_BV = np.array([0.02, -0.01, 0.015])         # true marker frame offset set in the simulator (m)
TH_BV = np.array([0.02, -0.015, 0.025])       # (rad)
Q_BV = quat.exp(TH_BV)

SEEDS = (0, 1, 2, 3, 4)
DURATION_S = 16.0
T_EVAL_S = 3.0                                # errors and NEES from here on
LOG_EVERY = 20                                # IMU samples between logged estimates (50 ms)
DROPOUT = (8.0, 8.5)                          # s, poses captured in [t0, t1) are not delivered


# ---------------------------------------------------------------- configuration
def sim_config() -> SimConfig:
    cfg = load(SimConfig, [VEHICLE_FILE], "sim")
    # the estimator's consistency against the simulated sensor model: poses stamped with their exact
    # capture time (the vehicle file's stamp error and delivery jitter, issue 19, are not part of that
    # model; the graph flies with them)
    mocap = dataclasses.replace(cfg.plant.mocap, r_BV_m=tuple(R_BV), q_BV=tuple(Q_BV), stamp_error_s=0.0,
                                latency_jitter_s=0.0)
    return dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, mocap=mocap))


def estimator_params(matched: bool) -> EstimationParams:
    flat = collect([ESTIMATION_FILE], "estimation")
    for k in ("publish_every", "pose_topic"):          # parameters of the node, not of the core
        flat.pop(k, None)
    flat.update({"init.estimate_calibration": (True, "test")})
    if matched:
        plant = sim_config().plant
        imu, mc = plant.imu, plant.mocap
        flat.update({
            "imu.gyro_noise_density": (imu.gyro_noise_density, "sim"),
            "imu.acc_noise_density": (imu.acc_noise_density, "sim"),
            "imu.gyro_bias_rw": (imu.gyro_bias_rw, "sim"),
            "imu.acc_bias_rw": (imu.acc_bias_rw, "sim"),
            "imu.acc_bias_tau_s": (imu.acc_bias_tau_s, "sim"),
            "init.sigma_bg_rps": (imu.gyro_bias_init_sigma, "sim"),
            "init.sigma_ba_mps2": (imu.acc_bias_init_sigma, "sim"),
            "pose.sigma_r_m": (mc.pos_noise_m, "sim"),
            "pose.sigma_q_rad": (mc.att_noise_rad, "sim")})
    return build(EstimationParams, flat)


# ---------------------------------------------------------------- the flight
_A = np.array([0.4, 0.3, 0.2])
_W = 2 * np.pi * np.array([0.45, 0.60, 0.50])
_PH = np.array([0.0, 0.5 * np.pi, 0.0])
_C = np.array([0.0, 0.0, 1.5])
_T_HOVER = 1.0                                # s of hover before the manoeuvre fades in
_T_FADE = 2.0                                 # s, fade-in (C2-smooth amplitude envelope)
_W_YAW, _A_YAW = 2 * np.pi * 0.30, 1.5


def _envelope(t: float):
    """0 before _T_HOVER, 1 after _T_HOVER + _T_FADE; quintic smoothstep between (e, e', e'')."""
    x = (t - _T_HOVER) / _T_FADE
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    return (x ** 3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2 / _T_FADE,
            60 * x * (1 - x) * (1 - 2 * x) / _T_FADE ** 2)


def reference(t: float):
    """Position, velocity, acceleration (W) and yaw of the manoeuvre."""
    e, de, dde = _envelope(t)
    s, c = np.sin(_W * t + _PH), np.cos(_W * t + _PH)
    r = _C + e * _A * s
    v = de * _A * s + e * _A * _W * c
    a = dde * _A * s + 2 * de * _A * _W * c - e * _A * _W ** 2 * s
    return r, v, a, e * _A_YAW * math.sin(_W_YAW * t)


@dataclasses.dataclass
class _Feedback:
    """What the flight stack sees: position/velocity from the estimate, attitude/rate true."""
    r_WB: np.ndarray
    v_WB: np.ndarray
    q_WB: np.ndarray
    w_B: np.ndarray


class Log:
    def __init__(self):
        self.t, self.status, self.r_true, self.r_ref, self.w_B, self.tilt = [], [], [], [], [], []
        self.e_r, self.e_th, self.sig_r, self.nees21, self.nees6 = {}, {}, {}, {}, {}

    def finish(self):
        for k, v in vars(self).items():
            setattr(self, k, {n: np.array(x) for n, x in v.items()} if isinstance(v, dict) else np.array(v))
        return self


def _errors(log: Log, name: str, e, st, b_g, b_a):
    """Body-frame errors and NEES (error = truth minus estimate, in the estimator's conventions)."""
    d_r = st.r_WB - e.r_WB
    d_phi = quat.log(quat.multiply(st.q_WB, quat.conjugate(e.q_WB)))   # about W axes (pose_cov)
    d6 = np.r_[d_r, d_phi]
    # S = B in the simulated vehicle (imu.r_BS_m = 0, q_BS = identity), so S_r_V = r_BV, q_SV = q_BV
    dx = np.r_[st.r_WB - e.r_WS, st.v_WB - e.v_WS, quat.boxminus(st.q_WB, e.q_WS), b_g - e.b_g,
               b_a - e.b_a, R_BV - e.r_SV, quat.boxminus(Q_BV, e.q_SV)]
    log.e_r.setdefault(name, []).append(float(np.linalg.norm(d_r)))
    log.e_th.setdefault(name, []).append(quat.angle_between(st.q_WB, e.q_WB))
    log.sig_r.setdefault(name, []).append(math.sqrt(np.trace(e.pose_cov[:3, :3])))
    log.nees6.setdefault(name, []).append(float(d6 @ np.linalg.solve(e.pose_cov, d6)))
    n = 21 if e.P[15:, 15:].any() else 15        # calibration not estimated: its block is zero
    log.nees21.setdefault(name, []).append(float(dx[:n] @ np.linalg.solve(e.P[:n, :n], dx[:n])))


def fly(seed: int, duration_s: float, dropout=None, with_shipped: bool = True):
    """Fly the manoeuvre; returns (plant, {name: Eskf}, Log).  The flight stack's position loop
    runs on the MATCHED estimate."""
    cfg = sim_config()
    assert np.all(np.asarray(cfg.plant.imu.r_BS_m) == 0) and tuple(cfg.plant.imu.q_BS) == (0, 0, 0, 1)
    plant = Plant(cfg.vehicle, cfg.plant, seed=seed)
    r0, _, _, yaw0 = reference(0.0)
    hover_omega = math.sqrt(plant.mass_kg * 9.81 / 6 / cfg.vehicle.propulsion.k_T_pos)
    plant.set_state(r_WB=r0, q_WB=quat.from_yaw(yaw0), omega=np.full(6, hover_omega), on_ground=False)
    fcu = FlightStack(cfg.vehicle)
    fcu.armed, fcu.landed, fcu.was_airborne, fcu.main_mode = True, False, True, MAIN_OFFBOARD
    for t in (-0.04, -0.03, -0.02, -0.01):               # an OFFBOARD stream before t = 0
        fcu.on_setpoint(Setpoint("position", t, r_W=r0, v_W=np.zeros(3), a_W=np.zeros(3), yaw=yaw0))
    filters = {"matched": Eskf(estimator_params(True))}
    if with_shipped:
        filters["shipped"] = Eskf(estimator_params(False))
    f = filters["matched"]
    imu_clock = Periodic(cfg.plant.imu.rate_hz, 0.0)
    log = Log()
    dt, k, n_imu, seq, cmd = 0.001, 0, 0, 0, np.zeros(6)
    n_steps = int(round(duration_s / dt))
    while k < n_steps:
        t = plant.t
        if k % 10 == 0:                                   # 100 Hz setpoints and commander
            r, v, a, yaw = reference(t)
            fcu.on_setpoint(Setpoint("position", t, r_W=r, v_W=v, a_W=a, yaw=yaw))
            st, b = plant.state, plant.battery()
            fcu.supervise(t, st, st.on_ground, st.crashed, b.remaining, b.voltage_v)
        if k % 4 == 0:                                    # 250 Hz attitude/rate loop (emulator default)
            st = plant.state
            if f.initialised:
                e = f.output(t)
                fb = _Feedback(e.r_WB, e.v_WB, st.q_WB, st.w_B)
            else:                                         # the first ~20 ms: hold the reference
                r, v, _, _ = reference(t)
                fb = _Feedback(r, v, st.q_WB, st.w_B)
            cmd = fcu.update(t, 4 * dt, fb)
        plant.step(dt, cmd)
        k += 1
        if imu_clock.due(plant.t):
            s = plant.imu()
            for fi in filters.values():
                assert fi.propagate(s.t, s.acc_B, s.gyro_B)
            n_imu += 1
            if n_imu % LOG_EVERY == 0 and all(fi.initialised for fi in filters.values()):
                st = plant.state
                b_g, b_a = plant.imu_biases
                r_ref = reference(s.t)[0]
                log.t.append(s.t)
                log.r_true.append(st.r_WB)
                log.r_ref.append(r_ref)
                log.w_B.append(st.w_B)
                log.tilt.append(math.acos(min(1.0, quat.to_matrix(st.q_WB)[2, 2])))
                log.status.append(f.output(s.t).status)
                for name, fi in filters.items():
                    _errors(log, name, fi.output(s.t), st, b_g, b_a)
        m = plant.mocap()
        if m is not None and m.seq != seq:
            seq = m.seq
            if dropout is not None and dropout[0] <= m.t_capture < dropout[1]:
                continue
            for fi in filters.values():
                fi.update_pose(m.t_capture, m.r_WV, m.q_WV)
    return plant, filters, log.finish()


@pytest.fixture(scope="module")
def flights():
    return {seed: fly(seed, DURATION_S) for seed in SEEDS}


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def _band(runs: int, dof: int):
    return chi2.ppf(0.025, runs * dof) / runs, chi2.ppf(0.975, runs * dof) / runs


# ---------------------------------------------------------------- tests
def test_the_manoeuvre_is_flown_and_exciting(flights):
    for seed, (plant, _, log) in flights.items():
        st = plant.state
        assert not st.crashed and not st.on_ground, seed
        assert np.all(log.status == "ok"), seed
        track = np.linalg.norm(log.r_true - log.r_ref, axis=1)
        assert rms(track[log.t > T_EVAL_S]) < 0.3, (seed, rms(track))
        # rotation about every body axis (calibration observability) and a real tilt
        assert np.all(np.abs(log.w_B).max(axis=0) > 1.5), (seed, np.abs(log.w_B).max(axis=0))
        assert 0.4 < log.tilt.max() < 0.78, (seed, log.tilt.max())    # below PX4's 45 deg tilt limit


@pytest.mark.parametrize("name", ["matched", "shipped"])
def test_position_and_orientation_rmse_against_ground_truth(flights, name):
    for seed, (_, _, log) in flights.items():
        m = log.t >= T_EVAL_S
        e_r, e_th = rms(log.e_r[name][m]), rms(log.e_th[name][m])
        assert e_r < 6e-3, (seed, e_r)                 # m, body position
        assert e_th < 2e-3, (seed, e_th)               # rad (0.11 deg)
        assert log.e_r[name][m].max() < 1.2e-2, (seed, log.e_r[name][m].max())


def test_calibration_states_converge_to_the_true_marker_offset(flights):
    for seed, (_, filters, _) in flights.items():
        f = filters["matched"]
        e = f.output(f.time_s)
        err_r = np.linalg.norm(e.r_SV - R_BV)
        err_q = quat.angle_between(e.q_SV, Q_BV)
        assert err_r < 4e-3, (seed, e.r_SV, err_r)
        assert err_q < 1e-3, (seed, e.q_SV, err_q)
        sig = np.sqrt(np.diag(e.P))
        assert np.all(np.abs(e.r_SV - R_BV) < 4 * sig[15:18]), (seed, e.r_SV - R_BV, sig[15:18])
        assert np.all(np.abs(quat.boxminus(Q_BV, e.q_SV)) < 4 * sig[18:21]), seed
        p = f.params.init                              # learnt: sigma far below the prior
        assert np.all(sig[15:18] < 0.15 * p.sigma_r_SV_m), (seed, sig[15:18])
        assert np.all(sig[18:21] < 0.02 * p.sigma_theta_SV_rad), (seed, sig[18:21])


def test_nees_is_inside_the_chi2_band_with_the_simulated_sensor_model(flights):
    nees21 = [log.nees21["matched"][log.t >= T_EVAL_S].mean() for _, _, log in flights.values()]
    nees6 = [log.nees6["matched"][log.t >= T_EVAL_S].mean() for _, _, log in flights.values()]
    runs = len(flights)
    lo, hi = _band(runs, 21)
    assert lo < np.mean(nees21) < hi, (lo, nees21, hi)
    lo, hi = _band(runs, 6)
    assert lo < np.mean(nees6) < hi, (lo, nees6, hi)


def test_shipped_parameters_are_conservative_on_the_simulator(flights):
    """Noise densities of estimation.yaml/defaults exceed the simulator's: the filter is
    pessimistic there (NEES below the band), never overconfident (above it)."""
    nees21 = [log.nees21["shipped"][log.t >= T_EVAL_S].mean() for _, _, log in flights.values()]
    nees6 = [log.nees6["shipped"][log.t >= T_EVAL_S].mean() for _, _, log in flights.values()]
    runs = len(flights)
    assert np.mean(nees21) < _band(runs, 21)[1], nees21
    assert np.mean(nees6) < _band(runs, 6)[1], nees6


def test_a_half_second_pose_dropout_keeps_the_vehicle_flying(flights):
    t0, t1 = DROPOUT
    _, _, base = flights[SEEDS[0]]
    plant, _, log = fly(SEEDS[0], t1 + 1.5, dropout=DROPOUT, with_shipped=False)
    p = estimator_params(True)
    during = (log.t > t0 + p.timeouts.degraded_s + 0.01) & (log.t < t1)
    after = log.t > t1 + 0.05
    assert np.all(log.status[log.t < t0] == "ok")
    # the rest of the dropout after degraded_s, at the log's rate (all of it, less a sample at each end)
    expected = (t1 - t0 - p.timeouts.degraded_s - 0.01) / np.median(np.diff(log.t))
    assert during.sum() >= expected - 2 and during.sum() >= 3 and np.all(log.status[during] == "degraded")
    assert np.all(log.status[after] == "ok") and "lost" not in set(log.status)
    e_r, sig = log.e_r["matched"], log.sig_r["matched"]
    win = (log.t >= t0) & (log.t < t1 + 0.5)
    assert e_r[win].max() < 1.5e-2, e_r[win].max()
    assert np.all(e_r[win] < 3 * sig[win] + 2e-3)
    assert sig[during][-1] > 2 * sig[log.t < t0][-1]       # the covariance grew while propagating
    st = plant.state
    assert not st.crashed and not st.on_ground
    # the same seed without the dropout: the flown path differs only through the estimate
    n = len(log.t)
    assert np.allclose(log.t, base.t[:n])
    dev = np.linalg.norm(log.r_true - base.r_true[:n], axis=1)
    assert np.all(dev[log.t < t0] < 1e-9)
    assert dev.max() < 2e-2, dev.max()
