"""The launcher: every scenario's graph validates; bad parameters stop it with one line; --set rules."""
import subprocess
import sys
from pathlib import Path

import pytest

from safemav.common import params as P
from safemav_tools.launch import LaunchError, load_graph, resolve
from safemav_tools.scenario import list_scenarios, load_scenario

ROOT = Path(__file__).resolve().parents[2]
SAFEMAV = [sys.executable, "-m", "safemav_tools.cli"]


@pytest.mark.parametrize("name", [n for n, _ in list_scenarios()])
def test_every_scenario_resolves_with_valid_parameters(name):
    sc = load_scenario(name)
    graph = load_graph(sc["graph"])
    procs = resolve(graph, sc.get("params", []), sc.get("set", []), use_sim_time=True)
    names = [n.name for p in procs for n in p.nodes]
    assert len(names) == len(set(names)) and names
    for p in procs:
        for n in p.nodes:
            assert n.overrides["use_sim_time"] is True


def test_compose_and_isolate_regroup_the_same_nodes():
    graph = load_graph("sim_nmpc")
    base = [n.name for p in resolve(graph) for n in p.nodes]
    comp = resolve(graph, mode="compose")
    iso = resolve(graph, mode="isolate")
    assert len(comp) == 1 and [n.name for n in comp[0].nodes] == base
    assert [p.name for p in iso] == base


def test_set_reaches_only_its_node_and_unknown_nodes_are_refused():
    graph = load_graph("sim_nmpc")
    procs = resolve(graph, [], ["nmpc.horizon_steps=40"])
    nodes = {n.name: n for p in procs for n in p.nodes}
    assert nodes["nmpc"].overrides["horizon_steps"] == 40
    with pytest.raises(P.ParamError) as e:
        resolve(graph, [], ["nmcp.horizon_steps=40"])
    assert "no node named 'nmcp'" in str(e.value)


def test_missing_parameter_file_is_a_launch_error():
    with pytest.raises(LaunchError):
        resolve(load_graph("sim_nmpc"), ["does/not/exist.yaml"])


