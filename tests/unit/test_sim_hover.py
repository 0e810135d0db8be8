"""Closed-loop flights with the emulator's own PX4-like controller (no sockets)."""
from __future__ import annotations

import dataclasses

import numpy as np

from safemav.sim.core import Plant
from safemav.sim.emulator import Px4Emulator, run_hover


def test_hover_holds_position_for_20s():
    m = run_hover(20.0, seed=0)
    assert not m["crashed"]
    assert m["hover_rmse_m"] < 0.05, m
    assert m["max_err_m"] < 0.15, m
    assert m["real_time_factor"] > 1.0


def _hover_command(soc: float) -> float:
    from safemav.sim.schema import PlantParams
    pp = PlantParams()
    pp = dataclasses.replace(pp, battery=dataclasses.replace(pp.battery, soc_init=soc))
    plant = Plant(plant=pp)
    emu = Px4Emulator(plant, udp=None, bind=None)
    emu.fcu.takeoff(plant.t, plant.state, 1.0)
    cmds = []
    while plant.t < 8.0:
        info = emu.tick()
        if plant.t > 5.0:
            cmds.append(info.motor_cmd.mean())
    assert abs(plant.state.r_WB[2] - 1.0) < 0.05
    return float(np.mean(cmds))


def test_hover_command_rises_as_the_battery_sags():
    """Normalised thrust maps to motor commands as on PX4, so the hover command depends on the
    battery voltage (thesis Fig 3.4) — what the linear MPC's T_ff identification has to capture."""
    full, low = _hover_command(1.0), _hover_command(0.2)
    assert 0.4 < full < 0.8
    assert low > full + 0.02


def test_partial_motor_fault_is_survived_by_the_hold_controller():
    plant = Plant()
    emu = Px4Emulator(plant, udp=None, bind=None)
    emu.fcu.takeoff(plant.t, plant.state, 1.5)
    while plant.t < 6.0:
        emu.tick()
    emu.inject_fault(0, 0.7)
    errs = []
    while plant.t < 12.0:
        info = emu.tick()
        errs.append(np.linalg.norm(info.truth.r_WB - [0, 0, 1.5]))
    assert plant.state.efficiency[0] == 0.7
    assert max(errs) < 0.3 and errs[-1] < 0.05


def test_identified_attitude_model_reproduces_the_emulated_loop():
    """Thesis 3.4.2 on the emulator: eq 3.4 fits the PX4-like attitude loop, eq 3.3 damping is
    positive, and the hover command falls with voltage (Fig 3.4)."""
    from safemav.sim.identify import identify
    r = identify(duration_s=8.0, seed=1, soc_levels=(1.0, 0.3))
    for b in (r["b_theta"], r["b_phi"]):
        assert b[0] > 10 and b[1] > 1 and b[2] > 0
        wn, zeta = np.sqrt(b[0]), b[1] / (2 * np.sqrt(b[0]))
        assert 3 < wn < 40 and 0.1 < zeta < 2
    assert r["fit_r2_theta"] > 0.8 and r["fit_r2_phi"] > 0.8
    assert 0.0 < r["c_x"] < 2.0 and 0.0 < r["c_y"] < 2.0
    assert r["hover_command_slope_per_v"] < 0
