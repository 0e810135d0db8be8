"""Acceptance: replaying recorded inputs into the fault monitor reproduces its recorded /motor_health."""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import FcuState, MotorCommands, MotorHealth
from sensor_msgs.msg import Imu

from safemav.common import topics as T
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, s_to_stamp
from safemav.fault.node import FaultNode
from safemav.record.node import RecorderNode
from safemav.record.replay import replay
from safemav.record.series import load_series


class CountingFault(FaultNode):
    """The fault node, counting the inputs it handled (to step a lockstep replay without sleeping)."""

    def __init__(self, **kw):
        self.handled = {T.IMU: 0, T.MOTOR_COMMANDS: 0, T.ODOMETRY: 0}
        super().__init__(**kw)

    def _on_imu(self, m):
        self.handled[T.IMU] += 1
        super()._on_imu(m)

    def _on_cmd(self, m):
        self.handled[T.MOTOR_COMMANDS] += 1
        super()._on_cmd(m)

    def _on_odom(self, m):
        self.handled[T.ODOMETRY] += 1
        super()._on_odom(m)


def _inputs(n_imu=400, seed=1, thrust_factor=1.0, z_m=lambda k: 0.0):
    """Hover-like inputs: IMU at 400 Hz, estimator odometry at the IMU stamps, commands at 100 Hz
    (``thrust_factor`` times the model's hover thrust; the odometry's height ``z_m(k)``)."""
    rng = np.random.default_rng(seed)
    out = []
    hover = 1.871 * 9.81 / 6
    for k in range(n_imu):
        t = 50.0 + k / 400.0
        if k % 4 == 0:
            c = MotorCommands()
            c.header.stamp = s_to_stamp(t - 1e-4)
            c.thrust_n = [float(thrust_factor * hover + 0.05 * rng.standard_normal()) for _ in range(6)]
            out.append((T.MOTOR_COMMANDS, c))
        m = Imu()
        m.header.stamp = s_to_stamp(t)
        g = 0.01 * rng.standard_normal(3)
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, g)
        m.linear_acceleration.z = float(9.81 + 0.1 * rng.standard_normal())
        out.append((T.IMU, m))
        o = Odometry()
        o.header.stamp = m.header.stamp
        o.pose.pose.orientation.w = 1.0
        o.pose.pose.position.z = float(z_m(k))
        o.twist.twist.angular.x, o.twist.twist.angular.y, o.twist.twist.angular.z = map(float, g - 0.002)
        out.append((T.ODOMETRY, o))
    return out


def test_replayed_inputs_reproduce_the_fault_monitor_output(ros, tmp_path):
    path = tmp_path / "fault.mcap"
    inputs = [T.IMU, T.MOTOR_COMMANDS, T.ODOMETRY]
    # in hover from the first sample (no take-off in these inputs): the filter runs from arming
    fault = ros.add(CountingFault(overrides={"ground_hold": False}, context=ros.context))
    # the monitor runs while the flight controller reports armed (latched /fcu/state, recorded too)
    fcu = ros.node("fcu").create_publisher(FcuState, T.FCU_STATE, QOS_LATCHED)
    fcu.publish(FcuState(connected=True, armed=True, mode="OFFBOARD", imu_rate_hz=400.0))
    rec = ros.add(RecorderNode(overrides={"path": str(path), "topics": " ".join(inputs + [T.MOTOR_HEALTH, T.FCU_STATE]),
                                          "discovery_period_s": 0.1}, context=ros.context))
    feeder = ros.node("inputs")
    pubs = {t: feeder.create_publisher(c, t, QOS_STREAM)
            for t, c in ((T.IMU, Imu), (T.MOTOR_COMMANDS, MotorCommands), (T.ODOMETRY, Odometry))}
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= 2 for p in pubs.values())
                          and set(inputs + [T.MOTOR_HEALTH, T.FCU_STATE]) <= set(rec.subs) and fault.armed, 15)
    ros.spin_for(0.3)
    sent = {t: 0 for t in inputs}
    for topic, msg in _inputs():
        sent[topic] += 1
        pubs[topic].publish(msg)
        assert ros.spin_until(lambda: fault.handled[topic] >= sent[topic], 5)
    assert ros.spin_until(lambda: all(rec.counts().get(t, 0) == sent[t] for t in inputs), 10)
    ros.spin_for(0.3)
    ros.executor.remove_node(fault)
    ros.nodes.remove(fault)
    fault.destroy_node()
    rec.close()
    live = load_series(path, [T.MOTOR_HEALTH])[T.MOTOR_HEALTH]
    assert len(live["t"]) > 300  # the live run's outputs, as recorded

    again = ros.add(CountingFault(overrides={"ground_hold": False}, context=ros.context))
    out: list[MotorHealth] = []
    ros.node("probe").create_subscription(MotorHealth, T.MOTOR_HEALTH, out.append, 1000)
    steps = {t: 0 for t in inputs}

    def step(topic, log_ns, data):
        steps[topic] += 1
        assert ros.spin_until(lambda: again.handled[topic] >= steps[topic], 5)
    def step_or_fcu(topic, log_ns, data):
        if topic == T.FCU_STATE:
            assert ros.spin_until(lambda: again.armed, 5)
        else:
            step(topic, log_ns, data)
    res = replay(path, ros.context, topics=inputs + [T.FCU_STATE], lockstep=True, on_message=step_or_fcu,
                 wait_for=inputs + [T.FCU_STATE])
    assert res.published == dict(sent, **{T.FCU_STATE: 1})
    assert ros.spin_until(lambda: len(out) >= len(live["t"]), 10)
    assert len(out) == len(live["t"])
    np.testing.assert_array_equal([list(m.health) for m in out], live["health"])
    np.testing.assert_array_equal([list(m.health_upper) for m in out], live["health_upper"])
    np.testing.assert_array_equal([list(m.thrust_est_n) for m in out], live["thrust_est_n"])
    assert np.all(live["health"] > 0.5)  # a healthy hover: nothing declared failed


