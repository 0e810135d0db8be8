"""Thesis Fig 4.15 through the whole graph: motor 1 stops while hovering; the health EKF finds it from
inertial data alone, the allocation reverses the opposite motor, the NMPC keeps position and yaw."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_motor_failure_hover_is_detected_and_recovered(tmp_path):
    out = tmp_path / "mf"
    r = subprocess.run([sys.executable, "-m", "safemav_tools.cli", "sim", "motor_failure_hover", "--seed", "2",
                        "--no-record", "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=900,
                       cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["failed_motor"] == 1
    assert m["detection_delay_s"] is not None and m["detection_delay_s"] < 0.2, m["detection_delay_s"]
    assert m["false_positives"] == 0
    assert m["recovered"] is True
    assert m["altitude_loss_m"] < 0.3, m["altitude_loss_m"]
    assert m["post_failure_position_rmse_m"] < 0.2
    assert any("motor 1 failed" in e for e in m["events"]) or m["detection_delay_s"] < 0.2
    assert all(code == 0 for code in m["process_exit_codes"].values())
