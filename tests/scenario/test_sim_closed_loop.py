"""Closed loop through the whole stack: simulator + PixRacer emulator (MAVLink over UDP) + MAVLink node +
estimator + fault monitor + mission + NMPC + allocation, as separate processes talking over Fast DDS."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]


def alive(out: Path) -> list[int]:
    """The run's graph processes (from OUT/logs/pids.json) that still exist."""
    pids = json.loads((out / "logs" / "pids.json").read_text()).values()
    left = []
    for pid in pids:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"safemav_tools.process" in cmd:
            left.append(pid)
    return left


def test_hover_through_the_whole_stack(tmp_path):
    out = tmp_path / "hover"
    r = subprocess.run(SAFEMAV + ["sim", "hover", "--duration", "20", "--seed", "1", "--no-record", "--quiet",
                                  "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["completed"] and doc["scenario"] == "hover" and doc["seed"] == 1
    assert all(code == 0 for code in m["process_exit_codes"].values()), m["process_exit_codes"]
    # (the supervisor may join after the first states: MissionState is latched, the last one is certain)
    assert m["mission_states"][-1] == "Hold" and "Landed" not in m["mission_states"], m["mission_states"]
    assert m["hover_rmse_m"] < 0.10, m["hover_rmse_m"]
    assert m["nmpc_ticks"] > 0.5 * 100 * (20 - 3)        # the NMPC ran at 100 Hz (seen from the supervisor)
    assert abs(m["simulated_s"] - 20.0) < 0.5 and 0.0 < m["real_time_factor"] < 100.0, m   # sim s per wall s
    assert (out / "position.png").stat().st_size > 10_000
    assert alive(out) == []                              # nothing left behind


@pytest.mark.parametrize("how", ["sigterm", "ctrl-c"])
def test_sigterm_or_ctrl_c_shuts_everything_down_cleanly(tmp_path, how):
    """SIGTERM to the launcher, or Ctrl-C in its terminal (SIGINT to the whole process group, the graph's
    processes included): every process stops in order, none is left, the launcher exits 0."""
    out = tmp_path / "term"
    p = subprocess.Popen(SAFEMAV + ["sim", "hover", "--duration", "600", "--no-record", "--quiet", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        log = out / "logs" / "onboard.log"     # link + estimation + control composed (graph compose:)
        while time.monotonic() < deadline and not (log.exists() and "node(s) up" in log.read_text()):
            time.sleep(0.5)
        assert log.exists() and "node(s) up" in log.read_text()
        assert len(alive(out)) == 2                      # sim, onboard
        time.sleep(3.0)
        if how == "sigterm":
            p.send_signal(signal.SIGTERM)
        else:
            os.killpg(p.pid, signal.SIGINT)
        text, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, text.decode(errors="replace")[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["metrics"]["failure"] == "interrupted"
    for name in ("sim", "onboard"):
        assert "stopped" in (out / "logs" / f"{name}.log").read_text(), name   # each shut down in order
    assert alive(out) == []


def test_step_settles_within_the_thesis_time_and_plots_the_predictions(tmp_path):
    """Thesis 4.8.1: from (1, 0, 3) yaw 0 to (-1, 0, 1) yaw 180 deg, settled (10 cm, 10 deg) in < 2.5 s,
    through NMPC + allocation + MAVLink + emulator; the predictions plot shows the planned horizons.
    The run records by default (no --no-record): the MCAP holds the flight, `safemav report` reads it."""
    from mcap.reader import make_reader
    out = tmp_path / "step"
    r = subprocess.run(SAFEMAV + ["sim", "step", "--seed", "1", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["settle_time_s"] is not None and m["settle_time_s"] < 2.5, m["settle_time_s"]
    assert m["overshoot_m"] < 0.10 and m["nmpc_fallbacks"] == 0, m
    assert (out / "predictions.png").stat().st_size > 20_000
    with open(out / "flight.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {ch.topic: summary.statistics.channel_message_counts.get(i, 0) for i, ch in summary.channels.items()}
    sim_s = m["simulated_s"]
    assert counts["/ground_truth/odometry"] > 0.9 * 100 * sim_s, counts    # 100 Hz truth, the whole run
    assert counts["/nmpc/predicted_path"] > 0 and counts["/motor_commands"] > 0, counts
    r = subprocess.run(SAFEMAV + ["report", str(out / "flight.mcap"), "--out", str(out / "report")],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "tracking (" in r.stdout and (out / "report" / "position.png").stat().st_size > 20_000
    assert json.loads((out / "report" / "metrics.json").read_text())["tracking"]["rmse_norm_m"] > 0.0
