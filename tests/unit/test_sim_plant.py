"""Plant core: physics identities and the behaviours the simulator must show."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safemav.common import quat
from safemav.common.vehicle import G, Vehicle
from safemav.sim import kernel as K
from safemav.sim.core import Plant
from safemav.sim.schema import PlantParams

DT = 0.001


def quiet_params(**kw) -> PlantParams:
    """No sensor noise, no drag unless asked: clean physics checks."""
    pp = PlantParams()
    pp = dataclasses.replace(
        pp,
        imu=dataclasses.replace(pp.imu, enabled=False),
        mocap=dataclasses.replace(pp.mocap, pos_noise_m=0.0, att_noise_rad=0.0),
    )
    return dataclasses.replace(pp, **kw)


def airborne(pp=None, z=5.0, **state) -> Plant:
    p = Plant(Vehicle(), pp or quiet_params())
    p.set_state(r_WB=[0.0, 0.0, z], on_ground=False, **state)
    return p


def test_hover_thrust_equals_weight_at_equilibrium():
    p = airborne()
    w = p.mass_kg * G
    for _ in range(1500):
        p.step_thrust(DT, np.full(6, w / 6))
    assert np.all(np.abs(p.state.v_WB) < 0.6)      # only the lag of spinning up from rest (~g tau)
    p.set_state(v_WB=[0, 0, 0])
    p.step_thrust(DT, np.full(6, w / 6))
    s = p.state
    assert abs(s.f.sum() - w) < 1e-6 * w
    assert np.all(np.abs(s.a_WB) < 1e-6)
    assert abs(s.specific_force_B[2] - G) < 1e-6
    # a 5 % surplus accelerates up by 5 % of g (no drag at ~0 speed after one step)
    p2 = airborne()
    for _ in range(1500):
        p2.step_thrust(DT, np.full(6, w / 6))
    p2.set_state(v_WB=[0, 0, 0])
    for _ in range(400):
        p2.step_thrust(DT, np.full(6, 1.05 * w / 6))
    assert p2.state.f.sum() == pytest.approx(1.05 * w, rel=1e-6)


def test_torque_free_rotation_conserves_angular_momentum():
    pp = quiet_params(inertia_products_kgm2=(0.002, -0.001, 0.0015))
    pp = dataclasses.replace(pp, ground=dataclasses.replace(pp.ground, enabled=False))
    p = airborne(pp, w_B=[3.0, -2.0, 5.0], q_WB=quat.from_euler(0.3, -0.2, 1.0))
    L0 = p.angular_momentum_W()
    E0 = 0.5 * p.state.w_B @ p.J @ p.state.w_B
    for _ in range(5000):
        p.step(DT, np.zeros(6))
    L1 = p.angular_momentum_W()
    w = p.state.w_B
    E1 = 0.5 * w @ p.J @ w
    assert np.linalg.norm(L1 - L0) / np.linalg.norm(L0) < 1e-9
    assert abs(E1 - E0) / E0 < 1e-9
    assert not np.allclose(w, [3.0, -2.0, 5.0], atol=0.1)   # it did tumble (non-trivial test)


def test_failed_motor_produces_no_thrust_and_partial_scales():
    p = airborne()
    p.inject_fault(0, 0.0, at_time=0.2)
    p.inject_fault(3, 0.5, at_time=0.2)
    cmd = np.full(6, 0.6)
    for _ in range(150):
        p.step(DT, cmd)
    assert p.state.f[0] > 1.0                        # healthy before the fault time
    for _ in range(500):
        p.step(DT, cmd)
    s = p.state
    assert s.f[0] == 0.0
    assert abs(s.omega[0]) < 1.0                     # switched-off motor spun down
    assert s.f[3] == pytest.approx(0.5 * s.f[1], rel=1e-9)
    assert s.efficiency.tolist() == [0.0, 1.0, 1.0, 0.5, 1.0, 1.0]
    with pytest.raises(ValueError):
        p.inject_fault(6, 0.0)
    with pytest.raises(ValueError):
        p.inject_fault(0, 1.5)


def _time_to_reach(p: Plant, cmd, motor: int, target: float, frac=0.9, tmax=2.0) -> float:
    t0 = p.t
    while p.t - t0 < tmax:
        p.step(DT, cmd)
        w = p.state.omega[motor]
        if np.sign(w) == np.sign(target) and abs(w) >= frac * abs(target):
            return p.t - t0
    return np.inf


def test_reversal_is_much_slower_than_spin_up():
    c = 0.6
    p = airborne()
    v = p.battery().voltage_v
    w_tgt = float(p.vehicle.propulsion.omega_from_command(c, v))
    t_up = _time_to_reach(p, np.full(6, c), 0, w_tgt)
    # from full forward speed to the same magnitude reversed
    p2 = airborne()
    for _ in range(500):
        p2.step(DT, np.full(6, c))
    cmd = np.full(6, c)
    cmd[0] = -c
    w_rev = float(p2.vehicle.propulsion.omega_from_command(-c, p2.battery().voltage_v))
    t_rev = _time_to_reach(p2, cmd, 0, w_rev)
    assert 0.04 < t_up < 0.12                      # ~2.3 tau for 90 % with tau = 30 ms
    assert t_rev > 3.0 * t_up
    assert np.isfinite(t_rev)


def test_kernel_curve_matches_shared_motor_model():
    prop = Vehicle().propulsion
    p = Plant(Vehicle(), quiet_params())
    rng = np.random.default_rng(1)
    for _ in range(200):
        c = rng.uniform(-1, 1)
        v = rng.uniform(prop.pwm_voltages_v[0], prop.pwm_voltages_v[-1])
        assert K.omega_target(c, v, p._P) == pytest.approx(float(prop.omega_from_command(c, v)), rel=1e-12,
                                                           abs=1e-9)
    # below the table: speed falls with voltage instead of staying at the lowest curve
    v0 = prop.pwm_voltages_v[0]
    assert K.omega_target(0.5, v0 - 1.0, p._P) < K.omega_target(0.5, v0, p._P)


def test_unidirectional_esc_ignores_reverse_commands():
    v = Vehicle(propulsion=dataclasses.replace(Vehicle().propulsion, bidirectional=False))
    p = Plant(v, quiet_params())
    p.set_state(r_WB=[0, 0, 5.0], on_ground=False)
    for _ in range(300):
        p.step(DT, np.full(6, -0.5))
    assert np.all(p.state.omega == 0.0) and np.all(p.state.f == 0.0)


def test_moment_signs_match_allocation_matrix():
    """More thrust on motor 1 (+30 deg, odd): +Mx (y > 0), -My (x > 0), +Mz (odd motor)."""
    pp = quiet_params(rotor_height_m=0.0)
    p = airborne(pp)
    cmd = np.full(6, 0.55)
    cmd[0] = 0.65
    for _ in range(600):
        p.step(DT, cmd)
        p.set_state(w_B=[0, 0, 0], q_WB=[0, 0, 0, 1], v_WB=[0, 0, 0])
    M = p.state.M_B
    f = p.state.f
    l = p.vehicle.arm_length_m
    from safemav.common.vehicle import allocation_matrix
    A = allocation_matrix(l, p.vehicle.propulsion)
    assert M[0] > 0 and M[1] < 0 and M[2] > 0
    np.testing.assert_allclose(M, (A @ f)[:3], rtol=1e-3, atol=5e-5)  # + tiny gyro term


def test_gyroscopic_moment_from_unbalanced_rotor_momentum():
    pp = quiet_params(rotor_height_m=0.0)
    p = airborne(pp)
    cmd = np.array([0.7, 0.5, 0.7, 0.5, 0.7, 0.5])
    for _ in range(400):
        p.step(DT, cmd)
        p.set_state(w_B=[0, 0, 0], q_WB=[0, 0, 0, 1])
    from safemav.common.vehicle import allocation_matrix
    A = allocation_matrix(p.vehicle.arm_length_m, p.vehicle.propulsion)
    wx = 2.0
    p.set_state(w_B=[wx, 0, 0])
    p.step(DT, cmd)
    H = -pp.motors.rotor_inertia_kgm2 * np.sum(np.array([1, -1, 1, -1, 1, -1]) * p.state.omega)
    gyro_y = wx * H
    assert abs(gyro_y) > 1e-3
    My_motors = (A @ p.state.f)[1]
    assert p.state.M_B[1] - My_motors == pytest.approx(gyro_y, rel=0.05)


def test_battery_sags_under_load_and_drains():
    p = airborne()
    idle = p.battery()
    assert idle.voltage_v == pytest.approx(idle.ocv_v)
    w = p.mass_kg * G
    for _ in range(3000):
        p.step_thrust(DT, np.full(6, w / 6))
    b = p.battery()
    assert 8.0 < b.current_a < 40.0                 # plausible hover current for a 1.9 kg hex on 4S
    assert b.voltage_v < b.ocv_v - b.current_a * p.params.battery.r0_ohm + 1e-9
    assert b.voltage_v < idle.voltage_v - 0.3
    assert b.remaining < 1.0 and b.consumed_mah == pytest.approx(b.current_a * 3.0 / 3.6, rel=0.1)
    assert b.power_w == pytest.approx(b.current_a * max(b.voltage_v, 1.0), rel=0.02)
    # the same command gives less thrust as the voltage sags (eq 2.9 coefficients vs V)
    p2 = airborne(quiet_params(battery=dataclasses.replace(PlantParams().battery, soc_init=0.15)))
    for _ in range(300):
        p.step(DT, np.full(6, 0.6))
        p2.step(DT, np.full(6, 0.6))
    assert p2.state.f.sum() < p.state.f.sum() - 0.5


def test_ground_contact_rests_holds_and_does_not_bounce():
    p = Plant(Vehicle(), quiet_params())
    z_c = p.params.ground.z_m + p.params.ground.gear_height_m
    s0 = p.state
    assert s0.on_ground and s0.r_WB[2] == pytest.approx(z_c)
    w = p.mass_kg * G
    for _ in range(1000):
        p.step_thrust(DT, np.full(6, 0.5 * w / 6))   # half the weight: stays down
    s = p.state
    assert s.on_ground and np.allclose(s.r_WB, s0.r_WB) and np.all(s.v_WB == 0)
    assert p.imu().acc_B == pytest.approx([0.0, 0.0, G])
    for _ in range(1500):
        p.step_thrust(DT, np.full(6, 1.2 * w / 6))   # take off
    assert not p.state.on_ground and p.state.r_WB[2] > z_c + 0.05
    # drop from 0.2 m with motors off (2 m/s): lands exactly at the contact height and stays
    p.set_state(r_WB=[0, 0, 0.2 + z_c], v_WB=[0, 0, 0], on_ground=False)
    zs = []
    for _ in range(1500):
        p.step(DT, np.zeros(6))
        zs.append(p.state.r_WB[2])
    zs = np.array(zs)
    assert zs.min() >= z_c - 1e-12                 # no tunnelling
    i_touch = int(np.argmax(zs <= z_c + 1e-12))
    assert np.all(zs[i_touch:] == pytest.approx(z_c))   # no bounce
    assert p.state.on_ground and not p.state.crashed
    # from 3 m it is a crash
    p.set_state(r_WB=[0, 0, 3.0 + z_c], on_ground=False)
    for _ in range(1500):
        p.step(DT, np.zeros(6))
    assert p.state.crashed


def test_mocap_latency_rate_and_noise():
    pp = PlantParams()
    p = airborne(dataclasses.replace(pp, imu=dataclasses.replace(pp.imu, enabled=False)))
    w = p.mass_kg * G
    samples, truth = {}, {}
    for _ in range(1000):
        p.step_thrust(DT, np.full(6, w / 6 * 1.02))
        truth[round(p.t, 6)] = p.state.r_WB
        m = p.mocap()
        if m is not None:
            samples[m.seq] = m
            assert m.t_available <= p.t + 1e-9
    assert 95 <= len(samples) <= 101                  # 100 Hz over 1 s
    errs = []
    for m in samples.values():
        assert m.t_available - m.t_capture == pytest.approx(pp.mocap.latency_s)
        errs.append(m.r_WV - truth[round(m.t_capture, 6)])
    e = np.array(errs)
    assert np.std(e) == pytest.approx(pp.mocap.pos_noise_m, rel=0.3)


def test_imu_noise_statistics_and_bias():
    pp = PlantParams()
    p = Plant(Vehicle(), pp)
    acc, gyr = [], []
    for _ in range(4000):
        p.step(0.0025, np.zeros(6))
        s = p.imu()
        acc.append(s.acc_B)
        gyr.append(s.gyro_B)
    acc, gyr = np.array(acc), np.array(gyr)
    sd_a = pp.imu.acc_noise_density * np.sqrt(pp.imu.rate_hz)
    sd_g = pp.imu.gyro_noise_density * np.sqrt(pp.imu.rate_hz)
    assert np.std(acc, axis=0) == pytest.approx([sd_a] * 3, rel=0.1)
    assert np.std(gyr, axis=0) == pytest.approx([sd_g] * 3, rel=0.1)
    bg, ba = p.imu_biases
    assert np.mean(gyr, axis=0) == pytest.approx(bg, abs=5 * sd_g / np.sqrt(4000) + 2e-4)
    assert np.mean(acc, axis=0) == pytest.approx(ba + [0, 0, G], abs=5 * sd_a / np.sqrt(4000) + 2e-3)


def test_same_seed_same_run_different_seed_differs():
    pp = PlantParams()
    pp = dataclasses.replace(pp, wind=dataclasses.replace(pp.wind, gust_sigma_mps=(1.0, 1.0, 0.3)))

    def run(seed):
        p = Plant(Vehicle(), pp, seed=seed)
        p.set_state(r_WB=[0, 0, 5], on_ground=False)
        out = []
        for _ in range(500):
            p.step_thrust(DT, np.full(6, p.mass_kg * G / 6))
            out.append(np.r_[p.state.r_WB, p.imu().acc_B])
        return np.array(out)
    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_wind_pushes_the_vehicle_downwind():
    pp = quiet_params()
    pp = dataclasses.replace(pp, wind=dataclasses.replace(pp.wind, steady_mps=(5.0, 0.0, 0.0)))
    p = airborne(pp)
    for _ in range(1000):
        p.step_thrust(DT, np.full(6, p.mass_kg * G / 6))
        p.set_state(q_WB=[0, 0, 0, 1], w_B=[0, 0, 0])
    s = p.state
    assert s.v_WB[0] > 0.2 and s.v_WB[0] < 5.0


def test_params_validation_rejects_unphysical_inertia_and_fast_reversal():
    from safemav.common.params import ParamError, build
    with pytest.raises(ParamError, match="triangle"):
        build(PlantParams, {"inertia_kgm2": ([0.032, 0.034, 0.070], "t.yaml")})
    with pytest.raises(ParamError, match="tau_reverse"):
        build(PlantParams, {"motors.tau_reverse_s": (0.01, "t.yaml")})
    with pytest.raises(ValueError):
        Plant().step(DT, np.zeros(5))


def test_bad_inputs_do_not_corrupt_the_state():
    p = airborne()
    for _ in range(200):
        p.step(DT, np.full(6, 0.6))
    cmd = np.full(6, 0.6)
    cmd[2] = np.nan
    cmd[4] = np.inf                                   # clipped to full throttle
    for _ in range(50):
        p.step(DT, cmd)
    s = p.state
    assert np.all(np.isfinite(np.r_[s.r_WB, s.q_WB, s.v_WB, s.w_B, s.omega, s.f]))
    assert abs(s.omega[2]) < abs(s.omega[0])          # NaN -> motor command 0 (spinning down)
    with pytest.raises(ValueError):
        p.set_state(r_WB=[0, np.nan, 1])
    with pytest.raises(ValueError):
        p.step(0.0, np.zeros(6))


def test_imu_saturates_at_its_range():
    p = airborne(w_B=[50.0, 0.0, 0.0])
    p.step(DT, np.zeros(6))
    s = p.imu()
    assert s.gyro_B[0] == pytest.approx(p.params.imu.gyro_range_radps)


def test_imu_lever_arm_and_mounting_rotation():
    pp = quiet_params()
    r = np.array([0.1, 0.0, 0.0])
    q_BS = quat.from_yaw(np.pi / 2)                   # IMU x along body y
    pp = dataclasses.replace(pp, imu=dataclasses.replace(pp.imu, r_BS_m=tuple(r), q_BS=tuple(q_BS)),
                             ground=dataclasses.replace(pp.ground, enabled=False))
    p = airborne(pp, w_B=[0.0, 0.0, 3.0])             # spin about z: centripetal -w^2 r at the IMU
    p.step(DT, np.zeros(6))
    s = p.imu()
    w = p.state.w_B
    a_B = np.cross(w, np.cross(w, r))                 # free fall: no specific force at the CoM
    C_SB = quat.to_matrix(q_BS).T
    np.testing.assert_allclose(s.acc_B, C_SB @ a_B, atol=1e-4)       # (+ tiny drag of the fall)
    np.testing.assert_allclose(s.gyro_B, C_SB @ w, atol=1e-12)
    assert s.acc_B[1] == pytest.approx(0.1 * 9.0, rel=1e-3)    # -w^2 r along x_B = -y_S


def test_body_drag_terminal_velocity():
    pp = quiet_params()
    pp = dataclasses.replace(pp, ground=dataclasses.replace(pp.ground, enabled=False))
    p = airborne(pp, z=5000.0)
    p.step_n(DT, np.zeros(6), 30000)
    cda = pp.drag.body_cda_m2[2]
    v_term = np.sqrt(2 * p.mass_kg * G / (pp.drag.air_density_kgm3 * cda))
    assert p.state.v_WB[2] == pytest.approx(-v_term, rel=1e-3)


def test_rotor_and_body_drag_force_in_forward_flight():
    p = airborne(quiet_params(rotor_height_m=0.0))
    w = p.mass_kg * G
    for _ in range(800):
        p.step_thrust(DT, np.full(6, w / 6))
        p.set_state(v_WB=[2.0, 0.0, 0.0], q_WB=[0, 0, 0, 1], w_B=[0, 0, 0])
    s = p.state
    d = p.params.drag
    expected = -(d.rotor_drag_coeff * np.abs(s.omega).sum() * 2.0 + 0.5 * d.air_density_kgm3 * d.body_cda_m2[0] * 4.0)
    assert s.specific_force_B[0] * p.mass_kg == pytest.approx(expected, rel=2e-3)


def test_gusts_have_the_configured_spread():
    pp = quiet_params()
    pp = dataclasses.replace(pp, wind=dataclasses.replace(pp.wind, steady_mps=(3.0, 0.0, 0.0),
                                                           gust_sigma_mps=(1.0, 0.5, 0.2),
                                                           gust_length_m=(5.0, 5.0, 5.0)))
    p = Plant(Vehicle(), pp, seed=3)                 # resting on the ground: air speed = wind
    W = []
    for _ in range(60):
        p.step_n(DT, np.zeros(6), 500)
        W.append(p.state.wind_W)
    W = np.array(W)
    assert np.mean(W[:, 0]) == pytest.approx(3.0, abs=0.5)
    assert np.std(W, axis=0) == pytest.approx([1.0, 0.5, 0.2], rel=0.35)


def test_touchdown_impulse_reaches_the_next_imu_sample():
    """The kinematic contact stops the body within one step; an IMU integrating over its period sees the
    velocity change there (dv * rate), so the integrated specific force carries the stop."""
    pp = quiet_params()
    p = Plant(Vehicle(), dataclasses.replace(pp, imu=dataclasses.replace(pp.imu, acc_range_mps2=1e4)))
    z_c = p.params.ground.z_m + p.params.ground.gear_height_m
    p.set_state(r_WB=[0, 0, z_c + 0.02], v_WB=[0, 0, -0.5], on_ground=False)
    dt_imu = 1.0 / p.params.imu.rate_hz
    n = 5                                              # plant steps per IMU sample (2.5 ms at 400 Hz)
    dv = 0.0
    for _ in range(40):
        for _ in range(n):
            p.step(dt_imu / n, np.zeros(6))
        dv += (p.imu().acc_B[2] - G) * dt_imu          # specific force minus gravity, integrated
    assert p.state.on_ground
    # from -0.5 m/s (and the fall before the contact) to rest: the integral is the velocity change, 0.5 m/s
    # (the IMU samples the specific force at its instant: the sample with the contact misses up to one
    # period of free fall, G * dt_imu; without the impulse dv would be about -0.04, the fall only)
    assert dv == pytest.approx(0.5, abs=G * dt_imu), dv
    assert p.imu().acc_B == pytest.approx([0.0, 0.0, G])     # at rest afterwards


def test_command_dead_time_delays_the_motors_by_whole_steps():
    pp = quiet_params()
    late = Plant(Vehicle(), dataclasses.replace(pp, motors=dataclasses.replace(pp.motors, command_delay_s=0.005)))
    now = Plant(Vehicle(), pp)
    w_late, w_now = [], []
    for _ in range(20):
        late.step(DT, np.full(6, 0.5))
        now.step(DT, np.full(6, 0.5))
        w_late.append(late.state.omega[0])
        w_now.append(now.state.omega[0])
    assert w_late[:5] == [0.0] * 5 and w_now[0] > 0
    np.testing.assert_allclose(w_late[5:], w_now[:15], rtol=0.01)     # (the battery moved on meanwhile)
    late.step_n(DT, np.zeros(6), 4)                  # step_n keeps the dead time too: still spinning up
    assert late.state.omega[0] > w_late[-1]
