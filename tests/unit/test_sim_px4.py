"""PX4-like flight stack (pure): mixer saturation priorities and commander rules."""
from __future__ import annotations

import numpy as np
import pytest

from safemav.common.vehicle import Vehicle, allocation_matrix
from safemav.sim.core import Plant
from safemav.sim.px4 import MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL, SUB_LAND, FlightStack, Setpoint


def _moments(fs: FlightStack, u: np.ndarray) -> np.ndarray:
    prop = fs.vehicle.propulsion
    f = prop.thrust_from_command(u, fs.voltage)
    return allocation_matrix(fs.vehicle.arm_length_m, prop) @ f


def test_mixer_small_moments_are_met():
    fs = FlightStack(Vehicle())
    fs.voltage = 15.5
    M = np.array([0.05, -0.08, 0.01])
    u0 = fs._mix(np.zeros(3), 0.5)
    u = fs._mix(M, 0.5)
    dM = _moments(fs, u)[:3] - _moments(fs, u0)[:3]
    np.testing.assert_allclose(dM, M, rtol=0.05, atol=2e-3)


def test_mixer_saturation_keeps_roll_pitch_and_the_share_of_yaw_that_fits():
    fs = FlightStack(Vehicle())
    fs.voltage = 15.5
    M = np.array([0.3, 0.0, 2.0])        # far more yaw than six props can give
    u = fs._mix(M, 0.5)
    assert u.min() >= fs.p.idle_command - 1e-12 and u.max() <= 1.0 + 1e-12
    got = _moments(fs, u)[:3] - _moments(fs, fs._mix(np.zeros(3), 0.5))[:3]
    assert got[0] == pytest.approx(0.3, rel=0.25)        # roll kept (to the linearised mixer's accuracy)
    assert 0.05 < got[2] < 2.0                           # yaw: partial, same sign, not dropped
    # roll/pitch beyond authority: scaled, still within bounds
    u = fs._mix(np.array([5.0, 5.0, 0.0]), 0.5)
    assert u.min() >= fs.p.idle_command - 1e-12 and u.max() <= 1.0 + 1e-12
    g = _moments(fs, u)[:2]
    assert g[0] > 0.3 and g[1] > 0.3


def test_commander_arming_rules_and_auto_disarm():
    p = Plant()
    fs = FlightStack(p.vehicle)
    st = p.state
    fs.supervise(0.0, st, True, False, 0.1, 14.0)
    ok, why = fs.request_arm(0.0, True)
    assert not ok and "battery" in why
    fs.supervise(0.0, st, True, False, 0.9, 16.0)
    fs.request_mode(0.0, MAIN_AUTO, SUB_LAND, st)
    assert not fs.request_arm(0.0, True)[0]              # LAND is not armable
    fs.request_mode(0.0, MAIN_POSCTL, 0, st)
    assert fs.request_arm(1.0, True)[0]
    fs.supervise(5.0, st, True, False, 0.9, 16.0)
    assert fs.armed
    fs.supervise(11.5, st, True, False, 0.9, 16.0)       # COM_DISARM_PRFLT = 10 s without take-off
    assert not fs.armed
    # airborne: disarm refused unless forced
    assert fs.request_arm(12.0, True)[0]
    fs.supervise(12.1, st, False, False, 0.9, 16.0)
    assert not fs.request_arm(12.2, False)[0]
    assert fs.request_arm(12.3, False, force=True)[0] and not fs.armed
    # not landed: arming refused
    assert not fs.request_arm(12.4, True)[0]


def test_offboard_needs_a_stream_faster_than_2hz():
    p = Plant()
    fs = FlightStack(p.vehicle)
    st = p.state
    for t in (0.0, 0.6):                                 # ~1.7 Hz: too slow
        fs.on_setpoint(Setpoint("attitude", t, q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    assert not fs.request_mode(0.7, MAIN_OFFBOARD, 0, st)[0]
    for t in np.arange(1.0, 2.0, 0.1):                   # 10 Hz
        fs.on_setpoint(Setpoint("attitude", float(t), q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    assert fs.request_mode(2.0, MAIN_OFFBOARD, 0, st)[0]
    fs.supervise(2.3, st, True, False, 1.0, 16.0)
    assert fs.main_mode == MAIN_OFFBOARD
    fs.supervise(2.55, st, True, False, 1.0, 16.0)       # 0.55 s since the last setpoint
    assert fs.main_mode == MAIN_POSCTL and fs.n_offboard_losses == 1
