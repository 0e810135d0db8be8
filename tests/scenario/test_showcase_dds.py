"""The showcase over PX4's uXRCE-DDS topics (issue 21, item 4): the whole onboard graph with the px4_dds
link instead of mavlink, against the emulator's DDS face (graph sim_showcase_dds, sim.link dds), in
lockstep — take-off, the square, motor 1 stops at t = 16 s, the health EKF finds it, the allocation
reverses the opposite motor (negative ActuatorMotors controls under CA_R_REV), the pattern goes on,
landing. Lockstep counts simulated time, so the outcome does not depend on the machine's speed; the
wall-clock limit is the scenario runner's generous one."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_showcase_over_dds_completes_detects_recovers_and_lands(tmp_path):
    out = tmp_path / "showcase_dds"
    r = subprocess.run([sys.executable, "-m", "safemav_tools.cli", "sim", "showcase_dds", "--seed", "1",
                        "--no-record", "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=900,
                       cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["completed"] and m["passed"], {k: m.get(k) for k in ("failure", "mission_last_reason", "passed")}
    assert all(code == 0 for code in m["process_exit_codes"].values())
    # it really flew through the DDS link: the px4_dds node armed the emulated PX4 in OFFBOARD
    assert any("px4_dds: PX4 armed, mode OFFBOARD" in e for e in m["events"]), m["events"][:20]
    assert not any("mavlink" in e for e in m["events"])
    assert m["took_off"] and m["fcu_connected"]
    # the failure is found from inertial data alone, the vehicle recovers on five motors and lands
    assert m["failed_motor"] == 1
    assert m["detection_delay_s"] is not None and m["detection_delay_s"] < 0.2, m["detection_delay_s"]
    assert m["false_positives"] == 0
    assert m["recovered"] is True
    assert m["altitude_loss_m"] < 0.3, m["altitude_loss_m"]
    assert m["post_failure_position_rmse_m"] < 0.2, m["post_failure_position_rmse_m"]
    assert m["landed"] is True and m["mission_last_state"] == "Landed"
    # the simulated flight is the whole showcase (not cut short): take-off to landing
    assert m["simulated_s"] > 40.0, m["simulated_s"]
