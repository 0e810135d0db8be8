"""Killing the ground station (a real `gcs --json` subprocess) mid-flight changes nothing onboard:
the onboard topics keep flowing, the bridge keeps forwarding, and the link-loss policy reaches the
mission only after the timeout. A new ground station then reconnects and resynchronises."""
import json
import os
import signal
import socket
import subprocess
import sys
import threading

import pytest
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import MissionState
from safemav_interfaces.srv import SetMissionMode

from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED
from safemav_bridge import security
from safemav_bridge.gcs import GroundLink
from safemav_bridge.node import BridgeNode

TIMEOUT_S = 2.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("bridge_keys")
    security.generate(d)
    return d


def test_killing_the_ground_station_mid_flight_changes_nothing_onboard(ros, keys):
    port = free_port()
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
    port = free_port()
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
