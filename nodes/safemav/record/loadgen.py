"""Synthetic full-graph traffic for recorder tests and benchmarks.

Every message is a deterministic function of ``(topic, k)`` (:func:`make_message`), so a reader of
the recording can rebuild what was published and compare it field by field.  Rates are the
nominal rates of :mod:`safemav.common.topics`; ``scale`` multiplies them.

``python -m safemav.record.loadgen --scale 2 --duration 5`` publishes on ``$ROS_DOMAIN_ID`` once
every topic has a subscriber and prints ``{"published": {topic: n}, ...}`` as JSON.
"""
from __future__ import annotations

import math

from safemav.common import topics as T

# topic -> (type name, nominal rate Hz)
GRAPH: dict[str, tuple[str, float]] = {
    T.IMU: ("sensor_msgs/msg/Imu", 400.0),
    T.ODOMETRY: ("nav_msgs/msg/Odometry", 400.0),
    T.MOTOR_HEALTH: ("safemav_interfaces/msg/MotorHealth", 400.0),
    T.MOTOR_COMMANDS: ("safemav_interfaces/msg/MotorCommands", 100.0),
    T.WRENCH_CMD: ("geometry_msgs/msg/WrenchStamped", 100.0),
    T.NMPC_STATS: ("safemav_interfaces/msg/SolverStats", 100.0),
    T.ALLOCATION_STATS: ("safemav_interfaces/msg/SolverStats", 100.0),
    T.MOCAP_POSE: ("geometry_msgs/msg/PoseStamped", 100.0),
    T.GROUND_TRUTH: ("nav_msgs/msg/Odometry", 100.0),
    T.GROUND_TRUTH_MOTORS: ("safemav_interfaces/msg/MotorCommands", 100.0),
    T.REFERENCE: ("trajectory_msgs/msg/MultiDOFJointTrajectory", 100.0),
    T.ATTITUDE_SETPOINT: ("safemav_interfaces/msg/AttitudeThrust", 100.0),
    T.NMPC_PATH: ("nav_msgs/msg/Path", 10.0),
    T.TARGET: ("safemav_interfaces/msg/TargetState", 20.0),
    T.BATTERY: ("sensor_msgs/msg/BatteryState", 10.0),
    T.MISSION_STATE: ("safemav_interfaces/msg/MissionState", 10.0),
    T.FCU_STATE: ("safemav_interfaces/msg/FcuState", 2.0),
}


def _cls(type_name: str):
    import importlib
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _stamp(msg, k: int, rate: float):
    t = 1000.0 + k / rate
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9)) % 1_000_000_000
    msg.header.frame_id = "world"


