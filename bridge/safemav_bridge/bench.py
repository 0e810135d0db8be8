"""``safemav bench bridge --json``: onboard publish → ground receive latency of the state topic.

ROS publish (/odometry, rmw_fastrtps, in-process) → bridge raw subscription → Zenoh put over
TLS with mutual certificates, user/password and the ACL on loopback → ground-station client
subscriber. The publisher and the bridge share one process (as when composed onboard); the
ground station is a second process (default) or a thread of the same process (``ground="thread"``,
which adds GIL contention). Each message carries ``time.perf_counter()`` (CLOCK_MONOTONIC, shared
by processes on Linux) in ``pose.pose.position.x``; the ground records its arrival time and
decodes afterwards.
"""
from __future__ import annotations

import os
import tempfile
import threading
import time

import numpy as np


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ground_process(keys: str, port: int, out_path: str, n_total: int, deadline_s: float) -> int:
    """The ground side in its own process: records (arrival, send stamp, index) per message."""
    import json

    from rclpy.serialization import deserialize_message
    from nav_msgs.msg import Odometry

    from .gcs import GroundLink
    rows, done, probe = [], threading.Event(), threading.Event()

    def on(s):
        t_rx = time.perf_counter()
        m = deserialize_message(s.payload.to_bytes(), Odometry)
        i = int(m.pose.pose.position.y)
        if i == -2:                      # sentinel: the onboard side has sent everything
            done.set()
            return
        if i < 0:
            probe.set()
            return
        rows.append((t_rx, m.pose.pose.position.x, i, time.perf_counter() - t_rx))
        if i >= n_total - 1:
            done.set()
    link = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", heartbeat_hz=2.0)
    sub = link.z.declare_subscriber("mav1/odometry", on)
    try:
        probe.wait(deadline_s)
        print("probe", flush=True)
        done.wait(deadline_s)
        time.sleep(0.2)
    finally:
        sub.undeclare()
        link.close()
    with open(out_path, "w") as f:
        json.dump(rows, f)
    return 0