def _feeder(ros, name: str, depth: int = 1000):
    """Publishers of the monitor's inputs and /fcu/state, and the /motor_health it gets, once matched."""
    feeder = ros.node(name)
    pubs = {t: feeder.create_publisher(c, t, QOS_STREAM)
            for t, c in ((T.IMU, Imu), (T.MOTOR_COMMANDS, MotorCommands), (T.ODOMETRY, Odometry))}
    fcu = feeder.create_publisher(FcuState, T.FCU_STATE, QOS_LATCHED)
    out: list[MotorHealth] = []
    feeder.create_subscription(MotorHealth, T.MOTOR_HEALTH, out.append, depth)
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                          and fcu.get_subscription_count() >= 1, 15)
    return pubs, fcu, out


def test_the_monitor_runs_only_while_armed(ros):
    """Disarmed motors are stopped whatever f_r says (the allocation keeps computing on the ground): no
    estimation, no declaration then; arming starts it, disarming pauses it. The estimate as it stands is
    still published at the IMU rate (a ground station tells "held" from "gone"; issue 18)."""
    fault = ros.add(CountingFault(overrides={"ground_hold": False}, context=ros.context))   # armed = running
    pubs, fcu, out = _feeder(ros, "inputs")
    msgs = _inputs(n_imu=600)
    sent = {t: 0 for t in pubs}

    def feed(part):
        for topic, msg in part:
            sent[topic] += 1
            pubs[topic].publish(msg)
            assert ros.spin_until(lambda: fault.handled[topic] >= sent[topic], 5)
    fcu.publish(FcuState(connected=True, armed=False, mode="POSCTL", imu_rate_hz=400.0))
    n_imu = lambda part: sum(topic == T.IMU for topic, _ in part)
    feed(msgs[:600])
    assert ros.spin_until(lambda: len(out) >= n_imu(msgs[:600]) - 1, 5)   # disarmed: published at the IMU rate ...
    assert fault.core._t == 0.0 and all(list(m.health) == list(out[0].health) for m in out)   # ... held
    fcu.publish(FcuState(connected=True, armed=True, mode="OFFBOARD", imu_rate_hz=400.0))
    assert ros.spin_until(lambda: fault.armed, 5)
    feed(msgs[600:900])
    assert ros.spin_until(lambda: len(out) > 100, 5) and fault.core._t > 0.2   # armed: estimating
    fcu.publish(FcuState(connected=False, armed=False, mode="", imu_rate_hz=0.0))   # a link glitch ...
    ros.spin_for(0.2)
    assert fault.armed                                 # ... is not a disarm (nor, after it, a new arming)
    feed(msgs[900:1200])
    fcu.publish(FcuState(connected=True, armed=False, mode="OFFBOARD", imu_rate_hz=400.0))
    assert ros.spin_until(lambda: not fault.armed, 5)
    n, t_core, held = len(out), fault.core._t, list(out[-1].health)
    feed(msgs[1200:])
    assert ros.spin_until(lambda: len(out) >= n + n_imu(msgs[1200:]), 5)
    assert fault.core._t == t_core and all(list(m.health) == held for m in out[n:])   # disarmed again: paused


def test_the_monitor_holds_on_the_ground_and_starts_afresh_at_lift_off(ros):
    """Issue 19: on the ground the contact carries the weight, so m a_z is g while the commanded thrust
    ramps past it: a heavy vehicle's take-off (here 30 % over the model's hover thrust, the IMU still at g)
    read as failing motors. The filter is held until the vehicle is airborne_height_m above where it was
    armed and starts afresh there; with ground_hold off the same inputs drive the health down."""
    results = {}
    for hold in (True, False):
        fault = ros.add(CountingFault(overrides={"ground_hold": hold, "max_failures": 0}, context=ros.context))
        pubs, fcu, out = _feeder(ros, f"inputs_{hold}", depth=2000)
        fcu.publish(FcuState(connected=True, armed=True, mode="OFFBOARD", imu_rate_hz=400.0))
        assert ros.spin_until(lambda: fault.armed, 5)
        sent = {t: 0 for t in pubs}
        for topic, msg in _inputs(n_imu=400, thrust_factor=1.3):      # 1 s on the ground, thrust past the weight
            sent[topic] += 1
            pubs[topic].publish(msg)
            assert ros.spin_until(lambda: fault.handled[topic] >= sent[topic], 5)
        assert ros.spin_until(lambda: len(out) >= 390, 5)
        results[hold] = min(min(m.health) for m in out)
        if hold:
            assert not fault.airborne and all(list(m.health) == list(out[0].health) for m in out)   # held
            for topic, msg in _inputs(n_imu=200, seed=2, z_m=lambda k: 0.3):  # lifted off: s first (0.25 s), then it runs
                sent[topic] += 1
                pubs[topic].publish(msg)
                assert ros.spin_until(lambda: fault.handled[topic] >= sent[topic], 5)
            assert fault.airborne and fault.core._t > 0.05     # stepping again, from its reset at lift-off
        ros.executor.remove_node(fault)
        ros.nodes.remove(fault)
        fault.destroy_node()
    assert results[True] > 0.99 and results[False] < 0.9, results
