"""Lockstep holds the simulator's clock for the estimator (issue 18: no dependence on a fast machine).

A real SimNode free-runs at 20x real time (no setpoints stream yet); a deliberately slow estimator stand-in
(30 ms of wall time per pose, a starved process) takes /mocap/pose and echoes each stamp on
/sim/lockstep/pose, as EstimationNode does with ``lockstep_echo``. With the simulator's
``lockstep_pose_echo`` every pose reaches it in step: no pose is lost and each one is at most a tick
(plus the mocap's own 8 ms latency) older than the clock when it is taken. Without it the same
estimator falls behind by hundreds of simulated milliseconds: the check can fail.
"""
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from safemav.common import topics as T
from safemav.common.rosnode import QOS_STREAM


def _stamp(st) -> float:
    return st.sec + 1e-9 * st.nanosec


@pytest.mark.parametrize("echo", [True, False], ids=["echo", "no-echo"])
def test_lockstep_waits_for_a_slow_estimator_to_take_each_pose(ros, echo):
    from safemav.sim.node import SimNode
    h = ros.node("slow_estimator")
    clock = [0.0]
    ages, stamps = [], []
    h.create_subscription(Clock, T.CLOCK, lambda m: clock.__setitem__(0, _stamp(m.clock)), 10)
    echo_pub = h.create_publisher(Header, T.SIM_LOCKSTEP_POSE, QOS_STREAM)

    def on_pose(m: PoseStamped):
        time.sleep(0.03)                                # a starved estimation process
        ages.append(clock[0] - _stamp(m.header.stamp))
        stamps.append(_stamp(m.header.stamp))
        echo_pub.publish(Header(stamp=m.header.stamp))
    h.create_subscription(PoseStamped, T.MOCAP_POSE, on_pose, QOS_STREAM)
    sim = ros.add(SimNode(overrides={"lockstep": True, "realtime": False, "lockstep_pose_echo": echo,
                                     "speed_factor_unarmed": 20.0, "hold_start": True, "bind_port": 0,
                                     "emulator.lockstep_timeout_s": 2.0,
                                     "mavlink_port": 14996}, context=ros.context))
    from std_srvs.srv import Trigger
    cli = h.create_client(Trigger, T.SRV_SIM_START)
    assert ros.spin_until(cli.service_is_ready, 10.0)
    fut = cli.call_async(Trigger.Request())
    assert ros.spin_until(fut.done, 40.0) and fut.result().success
    assert ros.spin_until(lambda: len(ages) >= 60, 60.0), len(ages)
    t_sim = sim.plant.t
    sim.close()
    if echo:
        # in step: every pose, in order, each taken within a tick (10 ms) + the mocap latency (8 ms)
        assert max(ages) < 0.019, max(ages)
        gaps = [round(b - a, 4) for a, b in zip(stamps, stamps[1:])]
        assert max(gaps) < 0.0101, (stamps[:3], gaps)            # mocap at 100 Hz: none missing
        assert t_sim < stamps[-1] + 0.2                  # the clock did not run ahead of the estimator
        assert sim.diag.counters.get("pose_echo_timeouts", 0) == 0
    else:
        assert max(ages) > 0.2, max(ages)               # the free-running clock ran away from it
