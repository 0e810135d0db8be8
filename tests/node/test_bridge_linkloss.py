"""Killing the ground station (a real `safemav gcs --json` subprocess) mid-flight changes nothing onboard.

- In a real flying closed loop: `safemav sim hover_bridge` (simulator + PixRacer emulator over
  MAVLink, estimation, fault identification, NMPC, allocation, mission and the Zenoh bridge, as
  separate processes over Fast DDS) with a ground station attached; it is killed with SIGKILL while
  the vehicle hovers. The flight is judged from the run's own metrics.json and series.npz.
- With the bridge in-process and a small stub graph: the onboard topics keep flowing, the link-loss
  policy reaches the mission only after the timeout, once; a new ground station then reconnects and
  resynchronises (and so does the same ground session after a bridge restart).
"""
import json
import re
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import MissionState
from safemav_interfaces.srv import SetMissionMode

from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED
from safemav_bridge import security
from safemav_bridge.gcs import GroundLink
from safemav_bridge.node import BridgeNode
from safemav_tools.scenario import free_port

ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]
TIMEOUT_S = 2.0


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("bridge_keys")
    security.generate(d)
    return d


def _wait(cond, timeout_s, run, what):
    """Poll ``cond`` until true; fail early (with the run's output) if the run has ended."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        if run.poll() is not None:
            pytest.fail(f"the run ended (code {run.returncode}) before {what}:\n{run.stdout.read()[-3000:]}")
        time.sleep(0.1)
    pytest.fail(f"not within {timeout_s} s: {what}")


def _events(metrics) -> list[tuple[float, str, str]]:
    """metrics.json events "12.34s node: message" → (t, node, message)."""
    out = []
    for e in metrics["events"]:
        head, _, msg = e.partition(": ")
        t, _, node = head.partition("s ")
        out.append((float(t), node, msg))
    return out


def test_killing_the_ground_station_mid_flight_changes_nothing_onboard(tmp_path, keys):
    """The real closed loop hovers at 2 m with a ground station attached; the ground station is killed
    (SIGKILL); the bridge notices after link.timeout_s (3 s, params/bridge.yaml) and applies its policy
    (hold: the mission, already holding, keeps the same point); the flight goes on as before."""
    port = free_port("tcp")
    out = tmp_path / "run"
    env = dict(os.environ, SAFEMAV_BRIDGE_KEYS=str(keys), PYTHONUNBUFFERED="1")
    run = subprocess.Popen(SAFEMAV + ["sim", "hover_bridge", "--duration", "20", "--seed", "3", "--no-record", "--quiet",
                                      "--out", str(out),
                                      "--set", f"bridge.zenoh.listen=tls/127.0.0.1:{port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)
    gcs = observer = None
    lines = []
    try:
        log = out / "logs" / "onboard.log"      # the bridge is composed with the flight chain (graph compose:)
        _wait(lambda: log.exists() and "node(s) up" in log.read_text(errors="replace"), 240, run, "the bridge is up")
        gcs = subprocess.Popen(SAFEMAV + ["gcs", "--json", "--vehicle", "mav1", "--keys-dir", str(keys),
                                          "--connect", f"tls/127.0.0.1:{port}", "--heartbeat-hz", "5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        threading.Thread(target=lambda: [lines.append(json.loads(x)) for x in gcs.stdout], daemon=True).start()

        def seen(topic):
            return [r["msg"] for r in list(lines) if r["topic"] == topic and not r["resync"]]

        def hovering():        # the ground station decodes 1.5 s of hover and the bridge counts its heartbeats
            return (any(m["state"] == "Hold" and m["time_in_state_s"] >= 1.5 for m in seen("/mission/state"))
                    and any(m["link"] == "ok" for m in seen("bridge/status"))
                    and any(abs(m["pose"]["pose"]["position"]["z"] - 2.0) < 0.1 for m in seen("/odometry")))
        _wait(hovering, 120, run, "the ground station sees the vehicle hovering")
        od = seen("/odometry")
        t_kill = max(m["header"]["stamp"]["sec"] + 1e-9 * m["header"]["stamp"]["nanosec"] for m in od)
        assert seen("/mission/state")[-1]["mission"] == "hover" and gcs.poll() is None

        gcs.send_signal(signal.SIGKILL)                      # mid-flight, no goodbye
        gcs.wait(timeout=10)
        # watch the rest from the ground read-only: an observer sends no heartbeat (it is no link)
        observer = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", role="observer", timeout_ms=3000)
        _wait(lambda: (observer.status or {}).get("link") == "lost", 120, run, "the bridge reports the link lost")
        assert observer.status["link_losses"] == 1
        _wait(lambda: "/odometry" in observer.latest and "/mission/state" in observer.latest, 30, run,
              "the observer has telemetry")
        assert observer.latest["/mission/state"]["msg"].state == "Hold"
        assert abs(observer.latest["/odometry"]["msg"].pose.pose.position.z - 2.0) < 0.1
        text, _ = run.communicate(timeout=300)
    finally:
        for p in (gcs, run):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=30)
        if observer is not None:
            observer.close()
    assert run.returncode == 0, text[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["completed"] and "failure" not in m, m.get("failure")
    assert all(code == 0 for code in m["process_exit_codes"].values()), m["process_exit_codes"]
    # the run names the ground link's endpoint at its start and in metrics.json (issue 23): no log reading
    assert doc["bridge"]["endpoint"] == f"tls/127.0.0.1:{port}" and doc["bridge"]["vehicle_id"] == "mav1"
    assert f"--connect tls/127.0.0.1:{port}" in doc["bridge"]["connect"]
    assert f"bridge     Zenoh tls/127.0.0.1:{port}" in text, text[:2000]          # printed at the start
    assert "onboard" in m["process_exit_codes"]                      # the bridge ran in the graph:
    assert re.search(r"node\(s\) up: .*bridge", (out / "logs" / "onboard.log").read_text(errors="replace"))
    # the mission never left its hover: no state after Hold, the hold policy changed nothing
    assert m["mission_states"][-1] == "Hold" and not {"Land", "Abort", "Landed"} & set(m["mission_states"])
    assert m["mission_last_reason"] == "hold commanded"               # the link-loss policy's hold, nothing else
    assert m["hover_rmse_m"] < 0.05, m["hover_rmse_m"]

    ev = _events(m)
    t_hover = next(t for t, n, msg in ev if n == "mission" and msg.startswith("TakeOff -> Hold"))
    assert t_hover < t_kill
    after = [(n, msg) for t, n, msg in ev if t > t_hover]
    # after the hover began: the link loss and the policy reaching the mission, and nothing else
    # anywhere onboard (no estimator, fault, allocation, NMPC or FCU event: no failsafe, no mode change)
    assert sorted(after) == [("bridge", "ground link lost (no heartbeat for 3 s); policy hold"),
                             ("bridge", "link-loss policy hold sent to the mission: holding"),
                             ("mission", "command hold: holding")], after
    t_lost = next(t for t, n, msg in ev if msg.startswith("ground link lost"))
    assert t_lost > t_kill, (t_lost, t_kill)                          # the loss came after the kill
    # the bridge's log: the ground station had connected (before the clock started: no event in the
    # supervisor's series), and it was lost once
    blog = (out / "logs" / "onboard.log").read_text(errors="replace")
    assert blog.count("ground station connected") == 1 and blog.count("ground link lost") == 1, blog[-2000:]
    assert blog.index("ground station connected") < blog.index("ground link lost")

    # from the run's series (simulation ground truth, the mission's reference), in sim time
    s = np.load(out / "series.npz")
    gt, ref = s["gt"], s["ref"]
    hover_ref = ref[ref[:, 0] >= t_hover + 0.1, 1:4]
    assert len(hover_ref) > 50 and np.ptp(hover_ref, axis=0).max() < 1e-6      # one hover point throughout
    assert abs(hover_ref[0, 2] - 2.0) < 1e-6
    assert gt[-1, 0] > t_lost + 2.0                                             # flown well past the loss
    for t0, t1 in ((t_hover + 1.0, t_kill), (t_kill, t_lost), (t_lost, math.inf)):
        w = (gt[:, 0] >= t0) & (gt[:, 0] < t1)
        assert w.sum() > 20, (t0, t1)
        err = np.linalg.norm(gt[w, 1:4] - hover_ref[0], axis=1)
        assert err.max() < 0.05, (t0, t1, err.max())                           # before, during and after


def test_link_loss_policy_reaches_the_mission_once_after_the_timeout_and_a_new_ground_station_resyncs(ros, keys):
    """The link-loss mechanics, with a stub onboard graph (the real flight: the test above)."""
    port = free_port("tcp")
    bridge = ros.add(BridgeNode(overrides={
        "zenoh.keys_dir": str(keys), "zenoh.listen": f"tls/127.0.0.1:{port}",
        "link.timeout_s": TIMEOUT_S, "link.policy": "land"}, context=ros.context))
    # onboard graph: a producer, a consumer that must keep receiving, a mission server
    veh = ros.node("vehicle")
    odom_pub = veh.create_publisher(Odometry, topics.ODOMETRY, 20)
    ms_pub = veh.create_publisher(MissionState, topics.MISSION_STATE, QOS_LATCHED)
    seq = [0]

    def tick():
        seq[0] += 1
        m = Odometry()
        m.pose.pose.position.x = float(seq[0])
        odom_pub.publish(m)
    veh.create_timer(0.02, tick)
    veh.create_timer(0.1, lambda: ms_pub.publish(MissionState(state="Waypoint", armed=True)))
    received = []
    veh.create_subscription(Odometry, topics.ODOMETRY, lambda m: received.append(m.pose.pose.position.x), 20)
    calls = []

    def mission(req, res):
        calls.append((req.mode, bridge.link.state))
        res.success, res.message, res.state = True, "landing", "LandP1"
        return res
    veh.create_service(SetMissionMode, topics.SRV_MISSION, mission)

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "safemav_bridge.gcs", "--json", "--vehicle", "mav1", "--keys-dir", str(keys),
         "--connect", f"tls/127.0.0.1:{port}", "--heartbeat-hz", "5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    reader = threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True)
    reader.start()
    ground2 = None
    try:
        # the ground station streams decoded telemetry and the bridge sees its heartbeats
        def streaming():
            return any('"topic": "/odometry"' in x for x in lines) and bridge.link.state == "ok"
        assert ros.spin_until(streaming, timeout=20), (sorted({json.loads(x)["topic"] for x in lines}), bridge.link.state, bridge.diag.counters, bridge.diag.values, proc.poll())
        rec = json.loads(next(x for x in lines if '"topic": "/odometry"' in x))
        assert rec["key"] == "mav1/odometry" and rec["type"] == "nav_msgs/msg/Odometry"
        assert rec["msg"]["pose"]["pose"]["position"]["x"] >= 1.0

        proc.send_signal(signal.SIGKILL)                   # mid-flight, no goodbye
        proc.wait(timeout=5)
        n0 = len(received)
        ros.spin_for(TIMEOUT_S / 2)                        # well inside the timeout
        assert calls == [] and bridge.link.state == "ok"   # nothing sent to the mission yet
        assert len(received) > n0 + 5                      # onboard topics keep flowing

        assert ros.spin_until(lambda: calls, timeout=10 * TIMEOUT_S)
        assert calls == [("land", "lost")]                 # the policy, once, after the loss
        assert bridge.diag.counters["link_losses"] == 1
        n1 = len(received)
        ros.spin_for(0.5)
        assert len(received) > n1 + 5 and calls == [("land", "lost")]   # still flowing, no repeat

        # a ground station reconnects: link regained, latest state resynchronised
        ground2 = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", heartbeat_hz=5, timeout_ms=2000)
        assert ros.spin_until(lambda: bridge.link.state == "ok" and "/mission/state" in ground2.latest, timeout=10)
        assert ground2.latest["/mission/state"]["msg"].state == "Waypoint"
        assert ground2.resyncs >= 1
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        if ground2 is not None:
            ground2.close()


def test_ground_station_reconnects_and_resyncs_after_a_bridge_restart(ros, keys):
    port = free_port("tcp")
    over = {"zenoh.keys_dir": str(keys), "zenoh.listen": f"tls/127.0.0.1:{port}"}
    first = ros.add(BridgeNode(overrides=over, context=ros.context))
    veh = ros.node("vehicle")
    ms_pub = veh.create_publisher(MissionState, topics.MISSION_STATE, QOS_LATCHED)
    state = ["Waypoint"]
    veh.create_timer(0.1, lambda: ms_pub.publish(MissionState(state=state[0], armed=True)))
    link = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", heartbeat_hz=5, timeout_ms=2000)
    try:
        assert ros.spin_until(lambda: "/mission/state" in link.latest and first.link.state == "ok", timeout=10)
        first.close()                                       # the onboard bridge goes away
        assert ros.spin_until(lambda: not link.bridge_alive, timeout=10)
        resyncs = link.resyncs
        state[0] = "Follow"
        second = ros.add(BridgeNode(overrides=over, context=ros.context))
        # the same ground session reconnects by itself, resyncs and its heartbeats reach the new bridge
        assert ros.spin_until(lambda: link.bridge_alive and link.resyncs > resyncs and second.link.state == "ok"
                              and link.latest["/mission/state"]["msg"].state == "Follow", timeout=20)
    finally:
        link.close()
