"""``safemav bench record``: sustained recording throughput without drops.

The full graph's traffic (:mod:`safemav.record.loadgen`, 31 topics, nominal 3252 msg/s of which
20 camera images/s of 361 kB) is published by another process at increasing rate multiples; the
recorder node runs here (one SingleThreadedExecutor, as under ``ros2 run``).  A step passes when
every published message is in the file (per topic; on /diagnostics the recorder's own messages are
not counted).  Reported: the highest passing rate (msg/s and MB/s), and the per-message cost of the
write path (``median_ms``/``p99_ms``: recorder callback → chunk builder, including chunk
compression when a chunk closes) at that rate.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _loadgen_diagnostics(path: Path) -> int:
    """/diagnostics messages of the load generator in a recording (the recorder records its own too)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from .loadgen import DIAG_HARDWARE_ID
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return sum(all(s.hardware_id == DIAG_HARDWARE_ID for s in d.status)
                   for _, _, _, d in r.iter_decoded_messages(topics=["/diagnostics"], log_time_order=False))


def _step(scale: float, duration_s: float, domain: int, tmp: Path) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from .node import RecorderNode
    from .loadgen import GRAPH
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    path = tmp / f"bench_{scale:g}.mcap"
    rec = RecorderNode(overrides={"path": str(path), "discovery_period_s": 0.2}, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(rec)
    costs: list[float] = []
    write = rec.bag.write

    def timed(*a, **k):
        t = time.perf_counter()
        write(*a, **k)
        costs.append(time.perf_counter() - t)
    rec.bag.write = timed
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    gen = subprocess.Popen([sys.executable, "-m", "safemav.record.loadgen", "--scale", str(scale),
                            "--duration", str(duration_s), "--distinct", "50"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    try:
        while gen.poll() is None and time.monotonic() - t0 < 120:
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        out = gen.communicate(timeout=10)[0].decode()
        pub = json.loads(out.strip().splitlines()[-1])
    finally:
        if gen.poll() is None:
            gen.kill()
        rec.close()  # writes what is still queued: count after it
        counts = rec.counts()
        ex.shutdown(timeout_sec=1.0)
        rec.destroy_node()
        ctx.try_shutdown()
    published = pub["published"]
    recorded = {t: counts.get(t, 0) for t in published}
    size = path.stat().st_size if path.exists() else 0
    if "/diagnostics" in recorded and size:
        recorded["/diagnostics"] = _loadgen_diagnostics(path)
    lost = sum(max(0, n - recorded[t]) for t, n in published.items())  # extra ones do not hide losses
    return {"scale": scale, "published": sum(published.values()), "recorded": sum(recorded.values()),
            "lost": lost, "matched": pub["matched"], "pub_rate_msgs_s": pub["rate_msgs_s"],
            "pub_max_lag_s": pub["max_lag_s"], "file_bytes": size, "elapsed_s": pub["elapsed_s"],
            "costs": costs, "topics": len(GRAPH)}


def bench(name: str = "record", quick: bool = False) -> dict:
    import numpy as np
    scales = [2.0, 6.0] if quick else [2.0, 4.0, 6.0, 8.0, 12.0, 16.0]
    duration = 2.0 if quick else 3.0
    from safemav.common.domain import free_domain
    domain = free_domain()          # not a domain a flight or another run is on
    steps, best = [], None
    with tempfile.TemporaryDirectory(prefix="safemav-bench-record-") as d:
        for s in scales:
            r = _step(s, duration, domain, Path(d))
            costs = np.asarray(r.pop("costs")) * 1e3
            r["write_median_ms"] = float(np.median(costs)) if costs.size else None
            r["write_p99_ms"] = float(np.percentile(costs, 99)) if costs.size else None
            steps.append(r)
            if r["lost"] == 0 and r["matched"]:
                best = (r, costs)
            else:
                break
    if best is None:
        r, costs = steps[0], np.zeros(1)
    else:
        r, costs = best
    mb_s = r["file_bytes"] / max(r["elapsed_s"], 1e-9) / 1e6
    return {"name": name, "median_ms": float(np.median(costs)), "p99_ms": float(np.percentile(costs, 99)),
            "n": int(costs.size), "sustained_msgs_s": r["pub_rate_msgs_s"] if best else 0.0,
            "sustained_scale_of_nominal": r["scale"] if best else 0.0, "file_mb_s": mb_s,
            "compression": "zstd", "first_lossy_scale": steps[-1]["scale"] if steps[-1]["lost"] else None,
            "steps": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in st.items()} for st in steps],
            "quick": quick}


if __name__ == "__main__":
    print(json.dumps(bench("record", quick="--quick" in sys.argv)))
