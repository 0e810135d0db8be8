"""Shared pytest fixtures: a real rclpy context on an isolated ROS domain per test."""
from __future__ import annotations

import itertools
import os
import time

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")

_counter = itertools.count()


def next_domain_id() -> int:
    """A ROS domain id no other test, run or benchmark on this machine is using: each test process
    walks its own sequence of ids (xdist workers start apart) and takes the first one no other safemav
    process holds (safemav.common.domain.reserve; a simulated flight started beside the tests is never
    joined by one). Fast DDS domains above 101 collide with ephemeral ports, so ids stay in 1..100.
    """
    from safemav.common.domain import reserved_domain
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    w = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    base = (os.getpid() % 7) * 13 + w * 3
    start = next(_counter)
    return reserved_domain(1 + (base + start + k) % 100 for k in range(100))


class RosHarness:
    """Real rclpy nodes in-process on a private context and domain, spun by one executor."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.domain_id = next_domain_id()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def node(self, name: str, **kw):
        """A plain helper node (publishers/subscribers for the test itself)."""
        from rclpy.node import Node
        n = Node(name, context=self.context, **kw)
        self.add(n)
        return n

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, cond, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return bool(cond())

    def call(self, client, request, timeout: float = 10.0, service_timeout: float = 5.0):
        """Call a service while spinning, so that the test's own timers (a setpoint stream) keep running.

        ``Client.wait_for_service`` blocks without spinning: under load, discovery can take longer than a
        stream's freshness window and the stream would stop while the test waits."""
        assert self.spin_until(client.service_is_ready, service_timeout), f"{client.srv_name} not available"
        fut = client.call_async(request)
        assert self.spin_until(fut.done, timeout), f"{client.srv_name}: no response in {timeout} s"
        return fut.result()

    def shutdown(self) -> None:
        for n in self.nodes:
            close = getattr(n, "close", None)
            if close:
                try:
                    close()
                except Exception as e:  # a failing close must not hide the test result
                    print(f"close() of {n.get_name()} failed: {e!r}")
        self.executor.shutdown(timeout_sec=1.0)
        for n in self.nodes:
            n.destroy_node()
        self.context.try_shutdown()
        from safemav.common.domain import release
        release(self.domain_id)


@pytest.fixture
def ros():
    h = RosHarness()
    try:
        yield h
    finally:
        h.shutdown()
