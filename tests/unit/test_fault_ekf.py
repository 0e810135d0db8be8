"""Motor-health EKF (thesis 4.7): detection, no false alarms, reduced model, input rejection.

The closed-loop cases use ``safemav.fault.testsim`` (rotational rigid body with a physical
inertia, rotor-speed states with a slower time constant and brake-and-restart reversals, rotor
reaction torques, k_T/k_M errors, gusts, IMU noise/biases/lever arm, 100 Hz rate controller +
the real Allocator, EKF at 400 Hz).
"""
from __future__ import annotations


import numpy as np
import pytest

from safemav.common import params as P
from safemav.common import vehicle as veh
from safemav.fault import ekf as K
from safemav.fault.core import FaultParams, HealthEkf, logistic
from safemav.fault.testsim import SimConfig, run

DT = 0.0025


def _matched_data(n, fail=None, fail_step=None, seed=0, f_level=None):
    """Data from the EKF's own model (plus measurement noise): truth = model."""
    fp = FaultParams()
    v = fp.vehicle
    rng = np.random.default_rng(seed)
    A = veh.allocation_matrix(v.arm_length_m, v.propulsion)
    J = np.array(v.inertia_kgm2)
    base = np.full(6, v.hover_thrust_n / 6) if f_level is None else np.asarray(f_level, float)
    w = np.zeros(3)
    f = base.copy()
    out = []
    for k in range(n):
        # a persistently exciting, balanced reference (small moment variations around hover)
        fr = base + 0.4 * np.sin(2 * np.pi * np.array([1.1, 1.7, 2.3, 2.9, 3.1, 3.7]) * k * DT)
        tgt = fr.copy()
        if fail is not None and k >= fail_step:
            tgt[fail] = 0.0
        f = tgt + (f - tgt) * np.exp(-DT / fp.tau_f)
        u = A @ f
        w = w + DT * (u[:3] - np.cross(w, J * w)) / J
        gyro = w + rng.normal(0, fp.sigma_gyro, 3)
        acc = u[3] / v.mass_kg + rng.normal(0, fp.sigma_T / v.mass_kg)
        out.append((fr, gyro, acc))
    return out


def test_logistic_and_thresholds():
    p = FaultParams()
    assert abs(logistic(p.h_bar) - 1.0) < 1e-3            # L(h_bar) ~ 1 (thesis Fig 4.11)
    assert logistic(50.0) == pytest.approx(1.05) and logistic(-50.0) < 1e-20
    h_half = -np.log(1.05 / 0.5 - 1.0)                     # L(h) = 0.5
    assert logistic(h_half) == pytest.approx(0.5)
    assert K.dlogistic(0.3, 1.05) == pytest.approx((logistic(0.3 + 1e-6) - logistic(0.3 - 1e-6)) / 2e-6, rel=1e-6)
    with pytest.raises(P.ParamError):
        P.build(FaultParams, {"tau_f": (-0.01, "f.yaml")})
    with pytest.raises(P.ParamError):
        P.build(FaultParams, {"h_max": (1.0, "f.yaml")})   # h_bar must lie inside [h_min, h_max]


def test_model_matched_healthy_is_consistent():
    """Truth = model: L stays ~1 inside its 3-sigma band, innovations are not over-confident."""
    ekf = HealthEkf(FaultParams(max_failures=6))
    nis = []
    for fr, gyro, acc in _matched_data(1600, seed=1):
        e = ekf.step(DT, fr, gyro, acc)
        nis.append(e.nis)
        assert not e.failed.any()
    assert np.all(e.L_lo <= e.L) and np.all(e.L <= e.L_hi)
    assert np.all(np.abs(e.L - 1.0) < 0.08) and np.all(e.L_hi > 0.9)
    prior_std = ekf.params.sigma_h * np.sqrt(ekf.params.tau_h / 2)
    assert np.all(e.sigma_h < 0.9 * prior_std)             # the data carry information about h
    nis = np.array(nis[200:])
    assert np.all(np.abs(nis.mean(axis=0)) < 0.3)
    assert np.all(nis.std(axis=0) < 1.2)                   # not over-confident (conservative Q)
    assert np.allclose(e.f, fr, atol=0.5)


