"""Vehicle files: they load through the shared validator, build a plant, and mark assumptions."""
from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import numpy as np
import pytest

from safemav.common import params
from safemav.common.vehicle import G, Vehicle
from safemav.sim.core import Plant
from safemav.sim.schema import SimConfig

VEHICLES = Path(__file__).resolve().parents[2] / "params" / "vehicles"
FILES = ["landing_mav.yaml", "hex_bidir.yaml", "mav_arm.yaml"]


@dataclasses.dataclass(frozen=True)
class _OtherNode:          # what any other node sees: only the shared /** vehicle block
    vehicle: Vehicle = params.section(Vehicle)


@pytest.mark.parametrize("name", FILES)
def test_vehicle_file_loads_and_hovers(name):
    path = VEHICLES / name
    cfg = params.load(SimConfig, [path], "sim")
    other = params.load(_OtherNode, [path], "nmpc")
    assert other.vehicle == cfg.vehicle
    assert cfg.vehicle.name == name.removesuffix(".yaml")
    p = Plant(cfg.vehicle, cfg.plant)
    assert p.mass_kg == pytest.approx(cfg.vehicle.mass_kg * cfg.plant.mass_scale)
    ev = np.linalg.eigvalsh(p.J)
    assert ev[2] <= ev[0] + ev[1]
    # hover is reachable with margin at a mid-charge voltage, and the plant holds it
    prop = cfg.vehicle.propulsion
    f_h = p.mass_kg * G / 6
    assert f_h < 0.7 * prop.f_max_pos
    assert 0.3 < float(prop.command_from_thrust(f_h, 14.8)) < 0.8
    p.set_state(r_WB=[0, 0, 3.0], on_ground=False)
    for _ in range(600):
        p.step_thrust(0.001, np.full(6, f_h))
    # the plant gives what was commanded up to its deliberate per-motor thrust mismatch (issue 19)
    assert p.state.f.sum() == pytest.approx(f_h * sum(cfg.plant.k_T_scale), rel=1e-6)


def _assumed_keys(cls, prefix=""):
    out = set()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out |= _assumed_keys(hints[f.name], prefix + f.name + ".")
        elif (f.metadata or {}).get("assumed"):
            out.add(prefix + f.name)
    return out


def _lines_by_key(text: str) -> dict:
    """dotted key (below ros__parameters) -> source line, for a block-style YAML file."""
    out, stack = {}, []
    for line in text.splitlines():
        s = line.split("#", 1)[0].rstrip()
        if not s.strip() or ":" not in s:
            continue
        indent = len(s) - len(s.lstrip())
        key = s.strip().split(":", 1)[0]
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, key))
        keys = [k for _, k in stack]
        if "ros__parameters" in keys:
            out[".".join(keys[keys.index("ros__parameters") + 1:])] = line
    return out


@pytest.mark.parametrize("name", FILES)
def test_every_assumed_value_in_the_file_is_marked(name):
    lines = _lines_by_key((VEHICLES / name).read_text())
    assumed = _assumed_keys(SimConfig)
    present = [k for k in assumed if k in lines]
    assert len(present) > 20
    missing = [k for k in present if "ASSUMED" not in lines[k]]
    # eq 2.9 tables are commented once above the four lists
    missing = [k for k in missing if not k.startswith("vehicle.propulsion.pwm_")]
    assert not missing, f"{name}: assumed values without '# ASSUMED': {missing}"


def test_bad_value_names_file_and_key(tmp_path):
    bad = (VEHICLES / "hex_bidir.yaml").read_text().replace("tau_reverse_s: 0.120", "tau_reverse_s: -1")
    f = tmp_path / "bad.yaml"
    f.write_text(bad)
    with pytest.raises(params.ParamError) as e:
        params.load(SimConfig, [f], "sim")
    msg = str(e.value)
    assert "bad.yaml" in msg and "plant.motors.tau_reverse_s" in msg and "-1" in msg