def test_broken_parameter_file_stops_with_one_line_naming_file_key_value(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("nmpc:\n  ros__parameters:\n    horizon_steps: -5\n")
    r = subprocess.run(SAFEMAV + ["sim", "hover", "--params", str(bad), "--no-record", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert str(bad) in lines[0] and "horizon_steps" in lines[0] and "-5" in lines[0] and ">= 2" in lines[0]
    assert not (tmp_path / "o").exists()               # nothing was started, no empty run directory left


def test_wrong_type_and_unknown_key_are_refused(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mission:\n  ros__parameters:\n    takeoff_altitude_m: high\n")
    r = subprocess.run(SAFEMAV + ["sim", "hover", "--params", str(bad)], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "takeoff_altitude_m = 'high': must be a number" in r.stderr
    bad.write_text("mission:\n  ros__parameters:\n    takeof_altitude_m: 2.0\n")
    r = subprocess.run(SAFEMAV + ["sim", "hover", "--params", str(bad)], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "takeof_altitude_m" in r.stderr and "not a parameter" in r.stderr


def test_unknown_scenario_lists_the_known_ones():
    r = subprocess.run(SAFEMAV + ["sim", "no-such-scenario"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "hover" in r.stderr and "showcase" in r.stderr


def test_bench_unknown_name_is_refused():
    r = subprocess.run(SAFEMAV + ["bench", "warp-drive", "--json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "nmpc" in r.stderr


def test_a_run_does_not_take_a_ros_domain_someone_is_on():
    """A run once shared its random domain with a test and took the test's odometry."""
    import subprocess
    import sys
    from conftest import next_domain_id
    from safemav.common.domain import release
    from safemav_tools.scenario import free_domain
    busy = next_domain_id()
    other = 1 + (busy % 100)
    code = ("import rclpy, sys, time; rclpy.init(domain_id=%d); n = rclpy.create_node('someone_else'); "
            "print('up', flush=True); rclpy.spin_once(n, timeout_sec=60)" % busy)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "up"
        for _ in range(2):
            assert free_domain(candidates=[busy, other]) == other
            release(other)
    finally:
        release(busy)
        proc.kill()
        proc.wait()


def test_the_link_and_the_emulator_get_distinct_ports_that_are_free():
    """The emulator bound to 'any' port was once given the one just picked for the MAVLink node."""
    import socket

    from safemav_tools.scenario import free_ports
    ports = free_ports(2)
    assert len(set(ports)) == 2
    for p in ports:                              # both can be bound right after
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", p))
        s.close()


def test_a_reserved_domain_is_not_taken_by_another_process():
    """Domain reservations (safemav.common.domain): a domain another process holds is skipped by the
    tests' harness and by free_domain, and is free again once that process is gone."""
    import subprocess as sp
    import sys as _sys

    from safemav.common.domain import free_domain, release, reserve, reserved_domain
    holder = sp.Popen([_sys.executable, "-c", "import sys, time\nfrom safemav.common.domain import reserve\n"
                       "assert reserve(77) and reserve(78)\nprint('held', flush=True)\ntime.sleep(60)"],
                      stdout=sp.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert not reserve(77)
        assert reserved_domain([77, 78, 79]) == 79
        release(79)
        assert free_domain(candidates=[77, 78, 80], listen_s=0.3) == 80
        release(80)
    finally:
        holder.kill()
        holder.wait()
    assert reserve(77)
    release(77)


def test_graph_processes_get_the_graph_priority_or_the_launcher_says_why(tmp_path, monkeypatch):
    import os
    import subprocess
    from safemav_tools.launch import GRAPH_NICE, LaunchError, Launcher, ProcessSpec, graph_nice
    assert graph_nice() == GRAPH_NICE or "SAFEMAV_NICE" in os.environ
    monkeypatch.setenv("SAFEMAV_NICE", "-5")
    assert graph_nice() == -5
    monkeypatch.setenv("SAFEMAV_NICE", "fast")
    with pytest.raises(LaunchError, match="SAFEMAV_NICE"):
        graph_nice()
    child = subprocess.Popen(["sleep", "30"])
    try:
        la = Launcher([], log_dir=tmp_path, nice=-3)
        la._prioritise(child.pid, ProcessSpec("onboard", []))
        if la.priority_problem is None:            # allowed here (root or CAP_SYS_NICE): applied
            assert os.getpriority(os.PRIO_PROCESS, child.pid) == -3
        else:                                      # not allowed: said so, left as it was
            assert "CAP_SYS_NICE" in la.priority_problem
            assert os.getpriority(os.PRIO_PROCESS, child.pid) == os.getpriority(os.PRIO_PROCESS, 0)
        la2 = Launcher([], log_dir=tmp_path, nice=os.getpriority(os.PRIO_PROCESS, 0) + 1)   # lowering: always allowed
        la2._prioritise(child.pid, ProcessSpec("onboard", []))
        assert la2.priority_problem is None and os.getpriority(os.PRIO_PROCESS, child.pid) == la2.nice
        la2._prioritise(child.pid, ProcessSpec("sim", [], nice_offset=3))           # below the graph
        assert os.getpriority(os.PRIO_PROCESS, child.pid) == la2.nice + 3 == la2.applied_nice["sim"]
    finally:
        child.kill()
        child.wait()


def test_a_session_leading_child_gets_its_autogroup_nice_and_the_callers_group_is_never_touched(tmp_path):
    """Issue 18: with the kernel's autogrouping each session is a scheduling group and CFS shares the CPU
    between groups by the group's nice, so the graph's nice alone did nothing against a busy process of
    another session. The launcher's children lead sessions of their own: their group gets their nice.
    A child in the caller's session is not touched (it would re-prioritise the caller's whole group)."""
    import os
    import subprocess
    from safemav_tools.launch import Launcher, ProcessSpec, autogroup_nice, set_autogroup_nice
    own = autogroup_nice(os.getpid())
    leader = subprocess.Popen(["sleep", "30"], start_new_session=True)
    member = subprocess.Popen(["sleep", "30"])
    try:
        assert not set_autogroup_nice(member.pid, 7)                      # the caller's group: refused
        assert autogroup_nice(os.getpid()) == own
        # `own` is None also where autogroups are on but the caller sits in the kernel's default group
        # (a process tree that never called setsid, as in a CI container): /proc/<pid>/autogroup is then
        # empty. The session leader's group is what decides whether there are autogroups here.
        if autogroup_nice(leader.pid) is None:                            # no autogroups on this kernel
            assert not set_autogroup_nice(leader.pid, 3)
            return
        assert set_autogroup_nice(leader.pid, 5) and autogroup_nice(leader.pid) == 5   # raising the nice: always allowed
        la = Launcher([], log_dir=tmp_path, nice=-3)
        la._prioritise(leader.pid, ProcessSpec("onboard", []))
        if la.priority_problem is None:                                   # CAP_SYS_NICE here
            assert autogroup_nice(leader.pid) == -3 == la.applied_autogroup_nice["onboard"]
        la._prioritise(leader.pid, ProcessSpec("sim", [], nice_offset=10))
        assert autogroup_nice(leader.pid) == 7 == la.applied_autogroup_nice["sim"]
        la._prioritise(member.pid, ProcessSpec("other", []))
        assert "other" not in la.applied_autogroup_nice and autogroup_nice(os.getpid()) == own
    finally:
        for c in (leader, member):
            c.kill()
            c.wait()


def test_the_simulator_runs_below_the_flight_graph_in_every_layout():
    """Issue 18: the simulator stands in for what takes no onboard CPU on the vehicle (plant, PX4): its
    process runs nice_offset steps below the graph's, composed or not; a bad offset is refused."""
    graph = load_graph("sim_showcase")
    for mode in ("file", "split", "isolate"):
        off = {p.name: p.nice_offset for p in resolve(graph, mode=mode)}
        assert off["sim"] == 10 and all(v == 0 for k, v in off.items() if k != "sim"), (mode, off)
    bad = dict(graph, processes=[dict(graph["processes"][0], nice_offset=-2)] + graph["processes"][1:])
    with pytest.raises(LaunchError, match="nice_offset"):
        resolve(bad)
