"""The scenario runner holds the simulator's clock until every process of the graph is up (a cold start
fills the JIT caches in the node constructors, tens of seconds that must not be mission time): with
``hold_start`` the clock stays at 0 and nothing is simulated until ``/sim/start`` is called."""
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from safemav.common import topics as T


def test_held_simulator_keeps_its_clock_at_zero_until_started(ros):
    from safemav.sim.node import SimNode
    sim = ros.add(SimNode(overrides={"hold_start": True, "lockstep": False, "bind_port": 0, "mavlink_port": 14998},
                          context=ros.context))
    h = ros.node("sim_hold_test_helper")
    clock = []
    h.create_subscription(Clock, T.CLOCK, lambda m: clock.append(m.clock.sec + 1e-9 * m.clock.nanosec), 10)
    cli = h.create_client(Trigger, T.SRV_SIM_START)
    assert ros.spin_until(cli.service_is_ready, 10.0)
    ros.spin_for(1.5)                                  # a free-running simulator would be ~1.5 s in by now
    assert max(clock, default=0.0) == 0.0 and sim.plant.t == 0.0 and not sim.emu.running

    fut = cli.call_async(Trigger.Request())
    assert ros.spin_until(fut.done, 10.0) and fut.result().success
    assert ros.spin_until(lambda: max(clock, default=0.0) > 0.5, 10.0)
    assert sim.emu.running
    fut = cli.call_async(Trigger.Request())            # a second start is harmless and says so
    assert ros.spin_until(fut.done, 10.0) and fut.result().success and "already" in fut.result().message
