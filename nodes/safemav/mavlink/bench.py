"""Benchmark of the MAVLink node (``safemav bench mavlink --json``).

Two latencies, measured on loopback UDP with the PX4-like peer in its own process (as PX4 is its
own computer), the node alone on its executor, and the ROS side (subscriber, command publisher) in
its own process as the estimator and the allocation are in the graph; repeated with the ROS side
composed on the node's executor (``composed``: both share one process, one GIL):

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


class _Probe:
    """The graph's side of the benchmark: a subscriber to /imu (receive time of every tagged sample) and a
    100 Hz /motor_commands publisher (stamped with the system clock), after a warm-up."""

    def __init__(self, ctx, warmup_s: float):
        from safemav_interfaces.msg import MotorCommands
        from sensor_msgs.msg import Imu

        import rclpy
        from safemav.common import topics
        from safemav.common.rosnode import QOS_STREAM, stamp_to_s
        self.node = rclpy.create_node("bench_probe", context=ctx)
        self.imu_rx: list[tuple[int, float, float, float]] = []     # tag, t_mono, t_wall, header stamp
        self.t_start = None

        def on_imu(m):
            if self.t_start is None:
                self.t_start = time.monotonic()      # warm-up counts from the first sample
            self.imu_rx.append((int(round(m.linear_acceleration.x * 1000)), time.monotonic(), time.time(),
                                stamp_to_s(m.header.stamp)))
        self.node.create_subscription(Imu, topics.IMU, on_imu, QOS_STREAM)
        pub = self.node.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)

        def publish():
            if self.t_start is None or time.monotonic() - self.t_start < warmup_s:
                return
            m = MotorCommands()
            m.header.stamp = self.node.get_clock().now().to_msg()
            m.thrust_n = [3.0, 3.0, -1.0, 3.0, 3.0, 3.0]
            pub.publish(m)
        self.node.create_timer(0.01, publish)


def _probe_process(domain: int, duration_s: float, warmup_s: float, out_path: str) -> None:
    """``python -m safemav.mavlink.bench --probe DOMAIN SECONDS WARMUP OUT``: the probe in its own process
    (as the estimator and the allocation are in the graph), results as JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = _Probe(ctx, warmup_s)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(probe.node)
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        ex.shutdown(timeout_sec=1.0)
        probe.node.destroy_node()
        ctx.try_shutdown()
    with open(out_path, "w") as f:
        json.dump({"imu_rx": probe.imu_rx, "t_start": probe.t_start}, f)


def _read_json(path: str):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass


def _tmp_json(prefix: str) -> str:
    tmp = tempfile.NamedTemporaryFile(prefix=prefix, suffix=".json", delete=False)
    tmp.close()
    return tmp.name


def _run(duration: float, warmup: float, same_process: bool) -> dict:
    """One measurement: the node alone on its executor (as ``ros2 run``), the peer in its own process, the
    probe in its own process (``same_process`` False: the graph's layout) or composed with the node."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from .node import MavlinkNode

    from safemav.common.domain import free_domain
    port = _free_port()
    domain = free_domain()          # not a domain a flight or another run is on: the node says "disarmed"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = MavlinkNode(overrides={"url": f"udpin:127.0.0.1:{port}", "output_mode": "motors"}, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    probe, probe_proc, probe_out = None, None, None
    if same_process:
        probe = _Probe(ctx, warmup)
        ex.add_node(probe.node)
    else:
        probe_out = _tmp_json("safemav-mavlink-probe-")
        probe_proc = subprocess.Popen([sys.executable, "-m", "safemav.mavlink.bench", "--probe", str(domain),
                                       str(duration + warmup + 6.0), str(warmup), probe_out],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2.0)                        # the probe's process is up and discovered before the stream
    # the peer is its own process (as PX4 is its own computer); results come back in a file
    peer_out = _tmp_json("safemav-mavlink-bench-")
    proc = subprocess.Popen([sys.executable, "-m", "safemav.mavlink.bench", "--peer", str(port),
                             str(duration + warmup + 0.5), peer_out], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + duration + warmup + 30.0
        while time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.01)
        node_published = node.diag.counters.get("imu_published", 0)
        node_rx = node.link.rx
        rate = float(node.imu_rate.rate_hz)
    finally:
        node.close()
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        if probe is not None:
            probe.node.destroy_node()
        ctx.try_shutdown()
        for pr in (proc, probe_proc):
            if pr is not None:
                try:
                    pr.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    pr.kill()
                    pr.wait(5)
    res = _read_json(peer_out)
    if probe is not None:
        imu_rx, t_start = probe.imu_rx, probe.t_start
    else:
        pr = _read_json(probe_out) or {}
        imu_rx, t_start = [tuple(r) for r in pr.get("imu_rx", [])], pr.get("t_start")
    if res is None:
        return {"error": "peer process returned nothing"}
    if t_start is None:
        return {"error": "no IMU sample reached the subscriber"}
    sent = {int(k): v for k, v in res["imu_send_times"].items()}
    t_warm = t_start + warmup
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
    n_sent_window = sum(1 for ts in sent.values() if t_warm <= ts <= t_warm + duration - 0.5)
    n_rx_window = sum(1 for tag, *_ in imu_rx if t_warm <= sent.get(tag, -1.0) <= t_warm + duration - 0.5)
    return {"imu_wire_to_ros": _stats(wire), "imu_stamp_to_subscriber": _stats(internal),
            "imu_received_fraction": (n_rx_window / n_sent_window) if n_sent_window else float("nan"),
            "imu_sent_total": int(res["imu_sent"]), "imu_published_by_node": int(node_published),
            "imu_received_by_subscriber": len(imu_rx), "imu_unmatched": unmatched, "mavlink_rx_total": int(node_rx),
            "imu_rate_hz_fcu_clock": rate, "command_to_wire": _stats(cmd)}


def bench(name: str = "mavlink", quick: bool = False) -> dict:
    duration = 3.0 if quick else 10.0
    warmup = 1.0
    load0 = os.getloadavg()[0]
    graph = _run(duration, warmup, same_process=False)
    composed = _run(duration, warmup, same_process=True)
    if "error" in graph:
        return {"name": name, "median_ms": float("nan"), "p99_ms": float("nan"), "n": 0, "error": graph["error"]}
    imu = graph["imu_wire_to_ros"]
    out = {"name": name, "median_ms": imu["median_ms"], "p99_ms": imu["p99_ms"], "n": imu["n"],
           "quick": quick, "duration_s": duration, **graph,
           "composed": composed,
           "ratio_p99_composed_over_graph": (composed["imu_wire_to_ros"]["p99_ms"] / imu["p99_ms"]
                                             if "imu_wire_to_ros" in composed and imu["p99_ms"] > 0 else None),
           "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
           "setup": "loopback UDP, peer in its own process; the node alone on its executor; the subscriber/"
                    "command publisher in its own process (median_ms/p99_ms, as in the graph) and, under "
                    "'composed', on the node's executor in its process"}
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--peer"]:
        _peer_process(int(argv[1]), float(argv[2]), argv[3])
        return 0
    if argv[:1] == ["--probe"]:
        _probe_process(int(argv[1]), float(argv[2]), float(argv[3]), argv[4])
        return 0
    print(json.dumps(bench("mavlink", quick="--quick" in argv), indent=None if "--json" in argv else 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
