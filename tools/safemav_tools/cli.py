"""``safemav``: the launcher and every tool of the project.

    safemav run                      the main job (the showcase mission in the simulator)
    safemav sim SCENARIO [...]       run a scenario, write OUT/metrics.json, plots, recording
    safemav fly [--mavlink URL]      the same graph against a real PixRacer (pre-flight checks)
    safemav fly --link dds           ... over PX4's uXRCE-DDS link (graph real_dds, node px4_dds)
    safemav scenarios                list scenarios
    safemav bench NAME [--json]      benchmarks (print JSON)
    safemav test [pytest args]       the test suite
    safemav record|replay|report|mcap|gcs|identify|analyze|calibrate|campaign ...
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

from . import ROOT

# name → module with bench(name, quick) (the modules live with the code they measure)
BENCHES = {
    "nmpc": "safemav.nmpc.bench", "allocation": "safemav.allocation.bench", "fault": "safemav.fault.bench",
    "estimation": "safemav.estimation.bench", "sim": "safemav.sim.bench", "lmpc": "safemav.mpc.bench",
    "mavlink": "safemav.mavlink.bench", "record": "safemav.record.bench", "bridge": "safemav_bridge.bench",
    "tracker": "safemav.tracking.bench", "nmpc-arm": "safemav.arm.bench",
    "graph": "safemav_tools.bench_graph", "px4-dds": "safemav_tools.bench_graph",
}

# subcommand → "module:function" taking argv (each tool lives with its capability)
TOOLS = {
    "record": "safemav.record.node:main",
    "replay": "safemav.record.replay:main",
    "report": "safemav.record.report:main",
    "mcap": "safemav.record.cli:main",
    "gcs": "safemav_bridge.gcs:main",
    "identify": "safemav.mpc.identify:main",
    "analyze": "safemav_tools.analyze:main",
    "calibrate": "safemav.arm.calibrate:main",
    "campaign": "safemav_tools.campaign:main",
}


def _dispatch(target: str, argv: list[str]) -> int:
    mod, _, fn = target.partition(":")
    try:
        m = importlib.import_module(mod)
    except ModuleNotFoundError as e:
        print(f"safemav: this tool is not available in this checkout ({e.name} is missing)", file=sys.stderr)
        return 2
    return int(getattr(m, fn)(argv) or 0)


def cmd_bench(args) -> int:
    if args.name not in BENCHES:
        print(f"safemav bench: unknown benchmark {args.name!r}; known: {', '.join(sorted(BENCHES))}",
              file=sys.stderr)
        return 2
    try:
        mod = importlib.import_module(BENCHES[args.name])
    except ModuleNotFoundError as e:
        print(f"safemav bench: {args.name} is not available in this checkout ({e.name} missing)", file=sys.stderr)
        return 2
    res = mod.bench(args.name, quick=args.quick)
    if args.json:
        print(json.dumps(res))
    else:
        width = max(len(k) for k in res)
        for k, v in res.items():
            print(f"{k:<{width}}  {v}")
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import list_scenarios
    for name, desc in list_scenarios():
        print(f"{name:<24} {desc}")
    return 0


def cmd_sim(args) -> int:
    from .scenario import run_scenario
    return run_scenario(args)


def cmd_test(args, extra) -> int:
    import subprocess
    cmd = [sys.executable, "-m", "pytest", str(ROOT / "tests"), "-p", "no:cacheprovider"] + extra
    return subprocess.call(cmd, cwd=ROOT)


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--params", action="append", default=[], metavar="FILE",
                   help="extra ROS 2 parameter file (later files win)")
    p.add_argument("--set", action="append", default=[], metavar="node.key=value", dest="sets",
                   help="override one parameter of one node (node '*' = all)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", default=None, help="output directory (default runs/<scenario>-<time>)")
    p.add_argument("--realtime", action="store_true", help="run against the wall clock (no lockstep)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--compose", action="store_const", const="compose", dest="mode",
                   help="all nodes in one process")
    g.add_argument("--isolate", action="store_const", const="isolate", dest="mode",
                   help="one process per node")
    g.add_argument("--split", action="store_const", const="split", dest="mode",
                   help="the graph file's processes without its compose: groups, every topic over DDS "
                        "(the layout before the real-time work; the graph benchmark's baseline)")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of every process: events (EventsExecutor, default) or single "
                        "(SingleThreadedExecutor, the baseline)")
    p.add_argument("--no-record", action="store_true", help="do not record an MCAP file")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--mavlink", default=None, metavar="URL",
                   help="fly the same graph against a real PixRacer at URL (e.g. serial:/dev/ttyACM0:921600)")
    p.set_defaults(mode="file")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="safemav", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("sim", help="run a scenario in the simulator")
    p.add_argument("scenario")
    add_run_args(p)
    p = sub.add_parser("run", help="the main job: the showcase mission (same options as sim)")
    p.add_argument("scenario", nargs="?", default="showcase")
    add_run_args(p)
    p = sub.add_parser("fly", help="fly the onboard graph against a real PixRacer")
    p.add_argument("scenario", nargs="?", default="showcase")
    p.add_argument("--link", choices=("mavlink", "dds"), default="mavlink",
                   help="mavlink (graph real, --mavlink URL) or dds (graph real_dds: PX4's uXRCE-DDS topics "
                        "through the Micro XRCE-DDS Agent on this computer)")
    add_run_args(p)
    p = sub.add_parser("scenarios", help="list scenarios")
    p = sub.add_parser("bench", help="run a benchmark")
    p.add_argument("name")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true")
    sub.add_parser("test", help="run the test suite (extra args go to pytest)")
    for name in TOOLS:
        sub.add_parser(name, help=f"see safemav {name} --help", add_help=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in TOOLS:
        return _dispatch(TOOLS[argv[0]], argv[1:])
    if argv and argv[0] == "test":
        return cmd_test(None, argv[1:])
    args = build_parser().parse_args(argv)
    if args.cmd in ("sim", "run"):
        return cmd_sim(args)
    if args.cmd == "fly":
        if args.link == "dds":                 # graph real_dds (the px4_dds node), see scenario.run_scenario
            if args.mavlink:
                print("safemav fly: --mavlink URL is for --link mavlink", file=sys.stderr)
                return 2
        elif not args.mavlink:
            args.mavlink = "serial:/dev/ttyACM0:921600"
        return cmd_sim(args)
    if args.cmd == "scenarios":
        return cmd_scenarios(args)
    if args.cmd == "bench":
        return cmd_bench(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
