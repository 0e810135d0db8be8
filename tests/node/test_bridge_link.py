"""Bridge node ↔ ground station over real Zenoh sessions on loopback (mutual TLS + usrpwd + ACL).

Telemetry keys and CDR round trip, resync after reconnect, command round trip to real rclpy
service servers, rejected commands with their reasons, and peers that must get nothing.
"""
import json
import shutil
import threading
import time

import pytest
import zenoh
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from safemav_interfaces.msg import FcuState, MissionState, MotorHealth, SolverStats
from safemav_interfaces.srv import Arm, SetMissionMode
from sensor_msgs.msg import BatteryState, Image

from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED
from safemav_bridge import core, security
from safemav_bridge.gcs import GroundLink
from safemav_bridge.node import BridgeNode
from safemav_tools.scenario import free_port


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("bridge_keys")
    security.generate(d)
    with open(d / "users.txt", "a") as f:      # authenticates, but is in no ACL subject
        f.write("stranger:letmein\n")
    return d


class Vehicle:
    """The onboard side of a test: publishers, a mission + arm service server that records calls."""

    def __init__(self, ros, state="Idle", armed=False):
        self.n = ros.node("vehicle")
        self.calls = []
        self.state, self.armed = state, armed
        self.pubs = {
            "odom": self.n.create_publisher(Odometry, topics.ODOMETRY, 20),
            "ms": self.n.create_publisher(MissionState, topics.MISSION_STATE, QOS_LATCHED),
        }
        self.n.create_service(SetMissionMode, topics.SRV_MISSION, self._mission)
        self.n.create_service(Arm, topics.SRV_ARM, self._arm)
        self.odom = Odometry()
        self.odom.header.frame_id = topics.WORLD_FRAME
        self.odom.pose.pose.position.z = 1.0
        self.odom.pose.pose.orientation.w = 1.0
        self.n.create_timer(0.02, lambda: self.pubs["odom"].publish(self.odom))
        self.n.create_timer(0.1, self.publish_state)

    def publish_state(self):
        self.pubs["ms"].publish(MissionState(mission="showcase", state=self.state, armed=self.armed))

    def _mission(self, req, res):
        self.calls.append(("mission", req.mode, list(req.goal)))
        res.success, res.message, res.state = True, f"{req.mode} ok", "Hold" if req.mode == "hold" else self.state
        return res

    def _arm(self, req, res):
        self.calls.append(("arm", req.arm, req.force))
        res.success, res.message = True, "armed" if req.arm else "disarmed"
        return res


def start_bridge(ros, keys, port, **over):
    o = {"zenoh.keys_dir": str(keys), "zenoh.listen": f"tls/127.0.0.1:{port}", "rates.odometry_hz": 50.0,
         "rates.camera_image_hz": 5.0}
    o.update(over)
    return ros.add(BridgeNode(overrides=o, context=ros.context))


def ground(keys, port, role="gcs", **kw):
    return GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", role=role, timeout_ms=1500, **kw)


def command(ros, link, cmd, **args):
    """Send a command from a helper thread while the executor spins (the bridge answers in it)."""
    import threading
    out = {}
    th = threading.Thread(target=lambda: out.update(link.command(cmd, timeout=5.0, **args)))
    th.start()
    ros.spin_until(lambda: not th.is_alive(), timeout=8.0)
    th.join()
    return out


def send_raw(ros, link, cmd, payload):
    import threading
    out = {}
    th = threading.Thread(target=lambda: out.update(link.send_raw(cmd, payload, timeout=5.0)))
    th.start()
    ros.spin_until(lambda: not th.is_alive(), timeout=8.0)
    th.join()
    return out


