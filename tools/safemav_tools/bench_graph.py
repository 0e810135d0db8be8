"""``safemav bench graph``: the whole showcase graph against the wall clock (issue 18).

Flies ``safemav sim showcase --realtime`` (simulator + every onboard node, recorder and bridge
included) for ``duration`` s of flight, twice in the same run:

- ``realtime``: the layout of the graph file (link, estimation, control, recorder and bridge composed
  in one process, the 400 Hz chain handed over in-process) with rclpy's EventsExecutor;
- ``baseline``: the layout before issue 18 (``--split``: every process of the graph file, every topic
  over DDS), SingleThreadedExecutor.

For each it reports CPU per process in cores (CPU-seconds per wall-second, sampled from /proc over the
flight, after start-up; the simulator and the launcher separately from the onboard graph), the rate of
every flight topic in the recording, the latency chain from the IMU sample (the emulator's send) to
/imu, /odometry, /control/wrench, /motor_commands and the command back on the wire (medians, p99,
max; ``SAFEMAV_TRACE_DIR`` traces, safemav.common.trace), the mocap pose's way from the simulator to
the estimator (the onboard process's DDS input), NMPC deadline misses and fallbacks and
estimator state changes; then the ratios baseline / realtime. Numbers, not verdicts: the targets are
in the README.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import ROOT

FLIGHT_TOPICS = {"/imu": 400, "/odometry": 400, "/motor_health": 400, "/motor_commands": 100,
                 "/control/wrench": 100, "/mocap/pose": 100, "/nmpc/stats": 100}
# the chain's end is the command on the wire: the MAVLink node's send (on the vehicle the UART is the
# PixRacer's; ~0.6 ms for SET_ACTUATOR_CONTROL_TARGET at 921600 baud). The emulator's receive, one step
# later, also holds the simulator process's wake-up at its lower priority, which a real FCU does not add
CHAIN = ("/imu", "/odometry", "/control/wrench", "/motor_commands", "mavlink/setpoint_sent",
         "emulator/setpoint_received")
ONBOARD = {"onboard", "link", "estimation", "control", "ground", "record"}

VARIANTS = {
    "realtime": [],
    "baseline": ["--split", "--executor", "single"],
}
# on request only (SAFEMAV_BENCH_GRAPH_VARIANTS): the real-time layout with the thesis NMPC (no disturbance
# observer, no delay compensation), to see what the offset-free NMPC costs
EXTRA_VARIANTS = {
    "thesis_nmpc": ["--set", "nmpc.disturbance.enabled=false", "--set", "nmpc.delay_compensation_s=0.0"],
}


def _cpu_s(pid: int) -> float | None:
    try:
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def stats(x) -> dict:
    x = np.asarray(x, float)
    if len(x) == 0:
        return {"n": 0}
    return {"median_ms": round(float(np.median(x)), 3), "p99_ms": round(float(np.percentile(x, 99)), 3),
            "max_ms": round(float(np.max(x)), 3), "n": int(len(x))}


def chain_latency(trace_dir: str) -> dict:
    from safemav.common import trace
    tr = trace.load(trace_dir)
    sent = {trace.quantize_us(k): v for k, v in tr.get("emulator/imu_sent", {}).items()}
    out = {}
    for stage in CHAIN:
        got = {trace.quantize_us(k): v for k, v in tr.get(stage, {}).items()}
        lat = [(got[k] - sent[k]) * 1e-6 for k in got if k in sent]
        out[stage] = stats(lat)
    return out


def pose_latency(trace_dir: str) -> dict:
    """The simulator's mocap publish → the estimator's pose callback: the onboard process's DDS input
    (a starved executor showed here first, issue 18)."""
    from safemav.common import trace
    tr = trace.load(trace_dir)
    pub = {trace.quantize_us(k): v for k, v in tr.get("sim/mocap_published", {}).items()}
    got = {trace.quantize_us(k): v for k, v in tr.get("estimation/pose_received", {}).items()}
    return stats([(got[k] - pub[k]) * 1e-6 for k in got if k in pub])


def command_latency(trace_dir: str) -> dict:
    """/motor_commands published → the setpoint taken by the emulated flight controller (MAVLink:
    SET_ACTUATOR_CONTROL_TARGET off the wire; DDS: /fmu/in/actuator_motors), keyed by the IMU stamp."""
    from safemav.common import trace
    tr = trace.load(trace_dir)
    pub = {trace.quantize_us(k): v for k, v in tr.get("/motor_commands", {}).items()}
    got = {trace.quantize_us(k): v for k, v in tr.get("emulator/setpoint_received", {}).items()}
    return stats([(got[k] - pub[k]) * 1e-6 for k in got if k in pub])


def run_variant(name: str, extra: list[str], duration: float, out: Path, seed: int,
                scenario: str = "showcase") -> dict:
    trace_dir = out / "trace"
    trace_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, SAFEMAV_TRACE_DIR=str(trace_dir))
    cmd = [sys.executable, "-m", "safemav_tools.cli", "sim", scenario, "--realtime", "--seed", str(seed),
           "--duration", str(duration), "--out", str(out / "run")] + extra
    log = open(out / "launcher.log", "w")
    p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    pids_file = out / "run" / "logs" / "pids.json"
    t_start = None
    try:
        while p.poll() is None:
            time.sleep(0.5)
            text = (out / "launcher.log").read_text(errors="replace")
            if t_start is None and "started: every process up" in text and pids_file.exists():
                time.sleep(3.0)                     # arming and take-off are part of the flight; JIT is not
                pids = json.loads(pids_file.read_text())
                pids["launcher"] = p.pid
                t_start = time.monotonic()
                first = {k: _cpu_s(v) for k, v in pids.items()}
                last_t, last = t_start, dict(first)
            elif t_start is not None:
                now = {k: _cpu_s(v) for k, v in pids.items()}
                if all(v is not None for v in now.values()):
                    last_t, last = time.monotonic(), now
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
        log.close()
    res: dict = {"variant": name, "args": extra, "exit_code": p.returncode}
    if t_start is None:
        res["error"] = "the graph never started: " + (out / "launcher.log").read_text(errors="replace")[-800:]
        return res
    wall = last_t - t_start
    cores = {k: round((last[k] - first[k]) / wall, 3) for k in pids if first[k] is not None and last[k] is not None}
    res["cpu_cores"] = cores
    res["cpu_cores_onboard"] = round(sum(v for k, v in cores.items() if k in ONBOARD), 3)
    res["cpu_cores_simulator"] = cores.get("sim")
    res["cpu_cores_launcher"] = cores.get("launcher")
    res["sampled_s"] = round(wall, 1)
    try:
        m = json.loads((out / "run" / "metrics.json").read_text())
        mm = m.get("metrics", {})
        res["completed"] = m.get("completed")
        res["metrics"] = {k: mm.get(k) for k in ("position_rmse_m", "detection_delay_s", "altitude_loss_m",
                                                   "recovered", "landed", "nmpc_deadline_misses", "nmpc_fallbacks",
                                                   "nmpc_solve_median_ms", "nmpc_solve_p99_ms", "nmpc_ticks",
                                                   "real_time_factor", "failure") if k in mm}
    except (OSError, ValueError):
        res["completed"] = False
    res["topic_rates_hz"] = topic_rates(out / "run" / "flight.mcap")
    res["latency_from_imu_sample"] = chain_latency(str(trace_dir))
    res["mocap_pose_latency"] = pose_latency(str(trace_dir))
    res["command_to_flight_controller"] = command_latency(str(trace_dir))
    logs = out / "run" / "logs"
    changes = 0
    for f in logs.glob("*.log"):
        changes += len(re.findall(r"\[estimation\]: estimator \S+ -> ", f.read_text(errors="replace")))
    res["estimator_state_changes"] = changes
    return res


def topic_rates(mcap: Path) -> dict:
    """Messages per second of flight (from the first to the last /imu in the recording)."""
    try:
        from mcap.reader import make_reader
        with open(mcap, "rb") as f:
            s = make_reader(f).get_summary()
    except Exception as e:  # noqa: BLE001 - a missing recording is reported, not fatal
        return {"error": repr(e)}
    counts = {ch.topic: s.statistics.channel_message_counts.get(i, 0) for i, ch in s.channels.items()}
    span = (s.statistics.message_end_time - s.statistics.message_start_time) * 1e-9
    out = {}
    for t, nominal in FLIGHT_TOPICS.items():
        if t in counts and span > 0:
            out[t] = {"hz": round(counts[t] / span, 1), "fraction_of_nominal": round(counts[t] / span / nominal, 4)}
    return out


def bench_px4_dds(duration: float, seed: int, tmp: Path, res: dict) -> dict:
    """``safemav bench px4-dds`` (issue 21): the real-time showcase over the MAVLink link and over PX4's
    uXRCE-DDS topics (the px4_dds node against the emulator's DDS face), one after the other in this
    run: IMU sample → /imu and /motor_commands → the flight controller, medians and p99, and the
    ratios DDS / MAVLink."""
    variants = {}
    for vname, scen in (("mavlink", "showcase"), ("dds", "showcase_dds")):
        print(f"bench px4-dds: flying {scen} for {duration:.0f} s ...", file=sys.stderr, flush=True)
        variants[vname] = run_variant(vname, [], duration, tmp / vname, seed, scenario=scen)
    res["variants"] = variants
    ratios = {}
    for key, pick in (("imu_to_imu_topic", lambda v: (v.get("latency_from_imu_sample") or {}).get("/imu", {})),
                      ("command_to_flight_controller", lambda v: v.get("command_to_flight_controller", {})),
                      ("imu_to_flight_controller",
                       lambda v: (v.get("latency_from_imu_sample") or {}).get("emulator/setpoint_received", {}))):
        a, b = pick(variants["mavlink"]), pick(variants["dds"])
        if a.get("median_ms") and b.get("median_ms"):
            ratios[f"{key}_median_dds_over_mavlink"] = round(b["median_ms"] / a["median_ms"], 2)
            ratios[f"{key}_p99_dds_over_mavlink"] = round(b["p99_ms"] / a["p99_ms"], 2)
    a, b = variants["mavlink"].get("cpu_cores_onboard"), variants["dds"].get("cpu_cores_onboard")
    if a and b:
        ratios["cpu_onboard_dds_over_mavlink"] = round(b / a, 2)
    res["ratios"] = ratios
    return res


def bench(name: str = "graph", quick: bool = False) -> dict:
    duration = float(os.environ.get("SAFEMAV_BENCH_GRAPH_S", "30" if quick else "70"))
    seed = 1
    tmp = Path(tempfile.mkdtemp(prefix="safemav-bench-graph-"))
    res: dict = {"name": name, "duration_s": duration, "cpus": os.cpu_count(),
                 "loadavg_1min_at_start": os.getloadavg()[0], "out": str(tmp)}
    if name == "px4-dds":
        return bench_px4_dds(duration, seed, tmp, res)
    variants = {}
    only = [v for v in os.environ.get("SAFEMAV_BENCH_GRAPH_VARIANTS", "").split(",") if v]
    for vname, extra in {**VARIANTS, **{k: v for k, v in EXTRA_VARIANTS.items() if k in only}}.items():
        if only and vname not in only:
            continue
        print(f"bench graph: flying {vname} for {duration:.0f} s ...", file=sys.stderr, flush=True)
        variants[vname] = run_variant(vname, extra, duration, tmp / vname, seed)
    res["variants"] = variants
    rt, base = variants.get("realtime", {}), variants.get("baseline", {})
    ratios = {}
    if rt.get("cpu_cores_onboard") and base.get("cpu_cores_onboard"):
        ratios["cpu_onboard_baseline_over_realtime"] = round(base["cpu_cores_onboard"] / rt["cpu_cores_onboard"], 2)
    for key, stage in (("imu_to_wire", "mavlink/setpoint_sent"), ("imu_to_flight_controller", "emulator/setpoint_received")):
        a = (rt.get("latency_from_imu_sample") or {}).get(stage, {})
        b = (base.get("latency_from_imu_sample") or {}).get(stage, {})
        if a.get("median_ms") and b.get("median_ms"):
            ratios[f"{key}_median_baseline_over_realtime"] = round(b["median_ms"] / a["median_ms"], 2)
            ratios[f"{key}_p99_baseline_over_realtime"] = round(b["p99_ms"] / a["p99_ms"], 2)
    res["ratios"] = ratios
    return res


if __name__ == "__main__":
    print(json.dumps(bench("px4-dds" if "px4-dds" in sys.argv else "graph", quick="--quick" in sys.argv)))
