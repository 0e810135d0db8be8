"""Landing on the moving ground vehicle through the whole graph (scenario landing): the camera
simulation, the tracker, the Fig 3.10 mission, the linear MPC, the MAVLink node and the emulated
PixRacer; touchdown on the simulator's moving deck, disarm."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_landing_on_the_moving_target_at_2p4_mps_with_wind(tmp_path):
    exe = Path(sys.prefix) / "bin" / "safemav"
    out = tmp_path / "run"
    # Table 3.1 experiment 6 (2.4 m/s), a breeze with gusts; the vehicle reaches the cross point at
    # 19 s (the MAV is there after ~15 s) to keep the run short
    r = subprocess.run([str(exe), "sim", "landing", "--no-record", "--quiet", "--seed", "2", "--out", str(out),
                        "--set", "target.speed=2.4", "--set", "target.arrive_s=19.0",
                        "--set", "sim.plant.wind.steady_mps=[2.0,1.0,0.0]",
                        "--set", "sim.plant.wind.gust_sigma_mps=[0.8,0.8,0.3]"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["completed"], r.stdout[-3000:] + r.stderr[-3000:]
    assert m["mission_states"][-5:] == ["Waypoint", "Follow", "LandP1", "LandP2", "Landed"], m["mission_states"]
    assert m["landing_success"] and m["landing_at_rest_on_deck"], m
    assert m["landing_e_xy_m"] <= 0.15, m["landing_e_xy_m"]                   # goal (thesis: up to 45.8 cm)
    assert 2.0 <= m["landing_target_speed_mps"] <= 3.0                          # it really landed on a moving deck
    assert m["landing_touchdown_speed_mps"] <= 3.0 and m["landing_touchdown_tilt_deg"] <= 15.0
    assert 2.0 <= m["landing_time_from_first_detection_s"] <= 15.0
    assert m["landing_disarmed_s"] is not None and m["landing_disarmed_s"] >= m["landing_touchdown_s"] - 0.1, m
    assert r.returncode == 0
    assert (out / "landing_time.png").is_file() and (out / "landing_xy.png").is_file()