def test_telemetry_keys_and_payloads_are_the_original_cdr(ros, keys):
    port = free_port("tcp")
    start_bridge(ros, keys, port)
    v = Vehicle(ros)
    extra = ros.node("extra")
    msgs_out = {
        topics.MOTOR_HEALTH: (MotorHealth, MotorHealth(health=[1.0, 0.9, 0.2, 1.0, 1.0, 1.0], failed=[False] * 6)),
        topics.NMPC_STATS: (SolverStats, SolverStats(solver="nmpc/rti-hpipm", solve_time_ms=5.6, deadline_ms=10.0)),
        topics.FCU_STATE: (FcuState, FcuState(connected=True, armed=False, mode="OFFBOARD")),
        topics.BATTERY: (BatteryState, BatteryState(voltage=16.2)),
        topics.DIAGNOSTICS: (DiagnosticArray, DiagnosticArray(status=[DiagnosticStatus(name="estimator",
                                                                                       message="ok")])),
    }
    for name, (typ, m) in msgs_out.items():
        pub = extra.create_publisher(typ, name, QOS_LATCHED if name == topics.FCU_STATE else 10)
        extra.create_timer(0.05, lambda pub=pub, m=m: pub.publish(m))
    img = Image(height=48, width=64, encoding="mono8", step=64)
    img.data = bytes(range(256)) * 12
    ipub = extra.create_publisher(Image, topics.CAMERA_IMAGE, 1)
    extra.create_timer(0.05, lambda: ipub.publish(img))
    v.odom.pose.pose.position.x = 1.5
    v.odom.twist.twist.linear.y = -0.25

    raw = {}
    link = ground(keys, port)
    diags = []      # /diagnostics carries other nodes' status too (the bridge's own): keep every sample

    def on_sample(s):
        raw.setdefault(str(s.key_expr), (s.payload.to_bytes(), str(s.encoding)))
        if str(s.key_expr) == "mav1/diagnostics":
            diags.append(s.payload.to_bytes())
    sub = link.z.declare_subscriber("mav1/**", on_sample)
    want = {"mav1/odometry", "mav1/mission/state", "mav1/motor_health", "mav1/nmpc/stats", "mav1/fcu/state",
            "mav1/battery", "mav1/diagnostics", "mav1/camera/image", "mav1/bridge/status"}
    try:
        assert ros.spin_until(lambda: want <= set(raw), timeout=10), sorted(raw)
        # the payloads are the publishers' CDR bytes (padding bytes may differ): they decode to the originals
        assert deserialize_message(raw["mav1/odometry"][0], Odometry) == v.odom
        assert raw["mav1/odometry"][1] == "application/cdr;nav_msgs/msg/Odometry"
        assert raw["mav1/odometry"][0][:4] == serialize_message(v.odom)[:4]      # CDR encapsulation header
        for name in (topics.NMPC_STATS, topics.MOTOR_HEALTH, topics.FCU_STATE):
            typ, m = msgs_out[name]
            assert deserialize_message(raw["mav1" + name][0], typ) == m, name
        typ, m = msgs_out[topics.DIAGNOSTICS]
        assert ros.spin_until(lambda: any(deserialize_message(b, typ) == m for b in diags), timeout=5)
        assert deserialize_message(raw["mav1/battery"][0], BatteryState).voltage == pytest.approx(16.2)  # NaN fields
        assert "mav1/gcs/heartbeat" not in raw and not any(k.startswith("mav1/cmd") for k in raw)
        # decoded by the ground station
        od = link.latest["/odometry"]["msg"]
        assert od.pose.pose.position.x == 1.5 and od.twist.twist.linear.y == -0.25
        assert link.latest["/mission/state"]["msg"].state == "Idle"
        assert link.latest["/fcu/state"]["msg"].mode == "OFFBOARD"
        im = link.latest["/camera/image"]["msg"]
        assert (im.width, im.height, im.step) == (32, 24, 32)          # decimated by 2
        assert bytes(im.data[:4]) == bytes([0, 2, 4, 6])
        st = json.loads(raw["mav1/bridge/status"][0])
        assert st["vehicle"] == "mav1" and st["policy"] == "hold"
    finally:
        sub.undeclare()
        link.close()


def test_rate_limit_per_topic(ros, keys):
    port = free_port("tcp")
    start_bridge(ros, keys, port, **{"rates.odometry_hz": 0.0, "rates.battery_hz": 2.0})
    n = ros.node("burst")
    pub = n.create_publisher(BatteryState, topics.BATTERY, 100)
    got = []
    link = ground(keys, port)
    link.z.declare_subscriber("mav1/battery", lambda s: got.append(1))
    odo = []
    link.z.declare_subscriber("mav1/odometry", lambda s: odo.append(1))
    Vehicle(ros)                                       # publishes odometry at 50 Hz: disabled by rate 0
    try:
        assert ros.spin_until(lambda: pub.publish(BatteryState(voltage=1.0)) or len(got) >= 1, timeout=10)
        got.clear()
        for i in range(300):                          # a burst far faster than 2 Hz
            pub.publish(BatteryState(voltage=float(i)))
            ros.executor.spin_once(timeout_sec=0)
        ros.spin_for(0.3)
        assert len(got) <= 3, len(got)
        assert odo == []
    finally:
        link.close()


def test_resync_latest_state_after_ground_reconnect(ros, keys):
    port = free_port("tcp")
    start_bridge(ros, keys, port)
    v = Vehicle(ros, state="Waypoint", armed=True)
    first = ground(keys, port)
    try:
        assert ros.spin_until(lambda: "/mission/state" in first.latest, timeout=10)
    finally:
        first.close()
    v.state = "Follow"
    ros.spin_for(0.3)
    # a new ground station gets the latest state from the bridge before any new publication
    got = []
    second = ground(keys, port, on_sample=lambda topic, m, t, resync: got.append((topic, resync)))
    try:
        assert ros.spin_until(lambda: ("/mission/state", True) in got, timeout=10), got
        assert second.latest["/mission/state"]["msg"].state == "Follow" and second.resyncs >= 1
    finally:
        second.close()


