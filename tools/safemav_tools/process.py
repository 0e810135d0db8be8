"""One launcher process: builds its nodes from a spec file, spins them in one executor.

Shutdown order on SIGTERM/SIGINT: stop flag → executor stops spinning → each node's ``close()`` →
executor shutdown → nodes destroyed → rclpy shutdown; exit 0.  (rclpy 7.1.6's
``Executor.shutdown()`` does not wait for running callbacks, hence the stop flag first.)
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import traceback


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    spec = json.loads(open(argv[0]).read())
    if os.environ.get("SAFEMAV_SWITCH_INTERVAL_S"):          # developer aid: the GIL's switch interval
        sys.setswitchinterval(float(os.environ["SAFEMAV_SWITCH_INTERVAL_S"]))
    import rclpy

    from safemav.common import localbus
    from safemav.common import params as P
    from safemav.common.rosnode import make_executor
    from safemav_tools.launch import import_class

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=["safemav"], signal_handler_options=SignalHandlerOptions.NO)  # our handlers, our order
    ex = make_executor(spec.get("executor", "events"))
    bus = None
    if spec.get("local_topics"):
        bus = localbus.LocalBus(spec["local_topics"], log=lambda s: print(f"process {spec['name']}: {s}", flush=True),
                                mode=os.environ.get("SAFEMAV_LOCALBUS", "queue"),
                                drain_budget_s=float(os.environ.get("SAFEMAV_DRAIN_BUDGET_MS", "4")) * 1e-3)
    localbus.install(bus)
    nodes = []
    code = 0
    try:
        for ns in spec["nodes"]:
            cls = import_class(ns["cls"])
            try:
                node = cls(overrides=ns["overrides"]) if getattr(cls, "schema", None) is not None or \
                    _takes_overrides(cls) else cls()
            except P.ParamError as e:
                print(f"safemav: {e}", file=sys.stderr, flush=True)
                return 2
            if node.get_name() != ns["name"]:
                node.get_logger().info(f"running as {node.get_name()} (graph name {ns['name']})")
            nodes.append(node)
            ex.add_node(node)
        if bus is not None:
            problems = bus.check()
            if problems:
                for pr in problems:
                    print(f"safemav: process {spec['name']}: {pr}", file=sys.stderr, flush=True)
                return 2
            bus.attach(lambda: ex.create_task(bus.drain))
            print(f"process {spec['name']}: in-process topics {', '.join(sorted(bus.topics))}", flush=True)
            if nodes:
                _watch_foreign_publishers(bus, nodes[0])
        print(f"process {spec['name']}: {len(nodes)} node(s) up: {', '.join(n.get_name() for n in nodes)} "
              f"({spec.get('executor', 'events')} executor)", flush=True)
        from safemav.common.rosnode import freeze_heap, share_clock, spin_guarded
        share_clock(nodes)
        freeze_heap()
        prof = None
        if os.environ.get("SAFEMAV_CPROFILE_DIR"):          # developer aid: where the process's CPU goes
            import cProfile
            prof = cProfile.Profile()
            prof.enable()
        errors = spin_guarded(ex, stop, nodes[0].get_logger() if nodes else rclpy.logging.get_logger("process"))
        if prof is not None:
            prof.disable()
            prof.dump_stats(os.path.join(os.environ["SAFEMAV_CPROFILE_DIR"], f"{spec['name']}.prof"))
        if errors:
            print(f"process {spec['name']}: {errors} callback error(s) were caught and logged", flush=True)
    except Exception:
        traceback.print_exc()
        code = 1
    finally:
        _call_each(nodes, "close_inputs")  # the inputs that run callbacks on threads of their own first
        _call_each(reversed(nodes), "close")
        ex.shutdown(timeout_sec=2.0)
        for n in reversed(nodes):
            n.destroy_node()
        rclpy.try_shutdown()
    print(f"process {spec['name']}: stopped", flush=True)
    return code


def _call_each(nodes, method: str) -> None:
    """``node.method()`` for each node that has it; an exception is printed and the others still run."""
    for n in nodes:
        fn = getattr(n, method, None)
        if fn:
            try:
                fn()
            except Exception:
                traceback.print_exc()


def _watch_foreign_publishers(bus, node) -> None:
    """Every 5 s: a publisher of a local topic in another process does not reach this process's
    subscribers (safemav.common.localbus) — say so, once per topic, in the log and on /diagnostics; and
    how long the messages handed over from other threads (the MAVLink receive thread's IMU) waited for
    the executor: the process falling behind the vehicle shows there first (issue 18)."""
    from rclpy.clock import Clock, ClockType
    told: set = set()

    def check():
        diag = getattr(node, "diag", None)
        if diag is not None:
            diag.set("localbus_wait_max_ms", round(bus.age_max_s * 1e3, 1))
            diag.set("localbus_late_20ms", bus.late)
        try:
            found = bus.foreign_publishers(node.count_publishers)
        except Exception:  # noqa: BLE001 - a graph query failing is no reason to stop
            return
        for topic, n in found.items():
            if topic not in told:
                told.add(topic)
                msg = (f"{n} publisher(s) of {topic} outside this process: their messages do not reach its "
                       "in-process subscribers (local_topics of the graph file)")
                node.get_logger().warning(msg)
                diag = getattr(node, "diag", None)
                if diag is not None:
                    diag.set(f"foreign_publishers{topic.replace('/', '.')}", n)
    node.create_timer(5.0, check, clock=Clock(clock_type=ClockType.STEADY_TIME))


def _takes_overrides(cls) -> bool:
    import inspect
    try:
        return "overrides" in inspect.signature(cls).parameters
    except (TypeError, ValueError):
        return False


if __name__ == "__main__":
    sys.exit(main())
