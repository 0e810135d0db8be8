"""The simulator node's services.

/sim/start: the scenario runner holds the simulator's clock until every process of the graph is up (a
cold start fills the JIT caches in the node constructors, tens of seconds that must not be mission
time): with ``hold_start`` the clock stays at 0 and nothing is simulated until ``/sim/start`` is called.
/sim/inject_fault: degrade a motor of the plant, now or at a simulated time."""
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


def test_inject_fault_service_degrades_the_plant_motor_at_the_requested_time(ros):
    """/sim/inject_fault (safemav_interfaces/InjectFault): a bad request is refused with its reason and
    changes nothing; a good one degrades that motor of the plant from the requested simulated time."""
    from safemav_interfaces.srv import InjectFault

    from safemav.sim.node import SimNode
    sim = ros.add(SimNode(overrides={"lockstep": False, "bind_port": 0, "mavlink_port": 14997},
                          context=ros.context))
    h = ros.node("sim_inject_test_helper")
    cli = h.create_client(InjectFault, T.SRV_INJECT_FAULT)
    assert ros.spin_until(cli.service_is_ready, 10.0)

    def call(motor, eff, at):
        fut = cli.call_async(InjectFault.Request(motor=motor, efficiency=eff, at_time_s=at))
        assert ros.spin_until(fut.done, 10.0)
        return fut.result()
    for motor, eff in ((7, 0.0), (0, 0.0), (2, 1.5), (2, -0.1)):
        r = call(motor, eff, 0.0)
        assert not r.success and "motor must be 1..6" in r.message, (motor, eff, r.message)
    at = sim.plant.t + 1.0
    r = call(2, 0.25, at)
    assert r.success and "motor 2" in r.message
    ros.spin_for(0.2)
    assert sim.plant.t < at and list(sim.plant.state.efficiency) == [1.0] * 6      # not yet
    assert ros.spin_until(lambda: sim.plant.t > at + 0.05, 15.0)
    assert list(sim.plant.state.efficiency) == [1.0, 0.25, 1.0, 1.0, 1.0, 1.0]
