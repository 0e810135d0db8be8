"""``safemav sim SCENARIO``: run a graph in the simulator, watch it, evaluate it.

A scenario file (``params/scenarios/NAME.yaml``)::

    description: hover for 20 s
    graph: sim_nmpc                 # params/graphs/sim_nmpc.yaml
    params: [missions/hover.yaml]   # extra parameter files (relative to params/)
    set: ["sim.wind.steady_mps=[1,0,0]"]
    duration_s: 20
    end_state: Landed               # optional: stop when the mission reaches this state
    evaluate: hover                 # metrics function in safemav_tools.evaluate

Output: ``OUT/metrics.json`` = ``{"scenario", "seed", "completed", "metrics": {...}}``, plots
(PNG), the MCAP recording, and the process logs in ``OUT/logs/``.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import yaml

from safemav.common import params as P
from safemav.common.domain import free_domain  # noqa: F401  (a run picks a domain nobody is on)
from safemav.common.domain import reserve as reserve_domain

from . import PARAMS, ROOT
from .launch import LaunchError, Launcher, load_graph, resolve, resolve_file


def free_ports(n: int, kind: str = "udp") -> list[int]:
    """n distinct ports on 127.0.0.1 that are free now (the OS picks them; all held until all are chosen)."""
    import socket
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM)
            socks.append(s)
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port(kind: str = "udp") -> int:
    """A port on 127.0.0.1 that is free now (the OS picks it)."""
    return free_ports(1, kind)[0]


def list_scenarios():
    out = []
    for f in sorted((PARAMS / "scenarios").glob("*.yaml")):
        doc = yaml.safe_load(f.read_text()) or {}
        out.append((f.stem, doc.get("description", "")))
    return out


def load_scenario(name: str) -> dict:
    path = resolve_file(Path("scenarios") / f"{name}.yaml") if not name.endswith(".yaml") else resolve_file(name)
    doc = yaml.safe_load(path.read_text()) or {}
    for key in ("graph", "duration_s"):
        if key not in doc:
            raise LaunchError(f"{path}: {key}: missing")
    doc["_name"] = path.stem
    return doc


def run_scenario(args) -> int:
    try:
        sc = load_scenario(args.scenario)
    except LaunchError as e:
        print(f"safemav: {e}", file=sys.stderr)
        known = ", ".join(n for n, _ in list_scenarios())
        print(f"safemav: known scenarios: {known}", file=sys.stderr)
        return 2
    name = sc["_name"]
    link = getattr(args, "link", None)            # safemav fly --link mavlink|dds (None: a simulation)
    real = args.mavlink is not None or link == "dds"
    # a real flight runs until the mission lands or the operator stops it (Ctrl-C), unless --duration
    duration = float(args.duration if args.duration is not None else (float("inf") if real else sc["duration_s"]))
    out = Path(args.out) if args.out else ROOT / "runs" / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
    sets = [x for x in sc.get("set", []) if not (real and x.startswith("sim."))] + list(args.sets)
    graph_name = ("real_dds" if link == "dds" else sc.get("real_graph", "real")) if real else sc["graph"]
    extra_files = list(sc.get("params", [])) + list(args.params)
    try:
        graph = load_graph(graph_name)
        node_names = {n["name"] for p in graph["processes"] for n in p.get("nodes", [])}
        auto = []
        if "sim" in node_names:
            auto += [f"sim.seed={args.seed}", f"sim.lockstep={'false' if args.realtime else 'true'}",
                     f"sim.realtime={'true' if args.realtime else 'false'}", "sim.hold_start=true"]
        if "sim" in node_names and "estimation" in node_names and not args.realtime:
            auto += ["estimation.lockstep_echo=true", "sim.lockstep_pose_echo=true"]   # each pose fused in step
        if "target" in node_names:                 # the ground vehicle / camera simulation follows the run's seed
            auto += [f"target.seed={args.seed}"]
        if "recorder" in node_names and not args.no_record:
            # not /clock: every message's log time is the graph clock already, and a replay makes its own
            # (safemav.record.replay); recorded, it was 100 DDS wake-ups a second in the onboard process
            auto += [f"recorder.path={out / 'flight.mcap'}", "recorder.exclude=/clock"]
        if real and "mavlink" in node_names:
            auto += [f"mavlink.url={args.mavlink}"]
        if not real and "sim" in node_names and "mavlink" in node_names:
            # runs side by side must not share a link; the emulator's own port is chosen too: bound to
            # "any" (0) the OS once gave it the port just picked for the MAVLink node, which then could
            # not bind it for the whole run (never connected, never took off)
            port, emu_port = free_ports(2, "udp")
            auto += [f"sim.mavlink_port={port}", f"mavlink.url=udpin:127.0.0.1:{port}", f"sim.bind_port={emu_port}"]
        if "bridge" in node_names:
            auto += [f"bridge.zenoh.listen=tls/127.0.0.1:{free_port('tcp')}"]
        only = None
        if args.no_record:
            only = node_names - {"recorder"}
        # the scenario's layout (kill scenarios: which processes there are to kill) unless the command line says
        mode = sc.get("layout", "file") if args.mode == "file" else args.mode
        procs = resolve(graph, extra_files, auto + sets, mode=mode, use_sim_time=not real, only=only,
                        executor=getattr(args, "executor", "events"))
    except (LaunchError, P.ParamError) as e:
        print(f"safemav: {e}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)      # only a launch that will run gets a run directory
    # evaluate the fault that is really scheduled (a --set may have moved it to another motor or time)
    for p in procs:
        for n in p.nodes:
            if n.name == "sim" and int(n.overrides.get("fault.motor", 0)) > 0:
                sc["fault"] = {"motor": int(n.overrides["fault.motor"]), "at_s": float(n.overrides["fault.at_s"])}

    # the ground link: where a ground station (safemav gcs, or any Zenoh client with the keys) connects
    bridge = None
    for p in procs:
        for n in p.nodes:
            if n.name == "bridge":
                ep = str(n.overrides.get("zenoh.listen", "tls/127.0.0.1:7447"))
                vid = str(n.overrides.get("vehicle_id", "mav1"))
                bridge = {"endpoint": ep, "vehicle_id": vid,
                          "connect": f"safemav gcs --vehicle {vid} --connect {ep.replace('0.0.0.0', '127.0.0.1')}"}

    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(free_domain())       # a run does not hear other runs (nor they it)
    elif env["ROS_DOMAIN_ID"].strip().isdigit() and not reserve_domain(int(env["ROS_DOMAIN_ID"])):
        print(f"safemav: warning: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} is held by another safemav run, "
              "benchmark or test on this machine: the two will hear each other", file=sys.stderr)
    env.setdefault("SAFEMAV_BRIDGE_KEYS", str(ROOT / ".cache" / "safemav" / "bridge"))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]

    launcher = Launcher(procs, env=env, log_dir=out / "logs")
    from .supervisor import RECORDED_STREAMS, Supervisor
    # the evaluation reads the fast onboard streams from the recording when the recorder keeps them all
    rec = next((n for p in procs for n in p.nodes if n.name == "recorder"), None)
    recording = None
    if rec is not None and not rec.overrides.get("topics"):
        from safemav.record.params import split_list
        excluded = split_list(str(rec.overrides.get("exclude", "")))
        if not any(t in RECORDED_STREAMS or t.startswith("~") for t in excluded):
            recording = Path(str(rec.overrides.get("path", out / "flight.mcap")))
    sup = Supervisor(use_sim_time=not real, domain_id=int(env["ROS_DOMAIN_ID"]), recording=recording)
    if real:
        via = "PX4's uXRCE-DDS topics (/fmu/in, /fmu/out)" if link == "dds" else args.mavlink
        print(f"safemav: flying {name} on the real vehicle via {via} → {out} (Ctrl-C lands nothing: "
              "use the ground station's land/abort; Ctrl-C stops the graph and PX4's failsafe takes over)")
    else:
        print(f"safemav: scenario {name} (seed {args.seed}, {duration:g} s simulated) → {out}")
    for p in procs:
        print(f"  process {p.name:<10} {', '.join(n.name for n in p.nodes)}")
    if bridge is not None:
        print(f"  bridge     Zenoh {bridge['endpoint']} (vehicle {bridge['vehicle_id']}); "
              f"ground station: {bridge['connect']}")
    t_wall0 = t_launch = time.monotonic()
    interrupted = threading.Event()
    import signal
    old_int = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    old_term = signal.signal(signal.SIGTERM, lambda *_: interrupted.set())
    failure = None
    kill, killed = None, None          # a scenario's graph fault (kill:) and the process it killed
    try:
        launcher.start()
        if launcher.priority_problem:
            print(f"safemav: warning: {launcher.priority_problem}", file=sys.stderr)
        held = any(n.name == "sim" and n.overrides.get("hold_start") for p in procs for n in p.nodes)
        if held:
            failure = _start_when_up(launcher, sup, interrupted, args.quiet, float(sc.get("startup_limit_s", 300)))
            if failure:
                raise _Abort()
            t_wall0 = time.monotonic()          # the wall-clock limit counts from the simulator's start
        wall_limit = float(sc.get("wall_limit_s", 60 + 30 * duration)) if not real else float("inf")
        end_state = sc.get("end_state")
        kill = sc.get("kill") if not real else None
        if kill and kill["process"] not in {p.name for p in procs}:
            failure = f"kill: no process {kill['process']!r} in this layout ({', '.join(p.name for p in procs)})"
            raise _Abort()
        last_print = 0.0
        while True:
            sup.spin(0.05)
            if kill and killed is None and sup.sim_time() >= float(kill["at_s"]):
                killed = kill["process"]              # issue 19 item 5: a graph fault in flight
                launcher.kill(killed, getattr(signal, str(kill.get("signal", "SIGKILL"))))
                if not args.quiet:
                    print(f"\nsafemav: killed process {killed} at t = {sup.sim_time():.2f} s "
                          f"({kill.get('signal', 'SIGKILL')})", flush=True)
            dead = [d for d in launcher.dead() if d[0] != killed]
            if dead:
                nm, code = dead[0]
                failure = f"process {nm} exited with code {code}"
                print(f"\nsafemav: {failure}; its log ends with:\n{launcher.log_tail(nm)}", file=sys.stderr)
                break
            if interrupted.is_set():
                failure = "interrupted"
                break
            t = sup.sim_time() if not real else time.monotonic() - t_wall0
            if t >= duration:
                break
            if end_state and not killed and sup.mission_state == end_state \
                    and sup.time_in_state() >= float(sc.get("end_hold_s", 2.0)):
                break
            w = time.monotonic() - t_wall0
            if w > wall_limit:
                failure = f"wall-clock limit {wall_limit:.0f} s reached at t = {t:.1f} s"
                break
            if real:
                sup.t_clock = t                     # progress in wall time: there is no /clock
            tty = sys.stdout.isatty()
            if not args.quiet and w - last_print > (1.0 if tty else 10.0):
                last_print = w                      # a terminal gets one live line, a log a line every 10 s
                sys.stdout.write(("\r" if tty else "") + sup.progress_line(duration, w) + (" " * 4 if tty else "\n"))
                sys.stdout.flush()
    except _Abort:
        pass
    finally:
        codes = launcher.stop()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    wall = time.monotonic() - t_wall0
    if not args.quiet:
        sys.stdout.write(("\r" if sys.stdout.isatty() else "") + sup.progress_line(duration, wall) + "\n")
    bad_exits = {k: v for k, v in codes.items() if v not in (0,) and not (kill and k == killed)}
    completed = failure is None and not bad_exits

    from . import evaluate
    why = sup.load_recording()            # the fast onboard streams, from the recording (Supervisor)
    if why:
        print(f"safemav: {why}: the evaluation lacks the recorded streams ({', '.join(RECORDED_STREAMS)})",
              file=sys.stderr)
    series = sup.series()
    sup.close()
    try:
        metrics = evaluate.evaluate(sc.get("evaluate", "generic"), series, sc, wall_s=wall)
    except Exception as e:  # an evaluation bug must not hide the run's outcome
        metrics = {"evaluation_error": repr(e)}
        completed = False
    metrics["startup_s"] = t_wall0 - t_launch        # launch to the simulator's start (node construction)
    metrics["process_exit_codes"] = codes
    metrics["graph_nice"] = None if launcher.priority_problem else launcher.nice   # None: not applied
    metrics["process_nice"] = dict(launcher.applied_nice)   # what each process really ran at
    metrics["process_autogroup_nice"] = dict(launcher.applied_autogroup_nice)   # {} where the kernel has no autogroups
    metrics["fcu_connected"] = any(row[1] for row in series.get("fcu", []))
    metrics["mission_last_state"] = sup.mission_state
    metrics["mission_last_reason"] = sup.mission_reason
    if failure:
        metrics["failure"] = failure
    elif not metrics.get("took_off", True) and sc.get("flies", True) and not real:
        metrics["failure"] = (f"the vehicle never took off (mission {sup.mission_state or 'silent'}: "
                              f"{sup.mission_reason or 'no mission state received'})")
    try:
        import numpy as np
        np.savez_compressed(out / "series.npz", **{k: v for k, v in series.items() if isinstance(v, np.ndarray)})
    except OSError as e:
        print(f"safemav: could not save series.npz: {e}", file=sys.stderr)
    mcap = out / "flight.mcap"
    doc = {"scenario": name, "seed": args.seed, "completed": completed, "metrics": metrics}
    if bridge is not None:
        doc["bridge"] = bridge
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=_jsonable))
    try:
        plots = evaluate.plot(series, sc, out)
    except Exception as e:
        plots = []
        print(f"safemav: plotting failed: {e!r}", file=sys.stderr)
    evaluate.print_summary(doc, plots, mcap if mcap.exists() else None, out)
    if failure == "interrupted":
        print("safemav: interrupted: everything was shut down; partial results above")
        return 0
    if real:                                # scenario requirements are simulation acceptance criteria
        return 0 if completed else 1
    return 0 if completed and metrics.get("passed", True) else 1


class _Abort(Exception):
    """The run cannot start (the reason is in ``failure``)."""


def _start_when_up(launcher, sup, interrupted, quiet: bool, limit_s: float) -> str | None:
    """Wait until every process has built its nodes, then start the held simulator's clock.

    A cold start (a fresh clone, JIT caches still empty) spends tens of seconds in the node
    constructors; with the clock held, none of it is mission time.  Returns None or why not."""
    t0 = time.monotonic()
    last = -1e9
    tty = sys.stdout.isatty()
    while True:
        sup.spin(0.1)
        dead = launcher.dead()
        if dead:
            nm, code = dead[0]
            print(f"\nsafemav: process {nm} exited with code {code} while starting; its log ends with:\n"
                  f"{launcher.log_tail(nm)}", file=sys.stderr)
            return f"process {nm} exited with code {code} while starting"
        if interrupted.is_set():
            return "interrupted"
        waiting = launcher.not_up()
        w = time.monotonic() - t0
        if not waiting:
            break
        if w > limit_s:
            return f"process(es) {', '.join(waiting)} not up after {limit_s:.0f} s (see their logs)"
        if not quiet and w - last > (1.0 if tty else 10.0):
            last = w
            sys.stdout.write(("\r" if tty else "") + f"starting: waiting for {', '.join(waiting)} ({w:.0f} s; "
                             "the first run after a clone fills the JIT caches)" + (" " * 4 if tty else "\n"))
            sys.stdout.flush()
    why = sup.start_sim(timeout_s=30.0)
    if why:
        return why
    if not quiet:
        sys.stdout.write(("\r" if tty else "") + f"started: every process up after {time.monotonic() - t0:.1f} s"
                         + (" " * 40 if tty else "") + "\n")
    return None


def _jsonable(o):
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)
