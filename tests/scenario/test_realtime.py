"""The whole onboard graph against the wall clock (issue 18): no lockstep, the plant does not wait.

Functional only: the vehicle takes off, flies a short square, lands, and the flight topics keep
their rates. No solve time or latency is asserted here (``safemav bench graph`` measures those).
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]

RATES_HZ = {"/imu": 400, "/odometry": 400, "/motor_health": 400, "/motor_commands": 100}


def _stamps(mcap: Path, topics) -> dict[str, np.ndarray]:
    from mcap.reader import make_reader
    out: dict[str, list] = {t: [] for t in topics}
    with open(mcap, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=list(topics)):
            out[ch.topic].append(msg.publish_time * 1e-9)       # the header stamp (sim clock)
    return {t: np.sort(np.array(v)) for t, v in out.items()}


def _mission_times(mcap: Path, first: str, last: str) -> tuple[float, float]:
    """Stamps of the first /mission/state in state ``first`` and the first in ``last``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    t = {}
    with open(mcap, "rb") as f:
        for _, _, msg, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/mission/state"]):
            t.setdefault(dec.state, msg.publish_time * 1e-9)
    assert first in t and last in t, sorted(t)
    return t[first], t[last]


def test_realtime_square_takes_off_keeps_the_rates_and_lands(tmp_path):
    out = tmp_path / "rt"
    r = subprocess.run(SAFEMAV + ["sim", "realtime_square", "--realtime", "--seed", "1", "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    states = m["mission_states"]
    assert m["took_off"] and "Landed" in states, (states, m.get("failure"))
    assert "Waypoint" in states or "Follow" in states or states.count("Hold") >= 1, states
    # the flight, from take-off to touchdown, in the recording's own stamps
    t_up, t_down = _mission_times(out / "flight.mcap", "TakeOff", "Landed")
    assert t_down - t_up > 10.0, (t_up, t_down)
    ev = [(float(e.partition("s ")[0]), e) for e in m["events"]]
    st = _stamps(out / "flight.mcap", RATES_HZ)
    for topic, hz in RATES_HZ.items():
        s = st[topic]
        n = np.count_nonzero((s >= t_up) & (s < t_down))
        assert n >= 0.99 * hz * (t_down - t_up), (topic, n, hz * (t_down - t_up))
    # healthy flight: the fault monitor declared nothing, the NMPC never fell back
    assert not any("failed: isolated" in e or "motor" in e and "failed" in e for _, e in ev), [e for _, e in ev]
    assert m.get("nmpc_fallbacks", 0) == 0, m
