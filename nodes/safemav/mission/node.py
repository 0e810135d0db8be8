"""Mission node: runs the mission state machine, publishes the reference and the mission state."""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Transform, Twist
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import FcuState, MissionState, TargetState
from sensor_msgs.msg import BatteryState
from safemav_interfaces.srv import Arm, SetMissionMode
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from safemav.common import quat, topics as T
from safemav.common.localbus import publish_adapted
from safemav.common.rosconv import reference_cdr, reference_native
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, SafemavNode, finite, run_node
from rclpy.duration import Duration

from .core import Mission, MissionParams, VehicleView, preflight
from .landing import LandingFlight, estimate_from_msg


def reference_msg(ref, stamp, frame: str = T.WORLD_FRAME) -> MultiDOFJointTrajectory:
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.joint_names = [T.BODY_FRAME]
    for k in range(len(ref.yaw)):
        pt = MultiDOFJointTrajectoryPoint()
        tr = Transform()
        tr.translation.x, tr.translation.y, tr.translation.z = (float(x) for x in ref.r[k])
        q = quat.from_yaw(float(ref.yaw[k]))
        tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = (float(x) for x in q)
        vel = Twist()
        vel.linear.x, vel.linear.y, vel.linear.z = (float(x) for x in ref.v[k])
        vel.angular.z = float(ref.yaw_rate[k])
        acc = Twist()
        acc.linear.x, acc.linear.y, acc.linear.z = (float(x) for x in ref.a[k])
        pt.transforms, pt.velocities, pt.accelerations = [tr], [vel], [acc]
        pt.time_from_start = Duration(seconds=k * ref.dt).to_msg()
        msg.points.append(pt)
    return msg