def test_command_round_trip_reaches_the_graph(ros, keys):
    port = free_port("tcp")
    start_bridge(ros, keys, port)
    v = Vehicle(ros, state="Idle", armed=False)
    link = ground(keys, port)
    try:
        ros.spin_for(0.5)
        r = command(ros, link, "arm")
        assert r["accepted"] and r["stage"] == "service" and r["reason"] == "armed", r
        assert v.calls == [("arm", True, False)]
        v.state, v.armed = "Waypoint", True
        ros.spin_for(0.3)
        r = command(ros, link, "goto", goal=[2.0, 1.0, 1.5, 0.5])
        assert r["accepted"], r
        assert v.calls[-1] == ("mission", "goto", [2.0, 1.0, 1.5, 0.5])
        r = command(ros, link, "hold")
        assert r["accepted"] and r["state"] == "Hold" and v.calls[-1][:2] == ("mission", "hold")
    finally:
        link.close()


def test_invalid_commands_are_rejected_with_their_reason(ros, keys):
    port = free_port("tcp")
    bridge = start_bridge(ros, keys, port, **{"commands.burst": 3, "commands.rate_per_s": 0.5})
    v = Vehicle(ros, state="Waypoint", armed=True)
    link = ground(keys, port)
    try:
        ros.spin_for(0.5)
        r = command(ros, link, "goto", goal=[50.0, 0.0, 1.0, 0.0])
        assert not r["accepted"] and "outside geofence" in r["reason"] and r["stage"] == "validation"
        env = link.envelope("hold")
        assert send_raw(ros, link, "hold", env)["accepted"]
        r = send_raw(ros, link, "hold", env)                          # the same bytes again
        assert not r["accepted"] and "replayed" in r["reason"]
        r = send_raw(ros, link, "hold", link.envelope("hold", t=time.time() - 60))
        assert not r["accepted"] and "stale" in r["reason"]
        forged = core.seal(bytes(32), {"vehicle": "mav1", "sender": "gcs", "channel": "cmd", "cmd": "land",
                                       "args": {}, "seq": 2 ** 62, "t": time.time()})
        r = send_raw(ros, link, "land", forged)
        assert not r["accepted"] and "bad signature" in r["reason"]
        r = send_raw(ros, link, "land", b"\x00\xffgarbage")
        assert not r["accepted"] and "malformed" in r["reason"]
        r = command(ros, link, "hold")                                # 3rd token of the burst
        r = command(ros, link, "hold")
        assert not r["accepted"] and "rate limit" in r["reason"]
        assert command(ros, link, "abort")["accepted"]                # abort is never rate-limited
        modes = [c[1] for c in v.calls]
        assert modes.count("hold") == 2 and "goto" not in modes and "land" not in modes and modes[-1] == "abort"
        assert bridge.gate.rejected["envelope"] == 2 and bridge.gate.rejected["replay"] == 2
        assert bridge.diag.counters["commands_rejected"] >= 6
    finally:
        link.close()


def _raw_client(keys, port, user, password, cert=True, proto="tls", ca=None):
    tls = ""
    if proto == "tls":
        tls = f'root_ca_certificate: {json.dumps(str(ca or keys / "ca.pem"))}, verify_name_on_connect: true,'
        if cert:
            tls += (f'connect_private_key: {json.dumps(str(keys / "gcs.key"))}, '
                    f'connect_certificate: {json.dumps(str(keys / "gcs.pem"))}, enable_mtls: true,')
    text = f"""{{ mode: "client", connect: {{ endpoints: ["{proto}/127.0.0.1:{port}"], timeout_ms: 1000,
      exit_on_failure: true }}, scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
      transport: {{ link: {{ tls: {{ {tls} }} }}, auth: {{ usrpwd: {{ user: "{user}", password: "{password}" }} }} }} }}"""
    return zenoh.open(zenoh.Config.from_json5(text))