def make_message(topic: str, k: int):
    """The k-th message of ``topic`` (deterministic; fields vary with k; nested and array fields)."""
    type_name, rate = GRAPH[topic]
    m = _cls(type_name)()
    x = 0.001 * k
    name = type_name.split("/")[-1]
    if hasattr(m, "header"):
        _stamp(m, k, rate)
    if name == "Imu":
        m.header.frame_id = "imu"
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = math.sin(x), math.cos(x), x
        m.linear_acceleration.z = 9.81 + x
        m.orientation.w = 1.0
        m.orientation_covariance[0] = -1.0
    elif name == "Odometry":
        m.child_frame_id = "body"
        p = m.pose.pose
        p.position.x, p.position.y, p.position.z = math.cos(x), math.sin(x), 1.0 + 0.1 * x
        h = 0.5 * x
        p.orientation.z, p.orientation.w = math.sin(h), math.cos(h)
        m.twist.twist.linear.x = -math.sin(x)
        m.pose.covariance[0] = 1e-4 * (k % 7)
    elif name == "MotorHealth":
        m.health = [1.0 - 1e-4 * ((k + i) % 11) for i in range(6)]
        m.health_lower = [v - 0.05 for v in m.health]
        m.health_upper = [v + 0.05 for v in m.health]
        m.failed = [bool((k // 100 + i) % 5 == 0) for i in range(6)]
        m.thrust_est_n = [4.5 + 0.01 * i + x for i in range(6)]
        m.false_alarm_count = k % 3
    elif name == "MotorCommands":
        m.thrust_n = [4.0 + 0.1 * i + x for i in range(6)]
        m.reversed = [i == k % 6 for i in range(6)]
        m.failed = [False] * 6
        m.wrench_cmd = [0.01 * x, -0.01 * x, 0.0, 18.0 + x]
        m.wrench_achieved = list(m.wrench_cmd)
        m.saturated = bool(k % 2)
    elif name == "WrenchStamped":
        m.header.frame_id = "body"
        m.wrench.force.z = 18.0 + x
        m.wrench.torque.x = 0.01 * math.sin(x)
    elif name == "SolverStats":
        m.solver = "nmpc/rti-hpipm" if topic == T.NMPC_STATS else "allocation/pas"
        m.solve_time_ms, m.deadline_ms, m.iterations = 5.0 + (k % 13) * 0.1, 10.0, k % 4 + 1
        m.status = "ok" if k % 50 else "fallback:overrun"
        m.fallback = not (k % 50)
        m.tick, m.deadline_misses, m.fallbacks, m.cost = k, k // 50, k // 50, 1.0 / (k + 1)
    elif name == "PoseStamped":
        m.pose.position.x, m.pose.position.y, m.pose.position.z = math.cos(x), math.sin(x), 1.0
        m.pose.orientation.w = 1.0
    elif name == "MultiDOFJointTrajectory":
        from geometry_msgs.msg import Transform, Twist
        from trajectory_msgs.msg import MultiDOFJointTrajectoryPoint
        m.joint_names = ["base"]
        for j in range(3):
            pt = MultiDOFJointTrajectoryPoint()
            tr = Transform()
            tr.translation.x, tr.translation.y, tr.translation.z = math.cos(x + 0.01 * j), math.sin(x), 1.0
            tr.rotation.w = 1.0
            pt.transforms = [tr]
            pt.velocities = [Twist()]
            pt.accelerations = [Twist()]
            pt.time_from_start.nanosec = 10_000_000 * j
            m.points.append(pt)
    elif name == "AttitudeThrust":
        m.q_wb.w = 1.0
        m.thrust_n = 18.0 + x
        m.use_rates = bool(k % 2)
    elif name == "Path":
        from geometry_msgs.msg import PoseStamped
        for j in range(20):
            ps = PoseStamped()
            ps.header = m.header
            ps.pose.position.x = math.cos(x + 0.1 * j)
            ps.pose.position.z = 1.0
            ps.pose.orientation.w = 1.0
            m.poses.append(ps)
    elif name == "TargetState":
        m.pose.position.x = x
        m.pose.orientation.w = 1.0
        m.dim = 10
        m.covariance = [0.01 * (i == j) for i in range(10) for j in range(10)]
        m.valid = True
        m.tracked_keypoints = k % 5
    elif name == "BatteryState":
        m.voltage = 16.8 - 1e-4 * k
        m.cell_voltage = [4.2, 4.2, 4.2, 4.2]
        m.location = "main"
    elif name == "MissionState":
        m.mission, m.state, m.previous_state = "showcase", ["Idle", "TakeOff", "Waypoint"][k % 3], "Idle"
        m.reason = f"step {k}"
        m.waypoint_index, m.waypoint_count = k % 4, 4
    elif name == "FcuState":
        m.connected, m.armed, m.mode = True, bool(k % 2), "OFFBOARD"
        m.rx_messages = 1000 * k
    return m


def publish_schedule(rates: dict[str, float], duration_s: float) -> list[tuple[float, str, int]]:
    """``[(t, topic, k), …]`` sorted by time: message k of a topic at k / rate, for t < duration."""
    out = []
    for topic, rate in rates.items():
        n = int(math.floor(duration_s * rate - 1e-9)) + 1
        out += [(k / rate, topic, k) for k in range(n)]
    out.sort()
    return out


def run(scale: float = 2.0, duration_s: float = 5.0, topics: list[str] | None = None,
        wait_subscribers_s: float = 20.0, context=None, progress: dict | None = None,
        stop=None, distinct: int = 0) -> dict:
    """Publish the graph's traffic (rates × scale) in real time; returns counts and timing.

    ``progress`` (a dict) is updated in place with the per-topic counts while publishing and gets
    ``"started"`` = True once publishing begins; ``stop()`` ends the run early when it returns True.
    ``distinct`` > 0 cycles through that many different messages per topic (cheap set-up for long
    high-rate runs); 0 makes every message distinct (message k = ``make_message(topic, k)``).
    """
    import time

    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from safemav.common.rosnode import QOS_STREAM
    own = context is None
    if own:
        context = rclpy.Context()
        rclpy.init(context=context)
    node = Node("loadgen", context=context)
    sel = topics or list(GRAPH)
    pubs = {t: node.create_publisher(_cls(GRAPH[t][0]), t, QOS_STREAM) for t in sel}
    rates = {t: GRAPH[t][1] * scale for t in sel}
    # pre-serialise outside the timed loop (publishing raw bytes is what the real nodes' cost is near)
    sched = publish_schedule(rates, duration_s)
    key = (lambda k: k % distinct) if distinct > 0 else (lambda k: k)
    payload = {}
    for _, t, k in sched:
        if (t, key(k)) not in payload:
            payload[(t, key(k))] = serialize_message(make_message(t, key(k)))
    end = time.monotonic() + wait_subscribers_s
    while time.monotonic() < end and not all(p.get_subscription_count() > 0 for p in pubs.values()):
        time.sleep(0.05)
    matched = all(p.get_subscription_count() > 0 for p in pubs.values())
    time.sleep(0.5)  # let reliable endpoints finish matching
    counts = progress if progress is not None else {}
    counts.update({t: 0 for t in sel})
    if progress is not None:
        progress["started"] = True
    lag_max = 0.0
    t0 = time.monotonic()
    for t_rel, topic, k in sched:
        now = time.monotonic() - t0
        if t_rel > now:
            time.sleep(t_rel - now)
        else:
            lag_max = max(lag_max, now - t_rel)
        if stop is not None and stop():
            break
        pubs[topic].publish(payload[(topic, key(k))])
        counts[topic] += 1
    counts = {t: counts[t] for t in sel}
    elapsed = time.monotonic() - t0
    time.sleep(0.2)
    node.destroy_node()
    if own:
        context.try_shutdown()
    return {"published": counts, "total": sum(counts.values()), "elapsed_s": elapsed,
            "rate_msgs_s": sum(counts.values()) / max(elapsed, 1e-9), "max_lag_s": lag_max,
            "matched": matched, "scale": scale, "duration_s": duration_s}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    ap = argparse.ArgumentParser(prog="python -m safemav.record.loadgen")
    ap.add_argument("--scale", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--topics", default="", help="comma separated (default: the whole graph)")
    ap.add_argument("--distinct", type=int, default=0, help="distinct messages per topic (0 = all)")
    a = ap.parse_args(argv)
    res = run(a.scale, a.duration, [t for t in a.topics.split(",") if t] or None, distinct=a.distinct)
    print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
