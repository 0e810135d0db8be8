"""Aerial writing through the whole graph: simulator (arm, pen spring, wall) + emulator (MAVLink over
UDP) + MAVLink node + estimator + mission + writing node (hybrid NMPC) + allocation, as separate
processes over Fast DDS.  A short text ("=", two strokes) at 25 cm/s (params/scenarios/writing_short.yaml):
take off, approach the wall, write, retreat, land; the pen must have touched the wall and the text must
be where it was planned."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]


def test_write_a_short_text_on_the_wall(tmp_path):
    out = tmp_path / "writing"
    cmd = SAFEMAV + ["sim", "writing_short", "--seed", "2", "--no-record", "--quiet", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["completed"] and m["landed"], m.get("mission_states")
    assert m["writing_text"] == "="
    # contact happened, with about the planned force, and was not lost
    assert m["contact_s"] > 1.0, m["contact_s"]
    assert 0.15 < m["force_mean_n"] < 0.3, m["force_mean_n"]
    assert m["contact_lost_fraction"] < 0.02
    # end effector within +-5 mm per contact-frame axis, the written text within 5 mm of the plan
    assert max(m["ee_max_abs_mm"]) < 5.0, m["ee_max_abs_mm"]
    assert m["visual_mean_mm"] < 5.0 and m["visual_coverage"] > 0.9, (m["visual_mean_mm"], m["visual_coverage"])
    assert (out / "writing_text.png").stat().st_size > 10_000
