"""Simulated delta arm (safemav.sim.arm): servo lag and speed limit, pen spring against the wall, the
reaction wrench on the MAV (contact force at the pen tip, CoM-shift moment of eq 5.3b)."""
import math

import numpy as np
import pytest

from safemav.arm import kinematics as AK
from safemav.sim.arm import SimArm, SimArmParams


def at_wall(arm, pen_m, **kw):
    """Body position that puts the nominal pen tip pen_m into the wall (level, facing +x)."""
    x = arm.wall[0] - arm.r_BE0[0] + pen_m
    return arm.step(0.01, [x, 0.0, 1.5], [0, 0, 0, 1], np.zeros(3), np.zeros(3), **kw)


def test_spring_force_and_moment_in_contact_and_nothing_in_free_flight():
    arm = SimArm(SimArmParams(enabled=True, friction_coeff=0.0, force_noise_n=0.0))
    o = at_wall(arm, -0.01)
    assert o.f_c == 0.0 and np.all(o.F_W == 0) and np.allclose(o.M_B, 0.0)
    o = at_wall(arm, 0.005)
    assert o.f_c == pytest.approx(42.95 * 0.005, rel=1e-6)
    assert np.allclose(o.F_W, [-o.f_c, 0, 0])                     # the wall pushes the MAV back
    # pen tip below the CoM and ahead of it: pushing back (-x) at z < 0 pitches nose-up... about +y
    r_BE = arm.r_BE0
    assert np.allclose(o.M_B, np.cross(r_BE, o.F_W), atol=1e-12)
    assert o.M_B[1] > 0
    # bottoming out beyond the spring travel: stiff
    o2 = at_wall(arm, arm.p.pen_travel_m + 0.002)
    assert o2.f_c > 42.95 * arm.p.pen_travel_m + 42.95 * 0.002 * 50


def test_com_shift_moment_and_servo_lag_with_speed_limit():
    arm = SimArm(SimArmParams(enabled=True, wall_enabled=False, force_noise_n=0.0))
    goal = np.array(arm.delta.nominal_theta_rad) + np.array([0.5, 0.5, 0.5])   # pulls E towards the base
    arm.command(goal)
    o = arm.step(0.01, [0, 0, 1], [0, 0, 0, 1], np.zeros(3), np.zeros(3))
    step = o.theta - np.array(arm.delta.nominal_theta_rad)
    # first-order lag would move 0.5 (1 - e^{-1/3}) = 0.14 rad in 10 ms; the speed limit allows 0.102
    assert np.allclose(step, arm.p.servo_max_speed_radps * 0.01)
    for _ in range(100):
        o = arm.step(0.01, [0, 0, 1], [0, 0, 0, 1], np.zeros(3), np.zeros(3))
    assert np.allclose(o.theta, goal, atol=1e-4)
    assert np.allclose(o.r_AE, AK.forward(goal, arm.geo))
    d = arm.C_BA @ o.r_AE + arm.r_BA - arm.r_BE0
    assert np.allclose(o.M_B, np.cross(d, [0, 0, -arm.p.m_e_kg * 9.81]))
    assert np.linalg.norm(o.M_B) > 1e-4


def test_friction_opposes_the_pen_motion_along_the_wall_and_bad_goals_are_refused():
    arm = SimArm(SimArmParams(enabled=True, friction_coeff=0.2, force_noise_n=0.0))
    x = arm.wall[0] - arm.r_BE0[0] + 0.005
    o = arm.step(0.01, [x, 0, 1.5], [0, 0, 0, 1], np.array([0.0, 0.1, 0.0]), np.zeros(3))
    assert o.F_W[1] < 0 and abs(o.F_W[1]) <= 0.2 * o.f_c + 1e-12
    assert not arm.command([math.nan, 0, 0]) and not arm.command([0.0, 0.0]) and not arm.command([2.5, 0, 0])
    assert arm.n_rejected == 3
