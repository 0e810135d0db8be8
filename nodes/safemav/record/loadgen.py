"""Synthetic full-graph traffic for recorder tests and benchmarks.

Every message is a deterministic function of ``(topic, k)`` (:func:`make_message`), so a reader of
the recording can rebuild what was published and compare it field by field.  Rates are the
nominal rates of :mod:`safemav.common.topics` (/battery and /mission/state at 10 Hz instead of their
real 2 Hz: conservative); ``scale`` multiplies them.  31 topics, 3252 msg/s at scale 1, of which
20 camera images/s of 361 kB (7.2 MB/s).

``python -m safemav.record.loadgen --scale 2 --duration 5`` publishes on ``$ROS_DOMAIN_ID`` once
every topic has a subscriber and prints ``{"published": {topic: n}, ...}`` as JSON.
"""
from __future__ import annotations

import math

from safemav.common import topics as T

FCU_ATTITUDE = "/fcu/attitude"  # safemav.mavlink.node.FCU_ATTITUDE (not in topics.py)

# topic -> (type name, nominal rate Hz).  Every topic a node of the full graph publishes (simulator,
# estimator, NMPC or linear MPC, allocation, fault EKF, mission, arm, camera simulation + tracker,
# MAVLink node), all at once: the real graphs never run NMPC + arm + camera together, so this is
# the conservative superset.  Only /arm/surface (latched, published once) is left out.
GRAPH: dict[str, tuple[str, float]] = {
    T.CLOCK: ("rosgraph_msgs/msg/Clock", 100.0),                    # sim: one per 10 ms tick
    T.IMU: ("sensor_msgs/msg/Imu", 400.0),
    T.ODOMETRY: ("nav_msgs/msg/Odometry", 400.0),
    T.MOTOR_HEALTH: ("safemav_interfaces/msg/MotorHealth", 400.0),
    T.MOTOR_COMMANDS: ("safemav_interfaces/msg/MotorCommands", 100.0),
    T.WRENCH_CMD: ("geometry_msgs/msg/WrenchStamped", 100.0),
    T.NMPC_STATS: ("safemav_interfaces/msg/SolverStats", 100.0),
    T.MPC_STATS: ("safemav_interfaces/msg/SolverStats", 20.0),
    T.ALLOCATION_STATS: ("safemav_interfaces/msg/SolverStats", 100.0),
    T.MOCAP_POSE: ("geometry_msgs/msg/PoseStamped", 100.0),
    T.GROUND_TRUTH: ("nav_msgs/msg/Odometry", 100.0),
    T.GROUND_TRUTH_MOTORS: ("safemav_interfaces/msg/MotorCommands", 100.0),
    T.REFERENCE: ("trajectory_msgs/msg/MultiDOFJointTrajectory", 100.0),
    T.ATTITUDE_SETPOINT: ("safemav_interfaces/msg/AttitudeThrust", 100.0),
    T.NMPC_PATH: ("nav_msgs/msg/Path", 10.0),
    T.TARGET: ("safemav_interfaces/msg/TargetState", 20.0),
    T.CAMERA_IMAGE: ("sensor_msgs/msg/Image", 20.0),                # mono8 752 x 480 (camsim), 361 kB
    T.GROUND_TRUTH_TARGET: ("nav_msgs/msg/Odometry", 100.0),       # camsim, every ground-truth tick
    T.ARM_COMMAND: ("safemav_interfaces/msg/ArmCommand", 100.0),
    T.ARM_JOINT_STATES: ("sensor_msgs/msg/JointState", 100.0),
    T.ARM_FORCE: ("geometry_msgs/msg/WrenchStamped", 100.0),
    T.ARM_EE_REFERENCE: ("geometry_msgs/msg/PointStamped", 100.0),
    T.ARM_MAV_REFERENCE: ("geometry_msgs/msg/PointStamped", 100.0),
    T.ARM_FORCE_REFERENCE: ("geometry_msgs/msg/WrenchStamped", 100.0),
    T.GROUND_TRUTH_END_EFFECTOR: ("geometry_msgs/msg/PointStamped", 100.0),
    T.GROUND_TRUTH_CONTACT: ("geometry_msgs/msg/WrenchStamped", 100.0),
    FCU_ATTITUDE: ("geometry_msgs/msg/QuaternionStamped", 50.0),  # MAVLink ATTITUDE_QUATERNION
    T.BATTERY: ("sensor_msgs/msg/BatteryState", 10.0),              # real: 2 Hz (kept 10: conservative)
    T.MISSION_STATE: ("safemav_interfaces/msg/MissionState", 10.0),  # real: 2 Hz + on change (kept 10)
    T.FCU_STATE: ("safemav_interfaces/msg/FcuState", 2.0),
    T.DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", 10.0),   # ~8 nodes at 1 Hz + events
    T.SIM_LOCKSTEP_POSE: ("std_msgs/msg/Header", 100.0),            # lockstep only: the estimator's pose echo
}

