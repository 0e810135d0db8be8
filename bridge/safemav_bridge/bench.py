"""``safemav bench bridge --json``: onboard publish → ground receive latency of the state topic.

ROS publish (/odometry, rmw_fastrtps, in-process) → bridge raw subscription → Zenoh put over
TLS with mutual certificates, user/password and the ACL on loopback → ground-station client
subscriber. One process, so the publisher, the bridge and the ground share one GIL (an upper
bound for two machines minus the radio). Each message carries ``time.perf_counter()`` in
``pose.pose.position.x``; the ground records its arrival time and decodes afterwards.
"""
from __future__ import annotations

import os
import random
import tempfile
import threading
import time

import numpy as np


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench(name: str = "bridge", quick: bool = False) -> dict:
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
    rclpy.init(context=ctx, domain_id=random.randint(60, 100))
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
    arrivals: list = []
    ground = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", heartbeat_hz=2.0)
    sub = ground.z.declare_subscriber("mav1/odometry", lambda s: arrivals.append(
        (time.perf_counter(), s.payload.to_bytes())))
    try:
        m = Odometry()
        m.header.frame_id = "world"
        t_end = time.monotonic() + 10
        while not arrivals and time.monotonic() < t_end:     # wait until the route exists
            m.pose.pose.position.x = time.perf_counter()
            pub.publish(m)
            time.sleep(0.05)
        arrivals.clear()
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
    finally:
        stop.set()
        th.join(timeout=2)
        sub.undeclare()
        ground.close()
        bridge.close()
        ex.shutdown()
        bridge.destroy_node()
        pub_node.destroy_node()
        ctx.try_shutdown()
        tmp.cleanup()
    lat, dec, seen, ros_leg, zen_leg = [], [], set(), [], []
    for t_rx, raw in arrivals:
        t0 = time.perf_counter()
        msg = deserialize_message(raw, Odometry)
        dec.append(time.perf_counter() - t0)
        i = int(msg.pose.pose.position.y)
        if i < warmup or i in seen:
            continue
        seen.add(i)
        lat.append(t_rx - msg.pose.pose.position.x)
        tb = seen_bridge.get(raw)
        if tb is not None:
            ros_leg.append(tb - msg.pose.pose.position.x)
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
        "rate_hz": rate_hz,
        "decode_median_us": float(np.median(dec) * 1e6),
        "ros_to_bridge_median_ms": float(np.median(ros_leg) * 1e3) if ros_leg else None,
        "ros_to_bridge_p99_ms": float(np.percentile(ros_leg, 99) * 1e3) if ros_leg else None,
        "bridge_to_ground_median_ms": float(np.median(zen_leg) * 1e3) if zen_leg else None,
        "bridge_to_ground_p99_ms": float(np.percentile(zen_leg, 99) * 1e3) if zen_leg else None,
        "path": "rclpy publish /odometry -> bridge (raw CDR) -> zenoh tls+mTLS+usrpwd+ACL loopback -> ground",
        "quick": quick,
        "loadavg_1m": os.getloadavg()[0],
    }


if __name__ == "__main__":
    import json
    import sys
    print(json.dumps(bench("bridge", quick="--quick" in sys.argv)))