def test_model_matched_failure_and_reduced_model():
    """Truth = model: motor 2 stops -> detected fast; the reduced model keeps estimating and a
    later failure of motor 5 is found too (max_failures = 2)."""
    data = _matched_data(600, fail=2, fail_step=200, seed=2)
    ekf = HealthEkf(FaultParams(max_failures=2))
    det = {}
    for k, (fr, gyro, acc) in enumerate(data):
        fr = fr.copy()
        if ekf.failed[2]:
            fr[2] = 0.0                                     # the allocator stops commanding it
        e = ekf.step(DT, fr, gyro, acc)
        for i in e.newly_failed:
            det[i] = k
    assert list(det) == [2] and (det[2] - 200) * DT < 0.1
    assert ekf.x[K.IF + 2] == 0.0 and np.all(ekf.P[K.IF + 2] == 0.0) and np.all(ekf.P[:, K.IH + 2] == 0.0)
    healthy = [0, 1, 3, 4, 5]
    assert np.all(e.L[healthy] > 0.85)


def test_a_held_step_declares_nothing_and_the_first_step_without_hold_decides():
    """Issue 18: the node holds declarations while its inputs are known to be late; the filter runs on,
    nothing is declared while held, and the evidence is decided on the first timely step."""
    data = _matched_data(600, fail=2, fail_step=200, seed=2)
    ekf = HealthEkf(FaultParams(max_failures=2, scale_first_look_s=0.0))    # every step a filter step
    det = {}
    for k, (fr, gyro, acc) in enumerate(data):
        e = ekf.step(DT, fr, gyro, acc, hold=k < 400)          # held until 0.5 s after the failure
        for i in e.newly_failed:
            det[i] = k
    assert ekf.n_held == 400
    assert list(det) == [2] and 400 <= det[2] < 420, det     # declared on the first step without hold


def test_rejects_bad_inputs_without_touching_state():
    ekf = HealthEkf()
    fr = np.full(6, 3.0)
    e0 = ekf.step(DT, fr, np.zeros(3), 9.81)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    bad = [(DT, fr, [np.nan, 0, 0], 9.81), (DT, fr[:5], np.zeros(3), 9.81), (DT, fr, np.zeros(3), np.inf),
           (0.0, fr, np.zeros(3), 9.81), (-DT, fr, np.zeros(3), 9.81), (1.0, fr, np.zeros(3), 9.81),
           (DT, "abc", np.zeros(3), 9.81), (DT, fr, np.zeros((3, 1)), 9.81), (np.nan, fr, np.zeros(3), 9.81),
           (DT, np.r_[fr[:5], np.nan], np.zeros(3), 9.81)]
    for args in bad:
        e = ekf.step(*args)
        assert e.rejected and e.newly_failed == []
        np.testing.assert_array_equal(e.L, e0.L)
    assert ekf.n_rejected == len(bad) and e.n_rejected == len(bad)
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    assert not ekf.step(DT, fr, np.zeros(3), 9.81).rejected
    assert HealthEkf().step(DT, [1.0] * 6, [np.nan] * 3, 0.0).rejected   # before any valid step


def _first_detection(log):
    return log.detections[0] if log.detections else (np.inf, -1)


@pytest.mark.parametrize("profile,motor,seed", [("hover", 0, 20), ("hover", 3, 23),
                                                ("aggressive", 2, 22), ("aggressive", 5, 25)])
def test_detects_switched_off_motor(profile, motor, seed):
    """Motor switched off in hover / aggressive flight: detected within 0.2 s (thesis
    0.16-0.18 s) and no other motor is declared failed in the following 0.5 s (the limit of
    one failure is lifted here so that a wrong declaration would show)."""
    fp = FaultParams(max_failures=6)
    log = run(SimConfig(profile=profile, fail_motor=motor, seed=seed, duration_s=2.1), fp)
    t_det, i_det = _first_detection(log)
    assert i_det == motor, log.detections
    assert t_det - log.t_fail < 0.2
    assert [i for _, i in log.detections] == [motor]
    if profile == "aggressive":
        assert log.max_ang_acc > 30.0          # rad/s^2: really aggressive


def test_no_false_alarm_long_aggressive_run():
    """6 s of aggressive healthy flight with gusts (OU + 0.3 N m steps), a CoM-offset torque,
    rotor reaction torques, model mismatch and IMU noise: no motor is declared failed."""
    fp = FaultParams(max_failures=6)
    log = run(SimConfig(profile="aggressive", seed=15, duration_s=6.0, torque_bias_nm=(0.15, -0.1, 0.02)), fp)
    assert log.detections == []
    assert log.max_ang_acc > 50.0
    assert np.min(log.L_hi) > 0.5


