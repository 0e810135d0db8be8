"""Fig 3.10 on target loss, through real topics: the camera simulation renders the moving pattern for
a MAV that follows the mission's reference, the tracker estimates the target, the mission (landing)
runs the state machine.  The pattern is occluded for 1.5 s while the mission follows it: the
detection timeout (t_DetectionTimeOut = 0.5 s) takes it back to Waypoint, the tracker loses the
target, and once the pattern is visible again it is re-acquired and the mission follows it again.

The test is the rest of the world: it publishes /clock (sim time, 10 ms steps), the MAV's odometry and
ground truth (a kinematic MAV tracking the first point of /reference) and an armed, OFFBOARD FCU."""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from safemav_interfaces.msg import FcuState, MissionState, TargetState
from sensor_msgs.msg import BatteryState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, s_to_stamp
from safemav.mission.node import MissionNode
from safemav.tracking.camsim import CameraSimNode
from safemav.tracking.node import TrackerNode

OCC_AT, OCC_FOR = 5.0, 1.5


def test_occlusion_takes_the_mission_back_to_waypoint_and_the_target_is_reacquired(ros):
    sim = {"use_sim_time": True}
    ros.add(CameraSimNode(context=ros.context, overrides={
        **sim, "speed": 2.0, "arrive_s": 3.0, "seed": 5, "occlusion.at_s": OCC_AT, "occlusion.duration_s": OCC_FOR}))
    ros.add(TrackerNode(context=ros.context, overrides=dict(sim)))
    mission = ros.add(MissionNode(context=ros.context, overrides={
        **sim, "mission": "landing", "rate_hz": 50.0, "start_delay_s": 0.2,
        "geofence_min_m": [-60.0, -40.0, -0.5], "geofence_max_m": [60.0, 40.0, 30.0],
        # a long, slow Landing Phase 1: the occlusion falls into Follow or LandP1, never LandP2 (which
        # ignores the timeout by design)
        "landing.z_landing_p2_offset_m": 0.5, "landing.zdot_descending_p1_mps": 0.3,
        "landing.predict_to_now": True, "landing.t_prediction_s": 0.0}))
    h = ros.node("landing_world", parameter_overrides=[])
    clock = h.create_publisher(Clock, T.CLOCK, 10)
    odom = h.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
    truth = h.create_publisher(Odometry, T.GROUND_TRUTH, QOS_STREAM)
    fcu = h.create_publisher(FcuState, T.FCU_STATE, QOS_LATCHED)
    batt = h.create_publisher(BatteryState, T.BATTERY, 10)
    refs, states, targets = [], [], []
    h.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, lambda m: refs.append(m), QOS_STREAM)
    h.create_subscription(MissionState, T.MISSION_STATE, lambda m: states.append(m), QOS_LATCHED)
    h.create_subscription(TargetState, T.TARGET, lambda m: targets.append(m), QOS_STREAM)
    assert ros.spin_until(lambda: truth.get_subscription_count() > 0 and odom.get_subscription_count() >= 2
                          and h.count_publishers(T.TARGET) > 0, 10.0)

    r, v = np.array([0.0, 0.0, 5.2]), np.zeros(3)
    q = quat.IDENTITY.copy()
    dt, seen_t = 0.01, []                       # (sim time, state) in the order the mission reported them
    f = FcuState(connected=True, armed=True, mode="OFFBOARD", imu_rate_hz=400.0)
    t = 0.0
    for k in range(1000):                       # 10 s of sim time
        t = round(k * dt, 3)
        c = Clock()
        c.clock = s_to_stamp(t)
        clock.publish(c)
        if k % 10 == 0:
            fcu.publish(f)
            batt.publish(BatteryState(voltage=16.0))
        if refs:                                # kinematic MAV: velocity follows v_ref + 2 (r_ref - r)
            p0 = refs[-1].points[0]
            rr = np.array([p0.transforms[0].translation.x, p0.transforms[0].translation.y,
                           p0.transforms[0].translation.z])
            vr = np.array([p0.velocities[0].linear.x, p0.velocities[0].linear.y, p0.velocities[0].linear.z])
            v_cmd = vr + 2.0 * (rr - r)
            n = np.linalg.norm(v_cmd[:2])
            if n > 8.0:
                v_cmd[:2] *= 8.0 / n
            v += (v_cmd - v) * (dt / 0.15)
            r = r + v * dt
        for pub in (odom, truth):
            o = Odometry()
            fill_odometry(o, s_to_stamp(t), r, q, v, np.zeros(3))
            pub.publish(o)
        n_before = len(states)
        ros.spin_for(0.004)
        if k % 5 == 4:                           # a frame is due: let the camera and the tracker finish it
            n_t = len(targets)
            ros.spin_until(lambda: len(targets) > n_t, 0.5)
        for m in states[n_before:]:
            if not seen_t or seen_t[-1][1] != m.state:
                seen_t.append((t, m.state, m.reason))
    ros.spin_for(0.2)
    order = [s for _, s, _ in seen_t]
    # acquisition, then the loss during the occlusion, then the re-acquisition
    assert "Follow" in order, seen_t
    i_f = order.index("Follow")
    t_follow = seen_t[i_f][0]
    assert t_follow < OCC_AT, seen_t
    loss = [(tt, s, why) for (tt, s, why), prev in zip(seen_t[1:], order) if prev in ("Follow", "LandP1") and s == "Waypoint"]
    assert loss, seen_t
    t_loss, _, why = loss[0]
    assert "detection timeout" in why
    # the timeout counts from the last frame with the pattern: 0.5 s (+ a mission tick and a frame)
    assert OCC_AT + 0.4 <= t_loss <= OCC_AT + 0.5 + 0.15, (t_loss, seen_t)
    back = [tt for (tt, s, _), prev in zip(seen_t[1:], order) if prev == "Waypoint" and s == "Follow" and tt > t_loss]
    assert back and back[0] >= OCC_AT + OCC_FOR, seen_t
    assert "LandP2" not in order and "Landed" not in order
    # the tracker: valid before, lost (search, invalid) during the occlusion, valid again after it
    def tt(m):
        return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
    during = [m for m in targets if OCC_AT + 1.1 <= tt(m) < OCC_AT + OCC_FOR]
    assert during and not any(m.valid for m in during)
    assert any(m.valid for m in targets if tt(m) < OCC_AT)
    assert any(m.valid for m in targets if tt(m) >= OCC_AT + OCC_FOR)
    assert mission.diag.counters.get("rejected_target", 0) == 0
