"""Recorder as a separate process: no loss at twice the graph's nominal rates; SIGKILL + recover."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from safemav.common import topics as T
from safemav.record import loadgen
from safemav.record.bag import recover

from nodetest_support import same_message

REPO = Path(__file__).resolve().parents[2]


def published(topic: str, k: int):
    """What subscribers receive for message k (float32 fields rounded like on the wire)."""
    from rclpy.serialization import deserialize_message, serialize_message
    m = loadgen.make_message(topic, k)
    return deserialize_message(serialize_message(m), type(m))


def _start_recorder(tmp_path: Path, domain: int, extra: list[str] = ()) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "graph.mcap"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "safemav.record.node", "--ros-args", "-p", f"path:={out}",
           "-p", "discovery_period_s:=0.2", *extra]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    return proc, out


def _from_loadgen(topic: str, dec) -> bool:
    """The recorder records its own /diagnostics too: only the load generator's are counted."""
    return topic != T.DIAGNOSTICS or all(s.hardware_id == loadgen.DIAG_HARDWARE_ID for s in dec.status)


def _decoded_by_topic(path: Path) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, dec in r.iter_decoded_messages(topics=list(loadgen.GRAPH), log_time_order=False):
            if _from_loadgen(ch.topic, dec):
                out.setdefault(ch.topic, []).append(dec)
    return out


def _scheduled(scale: float, duration_s: float) -> dict[str, int]:
    """How many messages loadgen.run publishes per topic when it keeps up."""
    n: dict[str, int] = {t: 0 for t in loadgen.GRAPH}
    for _, t, _ in loadgen.publish_schedule({t: r * scale for t, (_, r) in loadgen.GRAPH.items()}, duration_s):
        n[t] += 1
    return n


def test_the_graph_table_covers_every_published_topic():
    """Every topic of topics.py is in loadgen's graph except the ones no node publishes at a rate."""
    names = {getattr(T, a) for a in dir(T) if a.isupper() and isinstance(getattr(T, a), str)
             and getattr(T, a).startswith("/") and not a.startswith("SRV_")}
    assert names - set(loadgen.GRAPH) == {T.ARM_SURFACE}  # latched, published once
    assert set(loadgen.GRAPH) - names == {loadgen.FCU_ATTITUDE}
    img = loadgen.make_message(T.CAMERA_IMAGE, 3)
    assert (img.width, img.height, img.encoding, img.step, len(img.data)) == (752, 480, "mono8", 752, 752 * 480)
    from safemav.tracking.camsim import CameraSimParams
    cam = CameraSimParams().camera  # the camera simulation's image size and rate
    assert (img.width, img.height) == (cam.width, cam.height)
    assert loadgen.GRAPH[T.CAMERA_IMAGE][1] == cam.rate_hz
    assert bytes(img.data) != bytes(loadgen.make_message(T.CAMERA_IMAGE, 4).data)


def test_no_loss_at_twice_the_nominal_rates(ros, tmp_path):
    proc, out = _start_recorder(tmp_path, ros.domain_id)
    try:
        res = loadgen.run(scale=2.0, duration_s=5.0, context=ros.context, wait_subscribers_s=30.0)
        assert res["matched"], "recorder never subscribed to every topic"
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        log = proc.communicate(timeout=30)[0].decode(errors="replace")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, log
    # the load generator published its whole schedule: 2 x 3252 msg/s for 5 s, 200 images of 361 kB
    assert res["published"] == _scheduled(2.0, 5.0)
    assert res["total"] >= 32000
    got = _decoded_by_topic(out)
    recorded = {t: len(got.get(t, [])) for t in res["published"]}
    print(f"2x nominal: published {res['total']} messages in {res['elapsed_s']:.2f} s "
          f"(max publisher lag {res['max_lag_s'] * 1e3:.0f} ms), recorded {sum(recorded.values())}")
    assert recorded == res["published"], log
    # the messages are the ones published, in order (every 4th one decoded field by field here;
    # test_record_node compares every message of every type with two independent readers)
    for topic, msgs in got.items():
        for k in range(len(topic) % 4, len(msgs), 4):
            same_message(published(topic, k), msgs[k], f"{topic}[{k}]")


def test_sigkill_leaves_a_recoverable_file(ros, tmp_path):
    chunk_age = 0.5
    proc, out = _start_recorder(tmp_path, ros.domain_id, ["-p", f"chunk_max_age_s:={chunk_age}"])
    progress: dict = {}
    stop = threading.Event()
    th = threading.Thread(target=loadgen.run, kwargs=dict(scale=1.0, duration_s=8.0, context=ros.context,
                                                          wait_subscribers_s=30.0, progress=progress,
                                                          stop=stop.is_set))
    th.start()
    try:
        end = time.monotonic() + 40
        while not progress.get("started") and time.monotonic() < end:
            time.sleep(0.05)
        assert progress.get("started")
        time.sleep(3.0)
        at_kill = {t: n for t, n in progress.items() if t != "started"}
        proc.kill()  # SIGKILL: no cleanup at all
        proc.wait(timeout=10)
    finally:
        stop.set()
        th.join(timeout=30)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    res = recover(out, tmp_path / "recovered.mcap")
    assert not res.complete and res.messages > 0
    got = _decoded_by_topic(res.output)
    n_pub = sum(at_kill.values())
    recovered = sum(len(v) for v in got.values())
    rate = sum(r for _, r in loadgen.GRAPH.values())
    # only the open chunk (at most chunk_max_age of traffic, plus delivery slack) may be missing
    print(f"SIGKILL: published {n_pub} before the kill, recovered {recovered} ({res.chunks} chunks, "
          f"{res.bytes_total - res.bytes_read} bytes of an unfinished chunk dropped)")
    assert recovered >= n_pub - rate * (chunk_age + 0.5), (recovered, n_pub)
    assert recovered <= n_pub
    for topic, msgs in got.items():  # what was recovered is a gap-free prefix of what was published
        assert len(msgs) <= at_kill[topic]
        for k in (0, len(msgs) // 2, len(msgs) - 1):
            same_message(published(topic, k), msgs[k], f"{topic}[{k}]")
    # and independent readers accept the rebuilt file
    from rosbags.highlevel import AnyReader
    with AnyReader([res.output]) as r:
        assert sum(1 for c, _, raw in r.messages() if c.topic in loadgen.GRAPH
                   and _from_loadgen(c.topic, r.deserialize(raw, c.msgtype) if c.topic == T.DIAGNOSTICS else None)
                   ) == recovered
