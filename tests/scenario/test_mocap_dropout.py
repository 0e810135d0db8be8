"""Issue 5: a 0.5 s pose dropout in flight keeps the vehicle flying (whole graph, closed loop)."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_half_second_pose_dropout_in_flight_keeps_the_vehicle_flying(tmp_path):
    out = tmp_path / "drop"
    r = subprocess.run([sys.executable, "-m", "safemav_tools.cli", "sim", "mocap_dropout", "--no-record", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["mission_states"][-1] == "Hold"                    # still hovering after the dropout
    assert m["hover_rmse_m"] < 0.10 and m["position_max_err_m"] < 0.3, (m["hover_rmse_m"], m["position_max_err_m"])
    # the estimator said so: degraded during the dropout, ok again after it
    late = [e for e in m["events"] if "estimator" in e and float(e.split("s ", 1)[0]) >= 10.0]
    assert any("ok -> degraded" in e for e in late) and any("degraded -> ok" in e for e in late), late
    assert all(code == 0 for code in m["process_exit_codes"].values())
