"""Graph launcher: which nodes run, with which parameters, in which processes — all data.

A *graph* file (``params/graphs/NAME.yaml``) lists processes and their nodes::

    description: onboard graph + simulator
    params: [vehicles/hex_bidir.yaml]          # files every node reads (relative to params/)
    processes:
      - name: sim
        nodes:
          - {name: sim, class: safemav.sim.node:SimNode, params: [sim/default.yaml]}
      - name: onboard
        nodes:
          - {name: estimation, class: safemav.estimation.node:EstimationNode}

Every node's parameters are validated here, before anything starts, so a bad file stops the launch
with one line naming the file, the key, the value and what is allowed.  ``compose`` puts every node
in one process (one executor); ``isolate`` gives every node its own process; the default follows the
file.  Each process is ``python -m safemav_tools.process SPEC.json``.  Shutdown: SIGTERM to the
processes in reverse order, wait, then SIGKILL what is left; nothing stays behind.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from safemav.common import params as P

from . import PARAMS


class LaunchError(RuntimeError):
    pass


@dataclasses.dataclass
class NodeSpec:
    name: str
    cls: str
    overrides: dict
    files: list


@dataclasses.dataclass
class ProcessSpec:
    name: str
    nodes: list
    use_sim_time: bool = False
    executor: str = "events"
    local_topics: list = dataclasses.field(default_factory=list)
    nice_offset: int = 0          # runs this many nice steps below the graph (the graph file's process key)


LAYOUTS = ("file", "compose", "isolate", "split")


def resolve_file(name: str | Path) -> Path:
    p = Path(name)
    for cand in (p, PARAMS / p, PARAMS / f"{p}.yaml"):
        if cand.is_file():
            return cand.resolve()
    raise LaunchError(f"{name}: no such parameter file (looked in {PARAMS})")


def import_class(path: str):
    mod, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise LaunchError(f"cannot import node class {path}: {e}") from None


def load_graph(name: str) -> dict:
    path = resolve_file(Path("graphs") / f"{name}.yaml") if not str(name).endswith(".yaml") else resolve_file(name)
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc.get("processes"), list) or not doc["processes"]:
        raise LaunchError(f"{path}: processes: must be a non-empty list")
    doc["_path"] = str(path)
    return doc


def resolve(graph: dict, extra_files=(), sets=(), mode: str = "file", use_sim_time: bool = False,
            only: set | None = None, executor: str = "events") -> list[ProcessSpec]:
    """Validate every node's parameters and return the processes to start.

    ``mode``: ``file`` = the graph file's layout: its ``compose:`` groups (``{onboard: [link,
    estimation, control]}``) merged into one process each, whose ``local_topics`` are delivered
    in-process (safemav.common.localbus); ``split`` = one process per ``processes:`` entry and
    every topic over DDS (the layout before issue 18, the real-time benchmark's baseline);
    ``compose`` = every node in one process; ``isolate`` = a process per node."""
    if mode not in LAYOUTS:
        raise LaunchError(f"layout {mode!r}: must be one of {', '.join(LAYOUTS)}")
    sets = link_sets(graph.get("links") or {}, sets)
    common = [resolve_file(f) for f in graph.get("params", [])]
    extra = [resolve_file(f) for f in extra_files]
    procs: list[ProcessSpec] = []
    for proc in graph["processes"]:
        nodes = []
        for n in proc.get("nodes", []):
            if only is not None and n["name"] not in only:
                continue
            files = common + [resolve_file(f) for f in n.get("params", [])] + extra
            cls = import_class(n["class"])
            schema = getattr(cls, "schema", None)
            flat = P.collect(files, n["name"], sets)
            if schema is not None:
                obj = P.build(schema, flat)           # raises ParamError (one line)
                overrides = P.to_flat(obj)
            else:
                overrides = {k: v for k, (v, _) in flat.items()}
            overrides["use_sim_time"] = bool(use_sim_time and n.get("sim_time", True))
            nodes.append(NodeSpec(n["name"], n["class"], overrides, [str(f) for f in files]))
        off = proc.get("nice_offset", 0)
        if not isinstance(off, int) or isinstance(off, bool) or not 0 <= off <= 39:
            raise LaunchError(f"{graph.get('_path', 'graph')}: process {proc['name']}: nice_offset: {off!r} must "
                              "be an integer 0..39 (nice steps below the graph's processes)")
        if nodes:
            procs.append(ProcessSpec(proc["name"], nodes, use_sim_time, nice_offset=off))
    for expr in sets:
        node, _, _ = P.parse_set(expr)
        if node != "*" and not any(ns.name == node for p in procs for ns in p.nodes):
            raise P.ParamError("--set", expr, None,
                               f"no node named {node!r} in this graph (nodes: "
                               f"{', '.join(ns.name for p in procs for ns in p.nodes)})")
    local = list(graph.get("local_topics") or [])
    if mode == "file":
        procs = compose_groups(procs, graph.get("compose") or {}, local, use_sim_time)
    elif mode == "compose":
        procs = [ProcessSpec("composed", [n for p in procs for n in p.nodes], use_sim_time, local_topics=local)]
    elif mode == "isolate":
        procs = [ProcessSpec(n.name, [n], use_sim_time, nice_offset=p.nice_offset) for p in procs for n in p.nodes]
    for p in procs:
        p.executor = executor
    return procs


def compose_groups(procs: list[ProcessSpec], groups: dict, local: list, use_sim_time: bool) -> list[ProcessSpec]:
    """Merge the processes named by each ``compose:`` group into one (at the first member's place)."""
    by_name = {p.name: p for p in procs}
    member = {}
    for g, names in groups.items():
        if not isinstance(names, list) or not names:
            raise LaunchError(f"compose: {g}: must be a non-empty list of process names")
        for n in names:
            if n in member:
                raise LaunchError(f"compose: process {n} is in two groups ({member[n]}, {g})")
            member[n] = g
    out, done = [], set()
    for p in procs:
        g = member.get(p.name)
        if g is None:
            out.append(p)
        elif g not in done:
            done.add(g)
            nodes = [n for name in groups[g] if name in by_name for n in by_name[name].nodes]
            out.append(ProcessSpec(g, nodes, use_sim_time, local_topics=local,
                                   nice_offset=min(by_name[n].nice_offset for n in groups[g] if n in by_name)))
    return out


def link_sets(links: dict, sets) -> list:
    """A graph's ``links: {node.key: [other.key, ...]}``: a ``--set`` of the left key sets the right keys
    to the same value too (one quantity that several nodes must agree on, e.g. the ground vehicle's
    speed for the camera simulation and the simulator's platform contact)."""
    out = list(sets)
    for expr in sets:
        lhs, eq, rhs = expr.partition("=")
        for dst in (links.get(lhs.strip()) or []) if eq else []:
            out.append(f"{dst}={rhs}")
    return out


# Scheduling priority (nice value) of the graph's processes. The onboard computer runs other work
# beside the flight software (the mocap bridge, logging, a researcher's scripts); the flight graph must
# not share the CPU with it as an equal, as PX4 and ROS 2's real-time guidance run their control loops
# above the rest. Measured here (issue 18; hover --realtime beside one busy process at nice 19): at
# nice 0 the onboard process took its DDS inputs (mocap, ground truth) up to 0.8 s late (p99 0.54 s),
# hover RMSE 0.15 m and, in the short square, a false motor declaration and a crash; at -10, p99 12 ms
# and 0.003 m, as on an idle machine. Raising the priority needs CAP_SYS_NICE (root, or
# `setcap cap_sys_nice+ep` on the venv's python, or a limits.conf `nice` entry for the user); without
# it the graph runs at the launcher's priority and the launcher says so. SAFEMAV_NICE overrides
# (e.g. 0: no change).
# A process with ``nice_offset: N`` in the graph file runs N steps lower: the simulator (10). On the
# vehicle the plant and PX4 do not run on the onboard computer; here the simulator's process (plant at
# 1 kHz, the PX4 emulator, the mocap) took the CPU from the onboard process as an equal, and the onboard
# executor fell 50-100 ms behind the vehicle in the manoeuvres of realtime_square: a false motor
# declaration in 3 of 6 runs, 5 of 5 seeds 1 and 5 (issue 18).
# Session 12 found that these nice values had not reached the scheduler across processes: every child
# leads its own session, and with the kernel's autogrouping each session is a scheduling group, shared
# out by the group's nice value, not the process's. The figures above are therefore what the host's
# phases gave, not the priority. The launcher now also sets each child's autogroup nice
# (``set_autogroup_nice``); the README's real-time section has the A/B.
GRAPH_NICE = -10


def graph_nice() -> int:
    v = os.environ.get("SAFEMAV_NICE", "").strip()
    try:
        return int(v) if v else GRAPH_NICE
    except ValueError:
        raise LaunchError(f"SAFEMAV_NICE={v!r}: must be an integer nice value (-20..19)") from None


def autogroup_nice(pid: int) -> int | None:
    """The nice value of ``pid``'s autogroup; None where the kernel has no autogroups (or they are off), and
    also for a process in the kernel's default group (one whose ancestors never called setsid, e.g. in a
    container started without a session): its ``/proc/<pid>/autogroup`` is empty."""
    try:
        with open(f"/proc/{pid}/autogroup") as f:
            text = f.read()                      # "/autogroup-870 nice 0"
        with open("/proc/sys/kernel/sched_autogroup_enabled") as f:
            if f.read().strip() == "0":
                return None
    except OSError:
        return None
    m = re.search(r"nice\s+(-?\d+)", text)
    return int(m.group(1)) if m else None


def set_autogroup_nice(pid: int, nice: int) -> bool:
    """Give ``pid``'s autogroup the nice value ``nice``; False where there is none or it is refused.

    Why: every child of the launcher leads a session of its own (``start_new_session``, so that a stop
    takes its whole process group), and with the kernel's autogrouping (``CONFIG_SCHED_AUTOGROUP``, on
    in Ubuntu's and Debian's kernels) each new session is a scheduling group of its own. CFS first
    shares the CPU between the groups by the *group's* nice value and only then between the processes
    of a group by theirs (sched(7), "The autogroup feature"). A process's own nice value therefore did
    nothing against a busy process of another session: the graph at nice -10 and a CPU-bound process at
    nice 19 in the shell's session shared the cores as equals (issue 18; measured, ``launch.py``'s
    GRAPH_NICE comment). Each child is alone in its autogroup, so the group's nice is its nice. A process
    that is not a session leader shares its caller's group and is left alone."""
    if os.environ.get("SAFEMAV_AUTOGROUP", "").strip() == "0":   # developer aid: A/B without it
        return False
    try:
        alone = os.getsid(pid) == pid            # a session leader: the autogroup is its own
    except OSError:
        return False
    if not alone or autogroup_nice(pid) is None:  # never touch the caller's own group
        return False
    try:
        with open(f"/proc/{pid}/autogroup", "w") as f:
            f.write(f"{int(nice)}\n")
    except OSError:
        return False
    return autogroup_nice(pid) == int(nice)


class Launcher:
    """Starts process specs as children, watches them, stops them in order."""

    def __init__(self, procs: list[ProcessSpec], env: dict | None = None, log_dir: Path | None = None,
                 nice: int | None = None):
        self.procs = procs
        self.nice = graph_nice() if nice is None else int(nice)
        self.priority_problem: str | None = None     # why the processes could not get ``nice``
        self.applied_nice: dict[str, int] = {}        # process name -> the nice value it got
        self.applied_autogroup_nice: dict[str, int] = {}   # process name -> its autogroup's nice (set_autogroup_nice)
        self.env = dict(os.environ if env is None else env)
        self.children: list[tuple[ProcessSpec, subprocess.Popen]] = []
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="safemav-logs-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._tmp = tempfile.TemporaryDirectory(prefix="safemav-spec-")
        self._up: set[str] = set()

    def nice_of(self, spec: ProcessSpec) -> int:
        """The nice value a process runs at: the graph's, ``nice_offset`` steps lower for a process that
        must yield to the flight graph (the simulator, see GRAPH_NICE)."""
        return min(19, self.nice + int(spec.nice_offset))

    def _prioritise(self, pid: int, spec: ProcessSpec) -> None:
        """Give a just-started child its nice value (before it starts its threads: they inherit it)."""
        nice = self.nice_of(spec)
        try:
            if os.getpriority(os.PRIO_PROCESS, pid) != nice:
                os.setpriority(os.PRIO_PROCESS, pid, nice)
        except PermissionError:
            if self.priority_problem is None:
                self.priority_problem = (f"could not raise the graph's scheduling priority to nice {self.nice} "
                                         "(needs CAP_SYS_NICE): a busy process beside it can starve it")
        except ProcessLookupError:       # it died at once: the launcher's watch reports it
            return
        if set_autogroup_nice(pid, nice):
            self.applied_autogroup_nice[spec.name] = nice
        try:
            self.applied_nice[spec.name] = os.getpriority(os.PRIO_PROCESS, pid)
        except OSError:
            pass

    def start(self) -> None:
        for spec in self.procs:
            path = Path(self._tmp.name) / f"{spec.name}.json"
            path.write_text(json.dumps(dataclasses.asdict(spec)))
            log = open(self.log_dir / f"{spec.name}.log", "wb")
            child = subprocess.Popen([sys.executable, "-m", "safemav_tools.process", str(path)],
                                     env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
            log.close()
            self.children.append((spec, child))
            self._prioritise(child.pid, spec)
        if self.priority_problem:        # the graph stayed at the launcher's nice: keep the others below it
            base = os.getpriority(os.PRIO_PROCESS, 0)
            for spec, child in self.children:
                if spec.nice_offset > 0:  # lowering needs no privilege
                    try:
                        os.setpriority(os.PRIO_PROCESS, child.pid, min(19, base + spec.nice_offset))
                        if set_autogroup_nice(child.pid, min(19, base + spec.nice_offset)):
                            self.applied_autogroup_nice[spec.name] = min(19, base + spec.nice_offset)
                        self.applied_nice[spec.name] = os.getpriority(os.PRIO_PROCESS, child.pid)
                    except OSError:
                        pass
        # which processes belong to this run (a user, or a test, can check that none is left)
        (self.log_dir / "pids.json").write_text(json.dumps({s.name: c.pid for s, c in self.children}))

    def not_up(self) -> list[str]:
        """Processes that have not yet built all their nodes (their log has no "node(s) up" line yet).
        A cold start fills the JIT caches in the node constructors: this can take a minute."""
        waiting = []
        for spec, _ in self.children:
            if spec.name in self._up:
                continue
            try:
                text = (self.log_dir / f"{spec.name}.log").read_text(errors="replace")
            except OSError:
                text = ""
            if f"process {spec.name}: " in text and " node(s) up: " in text:
                self._up.add(spec.name)
            else:
                waiting.append(spec.name)
        return waiting

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Send ``sig`` to process ``name`` alone (not its group: a graph fault, not a shutdown); its pid."""
        for spec, child in self.children:
            if spec.name == name:
                os.kill(child.pid, sig)
                return child.pid
        raise LaunchError(f"no process {name!r}")

    def dead(self) -> list[tuple[str, int]]:
        return [(s.name, c.returncode) for s, c in self.children if c.poll() is not None]

    def log_tail(self, name: str, lines: int = 15) -> str:
        p = self.log_dir / f"{name}.log"
        try:
            return "\n".join(p.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """SIGTERM in reverse start order, wait, SIGKILL leftovers. Returns exit codes."""
        codes = {}
        for spec, child in reversed(self.children):
            if child.poll() is None:
                try:
                    os.killpg(child.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + timeout_s
        for spec, child in reversed(self.children):
            try:
                child.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(child.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                child.wait()
                codes[spec.name] = -9
                continue
            codes[spec.name] = child.returncode
        # any grandchild left in a process group goes too
        for _, child in self.children:
            try:
                os.killpg(child.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._tmp.cleanup()
        return codes
