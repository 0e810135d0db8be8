"""`safemav fly` runs the real-vehicle graph against a PixRacer (here the emulator, in real time, with no
motion capture): the pre-flight checks refuse to arm, with the reason, and nothing arms."""
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_fly_refuses_to_arm_without_a_converged_estimate(tmp_path):
    port, emu_port = free_udp_port(), free_udp_port()
    emu = subprocess.Popen([sys.executable, "-m", "safemav.sim.emulator", "--udp", f"127.0.0.1:{port}",
                            "--bind", f"127.0.0.1:{emu_port}", "--realtime"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT)
    out = tmp_path / "fly"
    try:
        r = subprocess.run([sys.executable, "-m", "safemav_tools.cli", "fly", "--mavlink", f"udpin:127.0.0.1:{port}",
                            "--duration", "12", "--no-record", "--quiet", "--out", str(out)],
                           capture_output=True, text=True, timeout=300, cwd=ROOT,
                           env=dict(os.environ, SAFEMAV_BRIDGE_KEYS=str(ROOT / ".cache" / "safemav" / "bridge")))
    finally:
        emu.terminate()
        emu_out, _ = emu.communicate(timeout=20)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    events = "\n".join(m["events"])
    assert m["fcu_connected"]                                            # the link came up (latched /fcu/state)
    # ... but there is no mocap, so no state estimate: the mission says why it does not arm
    assert m["mission_last_state"] == "Idle"
    assert "pre-flight checks failed" in m["mission_last_reason"] and "state estimate" in m["mission_last_reason"]
    assert "Armed" not in events and m["mission_states"] in ([], ["Idle"])
    assert "sim" not in m["process_exit_codes"]                          # the real graph: no simulator