class MissionNode(SafemavNode):
    schema = MissionParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("mission", overrides=overrides, **kwargs)
        self.core = LandingFlight(self.p) if self.p.mission == "landing" else Mission(self.p)
        self.view = None
        self.fcu = FcuState()
        self.ref_pub = self.create_publisher(MultiDOFJointTrajectory, T.REFERENCE, QOS_STREAM)
        self.state_pub = self.create_publisher(MissionState, T.MISSION_STATE, QOS_LATCHED)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(FcuState, T.FCU_STATE, self._on_fcu, QOS_LATCHED)
        self.create_subscription(BatteryState, T.BATTERY, self._on_battery, 10)
        self.battery_v = float("nan")
        self.t_odom = None
        self._odom_msg = None
        self._t_last_tick = None
        self.pos_std = float("inf")
        self._last_reason = ""
        self._t_refusal = -math.inf
        if self.p.mission == "landing":
            self.create_subscription(TargetState, T.TARGET, self._on_target, QOS_STREAM)
        self.create_service(SetMissionMode, T.SRV_MISSION, self._on_command)
        self.arm_client = self.create_client(Arm, T.SRV_ARM)
        self._arm_future = None
        self._last_arm_request = None
        self._n = 0
        self.timer = self.create_timer(1.0 / self.p.rate_hz, self._tick)

    def _on_odom(self, m: Odometry) -> None:
        # 400 Hz in, used at the mission's rate: keep the newest, convert it in the tick (issue 18).
        # (In a composed process the publisher reuses its message object: the newest values, read
        # on the same thread.)
        self._odom_msg = m
        self._odom_rx = self.now_s()

    def _take_odom(self) -> None:
        m, self._odom_msg = self._odom_msg, None
        if m is None:
            return
        p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        r = np.array([p.x, p.y, p.z]); qq = np.array([q.x, q.y, q.z, q.w]); vv = np.array([v.x, v.y, v.z])
        if not finite(r, qq, vv):
            self.diag.count("rejected_odometry")
            return
        # twist of nav_msgs/Odometry is in the child frame (body); the mission wants v in W
        v_W = quat.rotate(qq, vv) if np.linalg.norm(qq) > 0.5 else vv
        self.view = (r, v_W, quat.yaw(qq))
        self.t_odom = self._odom_rx
        c = m.pose.covariance
        var = max(c[0], c[7], c[14])
        self.pos_std = float(np.sqrt(var)) if np.isfinite(var) and var >= 0 else float("inf")

    def _on_target(self, m: TargetState) -> None:
        p, q, v = m.pose.position, m.pose.orientation, m.velocity
        r, qq, vv = np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]), np.array([v.x, v.y, v.z])
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        if not finite(r, qq, vv, [t]) or not np.isfinite(m.time_since_detection_s):
            self.diag.count("rejected_target")
            return
        if self.core.target is not None and t < self.core.target.t:
            self.diag.count("stale_target")
            return
        self.core.set_target(estimate_from_msg(m.valid, t, r, vv, qq, m.time_since_detection_s, m.tracked_keypoints))

    def _on_fcu(self, m: FcuState) -> None:
        self.fcu = m

    def _on_battery(self, m: BatteryState) -> None:
        if np.isfinite(m.voltage) and m.voltage > 0:
            self.battery_v = float(m.voltage)

    def _vehicle(self) -> VehicleView | None:
        self._take_odom()
        if self.view is None:
            return None
        r, v, yaw = self.view
        return VehicleView(r, v, yaw, armed=self.fcu.armed, offboard=self.fcu.mode == "OFFBOARD",
                           connected=self.fcu.connected, imu_rate_hz=float(self.fcu.imu_rate_hz),
                           battery_v=self.battery_v, pos_std_m=self.pos_std,
                           state_age_s=self.now_s() - self.t_odom if self.t_odom is not None else float("inf"))

    def _on_command(self, req, resp):
        t = self.now_s()
        goal = np.array(req.goal, dtype=float)
        ok, msg = self.core.command(t, req.mode, goal if req.mode.lower() == "goto" else None, view=self._vehicle())
        resp.success, resp.message, resp.state = ok, msg, self.core.state
        self.diag.event(0 if ok else 1, f"command {req.mode}: {msg}")
        return resp

    def _tick(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now == self._t_last_tick:
            # the clock has not moved (rclpy's EventsExecutor fires every missed period of a timer when
            # a simulated clock jumps): nothing new to compute, and no second reference at one stamp
            self.diag.count("repeated_ticks")
            return
        self._t_last_tick = now
        vv = self._vehicle()
        if vv is None:
            # no state estimate at all: nothing to fly, but say why (the pre-flight view of it)
            view = VehicleView(np.zeros(3), np.zeros(3), 0.0, armed=self.fcu.armed, offboard=False,
                               connected=self.fcu.connected, imu_rate_hz=float(self.fcu.imu_rate_hz),
                               battery_v=self.battery_v, state_age_s=float("inf"))
            reason = "pre-flight checks failed: " + "; ".join(preflight(self.p, view))
            if reason != self._last_reason and self.fcu.connected:
                self.diag.event(1, f"refusing to arm: {reason}")
                self._last_reason = reason
            self._n += 1
            if self._n % max(1, int(self.p.rate_hz / 2)) == 0:
                m = MissionState(mission=self.p.mission, state="Idle", previous_state="Idle", reason=reason)
                m.header.stamp = self.get_clock().now().to_msg()
                self.state_pub.publish(m)
            self.diag.status(1, "waiting for a state estimate")
            return
        t = self.now_s()
        out = self.core.update(t, vv)
        if out.reference is not None:
            ref, stamp_ns = out.reference, self.get_clock().now().nanoseconds
            native, dur = reference_native(stamp_ns, ref.dt, ref.r, ref.yaw, ref.v, ref.a, ref.yaw_rate)
            publish_adapted(self.ref_pub, native, lambda: reference_cdr(native, stamp_ns, dur))
        self._n += 1
        # one message per transition (a tick may pass through several states), else the state at 2 Hz
        steps = out.transitions or ([(out.previous, out.state, out.reason, out.changed)]
                                    if out.changed or self._n % max(1, int(self.p.rate_hz / 2)) == 0 else [])
        for i, (prev, state, reason, _) in enumerate(steps):
            m = MissionState()
            m.header.stamp = self.get_clock().now().to_msg()
            m.mission, m.state, m.previous_state, m.reason = self.p.mission, state, prev, reason
            last = i == len(steps) - 1
            m.time_in_state_s = out.time_in_state_s if last else 0.0
            m.waypoint_index, m.waypoint_count = out.waypoint_index, out.waypoint_count
            m.armed = bool(self.fcu.armed)
            self.state_pub.publish(m)
        moves = [(a, b, r) for a, b, r, moved in out.transitions if moved]
        if out.changed or out.transitions:
            for prev, state, reason in moves if out.transitions else [(out.previous, out.state, out.reason)]:
                self.diag.event(0, f"{prev} -> {state}: {reason}")
        elif out.reason != self._last_reason and out.reason.startswith("pre-flight") and t - self._t_refusal >= 5.0:
            self.diag.event(1, f"refusing to arm: {out.reason}")      # retried every tick: said every 5 s at most
            self._t_refusal = t
        elif out.reason != self._last_reason and out.reason.startswith("auto-start gave up"):
            self.diag.event(2, out.reason)
        self._last_reason = out.reason
        self.diag.status(0, out.state)
        self._handle_arm(out.request_arm)

    def _handle_arm(self, want) -> None:
        if want is None:
            return
        if self._arm_future is not None and not self._arm_future.done():
            return
        if want == self._last_arm_request and self._arm_future is not None:
            res = self._arm_future.result()
            if res is not None and res.success:
                return                      # already done
        if not self.arm_client.service_is_ready():
            self.diag.count("arm_service_unavailable")
            return
        self._last_arm_request = want
        self._arm_future = self.arm_client.call_async(Arm.Request(arm=bool(want), force=False))


def main(argv=None):
    return run_node(MissionNode, argv)