# QoS depth of the real publishers where it is not QOS_STREAM's (a shallower writer history is the
# harder case for a reliable KEEP_LAST subscriber that falls behind)
DEPTH = {T.CLOCK: 10, T.BATTERY: 10, T.DIAGNOSTICS: 50, T.NMPC_PATH: 5, T.CAMERA_IMAGE: 20}   # images: QOS_IMAGE

# the camera simulation's image (safemav.tracking.render.CameraParams defaults, params/ keep them)
IMAGE_WIDTH, IMAGE_HEIGHT = 752, 480
# diagnostics of the load generator are marked so that a reader can tell them from the recorder's own
DIAG_HARDWARE_ID = "loadgen"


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
    elif name == "Header":
        t = 1000.0 + k / rate
        m.stamp.sec, m.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9)) % 1_000_000_000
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
        m.header.frame_id = {T.ARM_FORCE: "end_effector", T.WRENCH_CMD: "body"}.get(topic, "world")
        m.wrench.force.x = 0.1 * math.cos(x) if topic != T.WRENCH_CMD else 0.0
        m.wrench.force.z = 18.0 + x
        m.wrench.torque.x = 0.01 * math.sin(x)
    elif name == "SolverStats":
        m.solver = {T.NMPC_STATS: "nmpc/rti-hpipm", T.MPC_STATS: "mpc/linear"}.get(topic, "allocation/pas")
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
    elif name == "Clock":
        t = 1000.0 + k / rate
        m.clock.sec, m.clock.nanosec = int(t), int(round((t - int(t)) * 1e9)) % 1_000_000_000
    elif name == "Image":
        m.header.frame_id = "camera"
        m.height, m.width, m.encoding, m.is_bigendian, m.step = IMAGE_HEIGHT, IMAGE_WIDTH, "mono8", 0, IMAGE_WIDTH
        m.data = image_pixels(k).tobytes()
    elif name == "ArmCommand":
        m.header.frame_id = "arm_base"
        m.r_ae.x, m.r_ae.y, m.r_ae.z = 0.2 + 0.01 * math.sin(x), 0.01 * math.cos(x), -0.1 - 0.001 * (k % 10)
        m.joint_angles_rad = [0.3 + 0.1 * math.sin(x + i) for i in range(3)]
        m.contact, m.reprojected = bool(k % 3 == 0), bool(k % 17 == 0)
    elif name == "JointState":
        m.header.frame_id = ""
        m.name = ["theta1", "theta2", "theta3"]
        m.position = [0.3 + 0.1 * math.sin(x + i) for i in range(3)]
    elif name == "PointStamped":
        m.point.x, m.point.y, m.point.z = 1.0 - 0.01 * math.cos(x), 0.1 * math.sin(x), 1.5 + 0.001 * (k % 9)
    elif name == "QuaternionStamped":
        h = 0.5 * x
        m.quaternion.z, m.quaternion.w = math.sin(h), math.cos(h)
    elif name == "DiagnosticArray":
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
        st = DiagnosticStatus(level=bytes([k % 3]), name=f"{DIAG_HARDWARE_ID}/node{k % 8}",
                              message="ok" if k % 3 == 0 else f"event {k}", hardware_id=DIAG_HARDWARE_ID)
        st.values = [KeyValue(key="messages", value=str(100 * k)), KeyValue(key="deadline_misses", value=str(k // 7)),
                     KeyValue(key="rate_hz", value=f"{100.0 + 0.01 * (k % 13):.2f}"),
                     KeyValue(key="topics", value=str(k % 30)), KeyValue(key="file", value=f"out/flight_{k % 4}.mcap")]
        m.status = [st]
    return m


def image_pixels(k: int):
    """Frame k of the synthetic camera: a (H, W) uint8 grey gradient with a dark-on-bright square
    moving with k and pixel noise (sigma 3 DN, as the camera simulation's).  zstd packs it about
    1.4:1 (a rendered camsim frame: about 1.65:1), so it is not cheaper to record than the real one.
    Deterministic in k."""
    import numpy as np
    img = _image_background().copy()
    c0, r0 = 100 + (7 * k) % (IMAGE_WIDTH - 300), 80 + (3 * k) % (IMAGE_HEIGHT - 260)
    img[r0:r0 + 180, c0:c0 + 180] = 220.0
    img[r0 + 60:r0 + 120, c0 + 60:c0 + 120] = 30.0
    img += np.random.default_rng(k).standard_normal(img.shape, dtype=np.float32) * np.float32(3.0)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


_BACKGROUND = []


def _image_background():
    import numpy as np
    if not _BACKGROUND:
        v, u = np.mgrid[0:IMAGE_HEIGHT, 0:IMAGE_WIDTH].astype(np.float32)
        _BACKGROUND.append(90.0 + 40.0 * u / IMAGE_WIDTH + 20.0 * v / IMAGE_HEIGHT)
    return _BACKGROUND[0]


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
    from rclpy.qos import QoSProfile
    pubs = {}
    for t in sel:
        qos = QOS_STREAM if t not in DEPTH else QoSProfile(
            history=QOS_STREAM.history, depth=DEPTH[t], reliability=QOS_STREAM.reliability,
            durability=QOS_STREAM.durability)
        pubs[t] = node.create_publisher(_cls(GRAPH[t][0]), t, qos)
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