def test_peers_without_credentials_or_outside_the_acl_get_nothing(ros, keys, tmp_path):
    port = free_port("tcp")
    start_bridge(ros, keys, port)
    v = Vehicle(ros, state="Waypoint", armed=True)
    pw = json.loads((keys / "secrets.json").read_text())["users"]["gcs"]
    other = tmp_path / "other_ca"
    security.generate(other)                                       # a certificate from another CA
    refused = {
        "wrong password": dict(user="gcs", password="not-" + pw),
        "no password": dict(user="gcs", password=""),
        "no client certificate": dict(user="gcs", password=pw, cert=False),
        "plain tcp": dict(user="gcs", password=pw, proto="tcp"),
    }
    for what, kw in refused.items():
        with pytest.raises(zenoh.ZError):
            _raw_client(keys, port, **kw).close()
        ros.spin_for(0.05)
    bad_ca = tmp_path / "bad"                                      # right password, foreign certificate
    shutil.copytree(keys, bad_ca)
    for n in ("gcs.pem", "gcs.key"):
        shutil.copy(other / n, bad_ca / n)
    with pytest.raises(zenoh.ZError):
        GroundLink("mav1", bad_ca, f"tls/127.0.0.1:{port}", timeout_ms=1000).close()

    # authenticated but outside the ACL: a user in users.txt with no subject, and the operator's
    # user/password on the observer's certificate (a subject needs both username and certificate CN)
    got = []
    outsiders = [_raw_client(keys, port, "stranger", "letmein")]
    mixed = tmp_path / "mixed"
    shutil.copytree(keys, mixed)
    for n in ("gcs.pem", "gcs.key"):
        shutil.copy(keys / n.replace("gcs", "observer"), mixed / n)
    outsiders.append(GroundLink("mav1", mixed, f"tls/127.0.0.1:{port}", heartbeat_hz=0, timeout_ms=1000).z)
    observer = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", role="observer", timeout_ms=1000)
    operator = ground(keys, port)

    def gets(z, selectors, payload=None):
        out = []

        def run():
            for sel in selectors:
                out.extend(str(r.ok.key_expr) if r.ok is not None else "error" for r in
                           z.get(sel, payload=payload, timeout=1.0))
        th = threading.Thread(target=run)
        th.start()
        ros.spin_until(lambda: not th.is_alive(), timeout=10)
        th.join()
        return out

    try:
        for z in outsiders:
            z.declare_subscriber("mav1/**", lambda smp: got.append(str(smp.key_expr)))
        ros.spin_until(lambda: "/odometry" in observer.latest and "/odometry" in operator.latest, timeout=10)
        env = operator.envelope("land")
        for z in outsiders:
            assert gets(z, ["mav1/cmd/land", "mav1/latest/**", "mav1/**"], env) == []
        assert gets(observer.z, ["mav1/cmd/land"], env) == []          # observer: no commands...
        assert "mav1/latest/mission/state" in gets(observer.z, ["mav1/latest/**"])   # ...but may read
        ros.spin_for(0.3)
        assert got == [], got[:5]                 # outsiders received no telemetry at all
        assert v.calls == []                      # and nobody commanded anything
        r = command(ros, operator, "hold")
        assert r["accepted"] and v.calls == [("mission", "hold", [0.0] * 4)]   # only the operator commands
    finally:
        for z in outsiders:
            z.close()
        observer.close()
        operator.close()


def test_missing_keys_stop_the_node_with_one_clear_line(ros, tmp_path):
    from safemav.common.params import ParamError
    with pytest.raises(ParamError) as e:
        BridgeNode(overrides={"zenoh.keys_dir": str(tmp_path / "empty")}, context=ros.context)
    assert "safemav gcs keys" in str(e.value) and "zenoh.keys_dir" in str(e.value) and "\n" not in str(e.value)


def test_bad_heartbeats_are_counted_and_do_not_count_as_a_link(ros, keys):
    port = free_port("tcp")
    bridge = start_bridge(ros, keys, port)
    link = ground(keys, port, heartbeat_hz=0)
    try:
        ros.spin_for(0.3)
        pub = link.z.declare_publisher("mav1/gcs/heartbeat")
        rejected = lambda: bridge.diag.counters.get("heartbeats_rejected", 0)      # noqa: E731
        # a put before the route to the bridge is up is dropped (on a loaded machine that took longer than
        # the 0.3 s above, once in CI): send the bad ones again until they arrive
        for _ in range(20):
            for payload in (b"", b"\xff" * 10, b"x" * 100_000, link.envelope("heartbeat", channel="cmd")):
                pub.put(payload)
            if ros.spin_until(lambda: rejected() >= 4, timeout=0.5):
                break
        assert rejected() >= 4
        assert bridge.link.state == "never"
        good = link.envelope("heartbeat", channel="hb")
        pub.put(good)
        assert ros.spin_until(lambda: bridge.link.state == "ok", timeout=5)
        n = rejected()
        pub.put(good)                                   # a replayed heartbeat is not a heartbeat
        assert ros.spin_until(lambda: rejected() >= n + 1, timeout=5)
        assert bridge.diag.counters["heartbeats"] == 1
    finally:
        link.close()
