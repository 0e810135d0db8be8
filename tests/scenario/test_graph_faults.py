"""Graph faults (issue 19 item 5): a process of the onboard graph killed with SIGKILL in flight ends in a
defined outcome, the flight controller's landing, never in a vehicle flying on stale commands.

- the composed onboard process (link, estimation, control and recorder at once): no setpoint reaches PX4
  any more, its offboard-loss failsafe (COM_OF_LOSS_T) lands and disarms; the recording keeps everything
  up to the recorder's unfinished chunk, and the evaluation reads its recovered copy;
- the estimation process alone (split layout): the controllers stop on stale odometry, the MAVLink node
  stops streaming and asks PX4 for AUTO.LAND at once (``mavlink.land_on_stale``, set by the scenario).

Lockstep: the simulator stops waiting for a peer that stopped answering
(``sim.emulator.lockstep_release_after``), so the landing runs in simulated time as on the vehicle.
"""
import json
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]


def _fly(tmp_path, scenario):
    out = tmp_path / scenario
    r = subprocess.run(SAFEMAV + ["sim", scenario, "--seed", "1", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    return r, m, out


def test_killed_onboard_process_ends_in_the_flight_controllers_failsafe_landing(tmp_path):
    r, m, out = _fly(tmp_path, "kill_onboard")
    assert r.returncode == 0, (m.get("require_failed"), m.get("failure"), r.stderr[-2000:])
    assert m["process_exit_codes"]["onboard"] == -9
    assert m["took_off"] and m["altitude_at_kill_m"] > 1.5
    # PX4's COM_OF_LOSS_T (0.5 s) after the last setpoint, then down and disarmed where it was
    assert 0.4 <= m["failsafe_delay_s"] <= 0.8, m["events"]
    assert m["disarmed_after_kill"] and m["landed"]
    assert m["climb_m"] < 0.1 and m["drift_m"] < 1.0
    # the recording up to the kill: at most the unfinished chunk (0.5 s) is lost, and it is readable
    assert m["recording_gap_s"] < 0.8
    assert (out / "flight.recovered.mcap").is_file()


def test_killed_estimation_process_makes_the_link_ask_for_a_landing(tmp_path):
    r, m, out = _fly(tmp_path, "kill_estimation")
    assert r.returncode == 0, (m.get("require_failed"), m.get("failure"), r.stderr[-2000:])
    assert m["process_exit_codes"]["estimation"] == -9
    assert all(code == 0 for name, code in m["process_exit_codes"].items() if name != "estimation")
    # the NMPC's odometry timeout and the link's max_command_age_s (0.25 s): before PX4's own timeout
    assert m["failsafe_delay_s"] is not None and m["failsafe_delay_s"] < 0.5, m["events"]
    assert any("AUTO.LAND requested" in e for e in m["events"]), m["events"]
    assert m["disarmed_after_kill"] and m["landed"]
    assert m["climb_m"] < 0.1 and m["drift_m"] < 1.0
    # the recorder is another process: it keeps recording after the kill
    from safemav.record.series import load_series
    s = load_series(out / "flight.mcap", ["/fcu/state"])
    assert s["/fcu/state"]["t"].max() > m["kill_time_s"] + 3.0
