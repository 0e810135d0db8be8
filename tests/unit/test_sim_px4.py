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


def test_offboard_is_available_from_one_setpoint_until_com_of_loss_t_as_px4():
    """PX4 commander (offboard_control_update): each setpoint is a proof of life; OFFBOARD is available
    from the first one on (MAVSDK's one-setpoint-then-start) and lost COM_OF_LOSS_T after the last."""
    p = Plant()
    fs = FlightStack(p.vehicle)
    st = p.state
    assert not fs.request_mode(0.0, MAIN_OFFBOARD, 0, st)[0]            # no setpoint ever: denied
    assert fs.events[-1][1] == "Switching to Offboard denied: no signal"
    fs.on_setpoint(Setpoint("attitude", 1.0, q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    assert not fs.request_mode(1.0 + fs.p.offboard_loss_s + 0.01, MAIN_OFFBOARD, 0, st)[0]   # too old
    assert fs.request_mode(1.0 + fs.p.offboard_loss_s - 0.01, MAIN_OFFBOARD, 0, st)[0]       # one is enough
    t = 1.0 + fs.p.offboard_loss_s - 0.01
    fs.supervise(t, st, True, False, 1.0, 16.0)
    assert fs.main_mode == MAIN_OFFBOARD
    fs.on_setpoint(Setpoint("attitude", 1.4, q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    fs.supervise(1.4 + fs.p.offboard_loss_s, st, True, False, 1.0, 16.0)     # exactly COM_OF_LOSS_T: kept
    assert fs.main_mode == MAIN_OFFBOARD
    fs.supervise(1.4 + fs.p.offboard_loss_s + 0.01, st, True, False, 1.0, 16.0)
    assert fs.main_mode == MAIN_POSCTL and fs.n_offboard_losses == 1     # on the ground: Position
    # a late, older setpoint does not move the proof of life back
    fs.on_setpoint(Setpoint("attitude", 3.0, q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    fs.on_setpoint(Setpoint("attitude", 2.0, q_WB=np.array([0, 0, 0, 1.0]), thrust=0.0))
    assert fs.t_setpoint == 3.0


def test_prearm_checks_say_why_and_block_arming():
    p = Plant()
    fs = FlightStack(p.vehicle)
    st = p.state
    fs.supervise(0.0, st, True, False, 0.9, 16.0)
    assert fs.prearm_failures(0.0) == []
    fs.sensor_failures["gyro"] = "off"                      # MAV_CMD_INJECT_FAILURE gyro off
    assert fs.prearm_failures(0.0) == [("gyro", "Preflight Fail: Gyro Sensor 0 missing")]
    ok, why = fs.request_arm(0.0, True)
    assert not ok and why == "Preflight Fail: Gyro Sensor 0 missing" and not fs.armed
    assert fs.request_arm(0.0, True, force=True)[0]          # forced (param2 = 21196) arms anyway
    fs.request_arm(0.1, False)
    del fs.sensor_failures["gyro"]
    fs.request_mode(0.2, MAIN_AUTO, SUB_LAND, st)
    assert [s for s, _ in fs.prearm_failures(0.2)] == ["mode"]
    fs.request_mode(0.2, MAIN_POSCTL, 0, st)
    fs.supervise(0.3, st, True, False, 0.05, 14.0)
    assert fs.prearm_failures(0.3) == [("battery", "Arming denied: battery low")]
    assert fs.request_arm(0.3, True) == (False, "Arming denied: battery low")
