"""A node compiles (or loads from the numba cache) every kernel of its on-line path in its constructor.

On a fresh clone the caches are empty and a first compilation takes seconds: in a callback it stalls
the whole process — the estimator once went 'lost' for 11 s at start, and the isolation kernel would
compile in the middle of a motor failure.  The scenario runner starts the simulator's clock only once
every process has built its nodes, so compilation in the constructor costs no mission time."""
import json
import subprocess
import sys

PROBE = r"""
import json, sys
import rclpy
from numba.core.registry import CPUDispatcher
from safemav_tools.launch import import_class, load_graph, resolve
graph, names = sys.argv[1], sys.argv[2].split(",")
specs = {n.name: n for p in resolve(load_graph(graph), [], [], mode="isolate", use_sim_time=True) for n in p.nodes}
rclpy.init()
out = {}
for name in names:
    node = import_class(specs[name].cls)(overrides=specs[name].overrides)
    out[name] = sorted(f"{m}.{k}" for m, mod in list(sys.modules.items()) if m.startswith("safemav")
                       for k, v in vars(mod).items()
                       if isinstance(v, CPUDispatcher) and v.__module__ == m and v.signatures)
    node.destroy_node()
print(json.dumps(out))
"""

# the kernels each node calls from Python on its per-message path
ONLINE = {
    "estimation": ["safemav.estimation.kernels.step", "safemav.estimation.kernels.update",
                   "safemav.estimation.kernels.body_output"],
    "fault": ["safemav.fault.ekf.full_step", "safemav.fault.ekf.replay"],
    # the allocation's pattern QPs (its constructor solves them once): a stall in the first wrench
    # callback would lose a real-time flight
    "allocation": ["safemav.allocation.qp.solve_patterns", "safemav.allocation.qp.select_pattern"],
    # the offset-free reference (the thrust vector tilted against the disturbance force), every tick
    "nmpc": ["safemav.nmpc.core._tilt_rows"],
}


def test_estimation_and_fault_kernels_are_compiled_when_the_node_is_built():
    r = subprocess.run([sys.executable, "-c", PROBE, "sim_showcase", ",".join(ONLINE)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    compiled = json.loads(r.stdout.strip().splitlines()[-1])
    for node, kernels in ONLINE.items():
        missing = [k for k in kernels if k not in compiled[node]]
        assert not missing, f"{node}: compiled lazily (in the first callback): {missing}"