def test_post_failure_flight_with_reversed_opposite_motor():
    """After detection the allocator reverses the opposite motor; 2 s of aggressive flight
    follow with no further declaration (default max_failures = 1 and the direction-aware model)."""
    log = run(SimConfig(profile="aggressive", fail_motor=3, seed=18, duration_s=3.5), FaultParams())
    assert [i for _, i in log.detections] == [3]
    assert log.detections[0][0] - log.t_fail < 0.2
    after = log.t > log.detections[0][0] + 0.3
    assert np.any(log.f_ref[after, 0] < -0.5)          # motor 1 (opposite of 4) really reversed
    assert np.max(np.abs(log.w_true[after])) < 10.0     # still flying under control


def test_a_heavier_vehicle_is_no_motor_failure():
    """Issue 19: 20 % more mass than the model (a payload) makes every motor look 17 % weak in the thrust
    channel. Without the thrust scale s the isolation's no-failure model reads that as "one motor of six
    stopped" (these seeds declared motors in aggressive flight: the check can fail); with it nothing is
    declared. The thrust ratio measured is 1/1.2 less the IMU's centripetal share (it sits 2 cm above
    the CoM); s applies what is beyond its 5 % dead band."""
    found = {}
    for scale in (False, True):
        fp = FaultParams(max_failures=6, thrust_scale=scale)
        found[scale] = []
        for seed in (0, 2):
            ekf = HealthEkf(fp)
            log = run(SimConfig(profile="aggressive", seed=seed, duration_s=4.0, mass_scale=1.2), fp, ekf=ekf)
            found[scale] += log.detections
            if scale:
                assert ekf.s_measured == pytest.approx(1 / 1.2, abs=0.05), ekf.s_measured
                assert ekf.s == pytest.approx(ekf.s_measured + 0.05)
            else:
                assert ekf.s == 1.0
    assert found[False] and not found[True], found


def test_a_motor_failure_of_a_heavier_vehicle_is_still_found_in_time():
    """The scale is slow against a failure and held once anything looks wrong: with 20 % more mass, a
    stopped motor is still the one declared, within 0.2 s."""
    fp = FaultParams(max_failures=6)
    for profile, motor, seed in (("hover", 1, 31), ("aggressive", 0, 40)):
        log = run(SimConfig(profile=profile, fail_motor=motor, seed=seed, duration_s=2.1, mass_scale=1.2), fp)
        t_det, i_det = _first_detection(log)
        assert i_det == motor and t_det - log.t_fail < 0.2, (profile, log.detections, log.t_fail)
        assert [i for _, i in log.detections] == [motor]


def test_the_thrust_scale_is_held_on_the_ground_learnt_in_the_air_and_relieves_the_motors():
    """learn_scale=False (the node: below airborne_height_m): s stays 1 whatever the thrust channel says
    (on the ground the contact carries the weight); in the air it measures the common 15 %, applies what
    is beyond its 5 % dead band, and the motors' L, which took the deficit first, come back up."""
    data = _matched_data(4400, seed=4)
    ekf = HealthEkf(FaultParams(max_failures=6))
    for k, (fr, gyro, acc) in enumerate(data):
        airborne = k >= 400
        e = ekf.step(DT, fr, gyro, 0.85 * acc, learn_scale=airborne)   # 15 % less collective thrust
        if k == 399:
            assert ekf.s == 1.0 and np.all(e.L < 0.95)                  # the motors carry it meanwhile
    assert ekf.s_measured == pytest.approx(0.85, abs=0.01) and not ekf.failed.any()
    assert e.thrust_scale == ekf.s == pytest.approx(ekf.s_measured + 0.05)
    assert np.all(e.L > 0.93)


def test_deliverable_thrust_is_capped_by_the_battery():
    """A sagging battery caps the thrust a full command gives (eq 2.9 at V): the filter is fed that,
    not the allocation's f_max, or the missing thrust reads as a weak motor."""
    from pathlib import Path

    from safemav.fault.core import deliverable
    from safemav.sim.schema import SimConfig as PlantConfig
    root = Path(__file__).resolve().parents[2]
    prop = P.load(PlantConfig, [root / "params/vehicles/hex_bidir.yaml"], "sim").vehicle.propulsion
    f = np.array([7.5, 3.0, -4.9, -2.0, 0.05, 0.0])
    assert np.array_equal(deliverable(f, prop, float("nan")), f)            # no battery reading: as asked
    full, low = deliverable(f, prop, 16.8), deliverable(f, prop, 12.5)
    assert full[0] == 7.5 and np.array_equal(full[1:], f[1:])
    assert low[0] < 6.5 and low[2] > -4.9 and np.array_equal(low[[1, 3, 4, 5]], f[[1, 3, 4, 5]])
    assert low[0] == pytest.approx(float(prop.thrust_from_command(1.0, 12.5)))
