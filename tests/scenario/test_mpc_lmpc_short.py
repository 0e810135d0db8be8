"""The linear-MPC graph in the simulator: take off and fly a short wavy print path through the MAVLink
node in attitude mode and the emulated PixRacer's attitude loop (scenario lmpc_short)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_lmpc_short_print_path_tracks_within_thesis_bound(tmp_path):
    exe = Path(sys.prefix) / "bin" / "safemav"
    out = tmp_path / "run"
    r = subprocess.run([str(exe), "sim", "lmpc_short", "--no-record", "--quiet", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert r.returncode == 0 and doc["completed"], r.stdout[-3000:] + r.stderr[-3000:]
    states = m["mission_states"]
    assert states[-2:] == ["Waypoint", "Hold"], states                      # the path was flown to its end
    assert not any("ailsafe" in e for e in m["events"]), m["events"]
    t0, t1 = m["aabm_window_s"]
    assert t1 - t0 > 8.0                                                    # the moving part of the path
    err = m["aabm_max_abs_err_xyz_m"]
    assert max(err) <= 0.015, err                                           # thesis 3.7.2: <= 1.5 cm per axis
    assert max(m["aabm_rmse_xyz_m"]) <= 0.006, m["aabm_rmse_xyz_m"]
    assert (out / "axis_box.png").is_file()