def bench(name: str = "bridge", quick: bool = False, ground: str = "process") -> dict:
    if name != "bridge":
        raise ValueError(f"unknown bench {name!r} (this module has: bridge)")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message

    from . import security
    from .gcs import GroundLink
    from .node import BridgeNode

    n_msgs, rate_hz, warmup = (200, 100.0, 30) if quick else (1000, 100.0, 50)
    tmp = tempfile.TemporaryDirectory(prefix="safemav_bench_bridge_")
    keys = security.generate(tmp.name)["dir"]
    port = _free_port()
    ctx = rclpy.Context()
    from safemav.common.domain import free_domain
    rclpy.init(context=ctx, domain_id=free_domain())      # not a domain a flight or another run is on
    bridge = BridgeNode(overrides={"zenoh.keys_dir": keys, "zenoh.listen": f"tls/127.0.0.1:{port}",
                                   "rates.odometry_hz": 1000.0}, context=ctx)
    pub_node = rclpy.create_node("bench_publisher", context=ctx)
    pub = pub_node.create_publisher(Odometry, "/odometry", 20)
    # breakdown: when the bridge's callback sees each message (by CDR bytes)
    seen_bridge: dict = {}
    orig = bridge._on_topic

    def timed(t, raw):
        if t.name == "/odometry":
            seen_bridge[bytes(raw)] = time.perf_counter()
        orig(t, raw)
    bridge._on_topic = timed
    for sub_ in list(bridge.subscriptions):
        if sub_.topic_name == "/odometry":
            t_od = bridge.topics["/odometry"]
            sub_.callback = lambda raw, t=t_od: timed(t, raw)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(bridge)
    ex.add_node(pub_node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    arrivals: list = []          # (t_rx, send stamp, index, decode s)
    probe = threading.Event()
    proc = link = sub = None
    out_path = os.path.join(tmp.name, "ground.json")
    if ground == "process":
        import subprocess
        import sys
        proc = subprocess.Popen([sys.executable, "-m", "safemav_bridge.bench", "--ground", keys, str(port), out_path,
                                 str(warmup + n_msgs), "60"], stdout=subprocess.PIPE, text=True)
        threading.Thread(target=lambda: [probe.set() for line in proc.stdout if line.startswith("probe")],
                         daemon=True).start()
    else:
        def on(s_):
            t_rx = time.perf_counter()
            t0 = time.perf_counter()
            msg = deserialize_message(s_.payload.to_bytes(), Odometry)
            i = int(msg.pose.pose.position.y)
            if i < 0:
                probe.set()
            else:
                arrivals.append((t_rx, msg.pose.pose.position.x, i, time.perf_counter() - t0, bytes(s_.payload.to_bytes())))
        link = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", heartbeat_hz=2.0)
        sub = link.z.declare_subscriber("mav1/odometry", on)
    try:
        m = Odometry()
        m.header.frame_id = "world"
        t_end = time.monotonic() + 30
        m.pose.pose.position.y = -1.0
        while not probe.is_set() and time.monotonic() < t_end:     # wait until the route exists
            m.pose.pose.position.x = time.perf_counter()
            pub.publish(m)
            time.sleep(0.05)
        if not probe.is_set():
            raise RuntimeError("the ground station never received the probe")
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for i in range(warmup + n_msgs):
            t_next += period
            m.pose.pose.position.x = time.perf_counter()
            m.pose.pose.position.y = float(i)
            pub.publish(m)
            dt = t_next - time.perf_counter()
            if dt > 0:
                time.sleep(dt)
        time.sleep(0.5)
        if proc is not None:
            m.pose.pose.position.y = -2.0
            t_end = time.monotonic() + 20
            while proc.poll() is None and time.monotonic() < t_end:
                pub.publish(m)
                time.sleep(0.05)
            proc.wait(timeout=10)
            import json
            with open(out_path) as f:
                arrivals = [tuple(r) for r in json.load(f)]
        throttled = len(seen_bridge) - bridge.topics["/odometry"].forwarded
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        stop.set()
        th.join(timeout=2)
        if link is not None:
            sub.undeclare()
            link.close()
        bridge.close()
        ex.shutdown()
        bridge.destroy_node()
        pub_node.destroy_node()
        ctx.try_shutdown()
        tmp.cleanup()
    lat, dec, seen, ros_leg, zen_leg = [], [], set(), [], []
    stamp_to_bridge, n_at_bridge = {}, 0
    for raw, tb in seen_bridge.items():
        try:
            mm = deserialize_message(raw, Odometry)
        except Exception:
            continue
        stamp_to_bridge[mm.pose.pose.position.x] = tb
        if int(mm.pose.pose.position.y) >= warmup:
            n_at_bridge += 1
    for row in arrivals:
        t_rx, t_send, i, t_dec = row[:4]
        dec.append(t_dec)
        if i < warmup or i in seen:
            continue
        seen.add(i)
        lat.append(t_rx - t_send)
        tb = stamp_to_bridge.get(t_send)
        if tb is not None:
            ros_leg.append(tb - t_send)
            zen_leg.append(t_rx - tb)
    if not lat:
        raise RuntimeError("no message reached the ground station")
    ms = np.asarray(lat) * 1e3
    return {
        "name": "bridge",
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "n": int(ms.size),
        "p50_ms": float(np.median(ms)),
        "max_ms": float(ms.max()),
        "lost": int(n_msgs - ms.size),
        "lost_before_bridge": int(n_msgs - n_at_bridge),      # dropped by DDS (best-effort, depth 5)
        "throttled_at_bridge": int(throttled),   # rate limit 1000 Hz: bunched arrivals after a stall
        "rate_hz": rate_hz,
        "decode_median_us": float(np.median(dec) * 1e6),
        "ros_to_bridge_median_ms": float(np.median(ros_leg) * 1e3) if ros_leg else None,
        "ros_to_bridge_p99_ms": float(np.percentile(ros_leg, 99) * 1e3) if ros_leg else None,
        "bridge_to_ground_median_ms": float(np.median(zen_leg) * 1e3) if zen_leg else None,
        "bridge_to_ground_p99_ms": float(np.percentile(zen_leg, 99) * 1e3) if zen_leg else None,
        "path": "rclpy publish /odometry -> bridge (raw CDR) -> zenoh tls+mTLS+usrpwd+ACL loopback -> ground",
        "ground": ground,
        "quick": quick,
        "loadavg_1m": os.getloadavg()[0],
    }


if __name__ == "__main__":
    import json
    import sys
    if len(sys.argv) > 1 and sys.argv[1] == "--ground":
        k, port_, out_, n_, dl_ = sys.argv[2:7]
        raise SystemExit(_ground_process(k, int(port_), out_, int(n_), float(dl_)))
    print(json.dumps(bench("bridge", quick="--quick" in sys.argv,
                           ground="thread" if "--thread" in sys.argv else "process")))
