"""Benchmark of the MAVLink node (``safemav bench mavlink --json``).

Two latencies, measured on loopback UDP with the PX4-like peer in its own process (as PX4 is its
own computer) and the node plus a ROS subscriber composed in this process on one executor:

* IMU wire → ROS: the peer sends HIGHRES_IMU at 400 Hz, tagging each sample (xacc = k·1e-3) and
  remembering its CLOCK_MONOTONIC send time; a subscriber to /imu takes its receive time.  Also
  reported: Imu header stamp (graph time of the sample, see imu_stamp) → subscriber.
* command → wire: a publisher sends /motor_commands at 100 Hz stamped with the node clock (system
  time); the peer takes the wall time at which the matching SET_ACTUATOR_CONTROL_TARGET (its
  time_usec is that stamp) arrives.  Keep-alive repeats are not counted.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _peer_process(port: int, duration_s: float, out_path: str) -> None:
    """``python -m safemav.mavlink.bench --peer PORT SECONDS OUT``: run the peer, write results as JSON."""
    from safemav.mavlink.peer import Px4LikePeer
    peer = Px4LikePeer(f"udpout:127.0.0.1:{port}", tag_imu=True).start()
    try:
        time.sleep(duration_s)
    finally:
        peer.close()
    first = {}
    for r in peer.snapshot("actuator_targets"):
        first.setdefault(str(int(r.msg.time_usec)), r.t_wall)
    with open(out_path, "w") as f:
        json.dump({"imu_send_times": {str(k): v for k, v in peer.imu_send_times.items()},
                   "imu_sent": peer.imu_sent, "cmd_first_rx": first}, f)


def _stats(x_ms) -> dict:
    a = np.asarray(x_ms, dtype=float)
    if a.size == 0:
        return {"median_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan"), "n": 0}
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "n": int(a.size)}


def bench(name: str = "mavlink", quick: bool = False) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from safemav_interfaces.msg import MotorCommands
    from sensor_msgs.msg import Imu

    from safemav.common import topics
    from safemav.common.rosnode import QOS_STREAM, stamp_to_s

    from .node import MavlinkNode

    duration = 3.0 if quick else 10.0
    warmup = 1.0
    port = _free_port()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=90 + (port % 10))
    node = MavlinkNode(overrides={"url": f"udpin:127.0.0.1:{port}", "output_mode": "motors"}, context=ctx)
    probe = rclpy.create_node("bench_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(probe)
    imu_rx: list[tuple[int, float, float, float]] = []     # tag, t_mono, t_wall, header stamp

    def on_imu(m):
        if t_start[0] is None:
            t_start[0] = time.monotonic()      # warm-up counts from the first sample
        imu_rx.append((int(round(m.linear_acceleration.x * 1000)), time.monotonic(), time.time(),
                       stamp_to_s(m.header.stamp)))
    probe.create_subscription(Imu, topics.IMU, on_imu, QOS_STREAM)
    pub = probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
    t_start = [None]

    def publish():
        if t_start[0] is None or time.monotonic() - t_start[0] < warmup:
            return
        m = MotorCommands()
        m.header.stamp = probe.get_clock().now().to_msg()
        m.thrust_n = [3.0, 3.0, -1.0, 3.0, 3.0, 3.0]
        pub.publish(m)
    probe.create_timer(0.01, publish)

    # the peer is its own process (as PX4 is its own computer); results come back in a file
    tmp = tempfile.NamedTemporaryFile(prefix="safemav-mavlink-bench-", suffix=".json", delete=False)
    tmp.close()
    proc = subprocess.Popen([sys.executable, "-m", "safemav.mavlink.bench", "--peer", str(port),
                             str(duration + warmup + 0.5), tmp.name], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    res = None
    load0 = os.getloadavg()[0]
    try:
        deadline = time.monotonic() + duration + warmup + 30.0
        while time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.01)
        if proc.poll() is not None:
            try:
                with open(tmp.name) as f:
                    res = json.load(f)
            except (OSError, ValueError):
                res = None
        node_published = node.diag.counters.get("imu_published", 0)
        node_rx = node.link.rx
    finally:
        node.close()
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        probe.destroy_node()
        ctx.try_shutdown()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        try:
            os.unlink(tmp.name)
        except OSError:
            pass
    if res is None:
        return {"name": name, "median_ms": float("nan"), "p99_ms": float("nan"), "n": 0,
                "error": "peer process returned nothing"}

    sent = {int(k): v for k, v in res["imu_send_times"].items()}
    if t_start[0] is None:
        return {"name": name, "median_ms": float("nan"), "p99_ms": float("nan"), "n": 0,
                "error": "no IMU sample reached the subscriber"}
    t_warm = t_start[0] + warmup
    wire, internal = [], []
    unmatched = 0
    for tag, t_mono, t_wall, stamp in imu_rx:
        ts = sent.get(tag)
        if ts is None:
            unmatched += 1
            continue
        if ts < t_warm:
            continue
        wire.append((t_mono - ts) * 1e3)
        internal.append((t_wall - stamp) * 1e3)
    cmd = [(t - int(us) * 1e-6) * 1e3 for us, t in res["cmd_first_rx"].items()]
    n_sent_window = sum(1 for ts in sent.values() if ts >= t_warm)
    imu = _stats(wire)
    out = {"name": name, "median_ms": imu["median_ms"], "p99_ms": imu["p99_ms"], "n": imu["n"],
           "quick": quick, "duration_s": duration,
           "imu_wire_to_ros": imu,
           "imu_stamp_to_subscriber": _stats(internal),
           "imu_received_fraction": (imu["n"] / n_sent_window) if n_sent_window else float("nan"),
           "imu_sent_total": int(res["imu_sent"]), "imu_published_by_node": int(node_published),
           "imu_received_by_subscriber": len(imu_rx), "imu_unmatched": unmatched, "mavlink_rx_total": int(node_rx),
           "imu_rate_hz_fcu_clock": float(node.imu_rate.rate_hz),
           "command_to_wire": _stats(cmd),
           "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
           "setup": "loopback UDP, peer in its own process, node + subscriber on one SingleThreadedExecutor"}
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--peer"]:
        _peer_process(int(argv[1]), float(argv[2]), argv[3])
        return 0
    print(json.dumps(bench("mavlink", quick="--quick" in argv), indent=None if "--json" in argv else 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
