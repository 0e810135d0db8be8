"""The launcher's own node: follows the run (clock, mission, state, health, solver statistics) for the
progress line and keeps the series the scenario is evaluated on (evaluation data only).

The onboard graph's fast streams (/odometry and /motor_health at 400 Hz, /motor_commands and the
solver statistics at 100 Hz) are taken from the flight's recording after the run when there is one (``recording=``), not
subscribed live: a DDS subscriber in the launcher makes the onboard process serialize and write every
one of their messages, about a tenth of a core there (issue 18; the 400 Hz chain is handed over
in-process and goes on DDS only for listeners elsewhere). A vehicle has no launcher; the simulation
should not load its onboard graph with one. Without a recording (``--no-record``) they are
subscribed live as before."""
from __future__ import annotations

import math
import re
import time

import numpy as np

from safemav.common.rosconv import motor_commands_cdr, motor_health_cdr, odometry_pose_cdr, solver_stats_cdr

# the recorded streams the evaluation reads (the live subscriptions they replace), and their series
RECORDED_STREAMS = {"/odometry": "odom", "/motor_health": "health", "/motor_commands": "motors",
                    "/nmpc/stats": "nmpc", "/allocation/stats": "alloc", "/mpc/stats": "mpc"}


_MOTOR_FAILED = re.compile(r"motor (\d+) failed")     # the fault node's detection event (safemav.fault.node)


class Supervisor:
    def __init__(self, use_sim_time: bool, domain_id: int, recording=None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry, Path
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from rclpy.parameter import Parameter
        from safemav_interfaces.msg import (FcuState, MissionState, MotorCommands, MotorHealth,
                                            SolverStats, TargetState)
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        from safemav.common import topics as T
        from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, make_executor

        self.ctx = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("supervisor", context=self.ctx,
                         parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        # the EventsExecutor (half the CPU per message of the wait-set one here); the fast streams come as
        # bytes and only the fields kept are read (safemav.common.rosconv): a launcher that fell behind
        # lost evaluation samples and took half a core (issue 18)
        self.ex = make_executor("events", context=self.ctx)
        self.ex.add_node(self.node)
        self._use_sim_time = use_sim_time
        self.t_clock = 0.0
        self.mission_state = ""
        self.mission_reason = ""
        self._state_since = 0.0
        self.s = {k: [] for k in ("gt", "ref", "health", "nmpc", "alloc", "mpc", "mission", "events", "fcu",
                                  "motors", "odom", "target_gt", "target_est", "pred")}
        self._last_gt = None
        self._last_ref = None
        n = self.node
        # evaluation streams: a deep reader history, so a launcher starved for seconds loses nothing
        QOS_STREAM = QoSProfile(history=QOS_STREAM.history, depth=1000, reliability=QOS_STREAM.reliability,
                                durability=QOS_STREAM.durability)
        n.create_subscription(Odometry, T.GROUND_TRUTH, self._on_gt, QOS_STREAM)
        self.recording = recording
        self._failed_events: set[int] = set()      # motors the fault node declared (its /diagnostics events)
        if recording is None:
            n.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM, raw=True)
            n.create_subscription(MotorHealth, T.MOTOR_HEALTH, self._on_health, QOS_STREAM, raw=True)
            n.create_subscription(MotorCommands, T.MOTOR_COMMANDS, self._on_motors, QOS_STREAM, raw=True)
            for topic, key in ((T.NMPC_STATS, "nmpc"), (T.ALLOCATION_STATS, "alloc"), (T.MPC_STATS, "mpc")):
                n.create_subscription(SolverStats, topic, lambda b, key=key: self._on_stats(key, b), QOS_STREAM,
                                      raw=True)
        n.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, self._on_ref, QOS_STREAM)
        n.create_subscription(MissionState, T.MISSION_STATE, self._on_mission, QOS_LATCHED)
        n.create_subscription(DiagnosticArray, T.DIAGNOSTICS, self._on_diag, 100)
        n.create_subscription(FcuState, T.FCU_STATE, self._on_fcu, QOS_LATCHED)
        n.create_subscription(Path, T.NMPC_PATH, self._on_pred, 10)
        self._subscribe_arm(n, T, QOS_STREAM, QOS_LATCHED)
        # landing on a moving target: the ground vehicle's true pose (camera simulation) and the tracker's estimate
        n.create_subscription(Odometry, T.GROUND_TRUTH_TARGET, self._on_target_gt, QOS_STREAM)
        n.create_subscription(TargetState, T.TARGET, self._on_target_est, QOS_STREAM)
        self._odom_n = 0

    # ------------------------------------------------------------------ callbacks
    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_gt(self, m):
        p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        row = (t, p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z)
        self._last_gt = row
        self.s["gt"].append(row)

    def _on_target_gt(self, m):
        p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        self.s["target_gt"].append((t, p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z))   # twist in T

    def _on_target_est(self, m):
        p, v = m.pose.position, m.velocity
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        self.s["target_est"].append((t, p.x, p.y, p.z, v.x, v.y, v.z, float(m.valid), float(m.tracked_keypoints),
                                     m.time_since_detection_s))

    def _subscribe_arm(self, n, T, qos, latched):
        """Aerial writing (sim_writing graph): the arm's references, command, force and ground truth."""
        from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
        from safemav_interfaces.msg import ArmCommand

        def st(m):
            return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec

        def pt(key):
            return lambda m: self.s[key].append((st(m), m.point.x, m.point.y, m.point.z))
        for key in ("ee_gt", "contact_gt", "arm_force", "ee_ref", "mav_ref", "f_ref", "surface", "arm_cmd"):
            self.s[key] = []
        n.create_subscription(PointStamped, T.GROUND_TRUTH_END_EFFECTOR, pt("ee_gt"), qos)
        n.create_subscription(PointStamped, T.ARM_EE_REFERENCE, pt("ee_ref"), qos)
        n.create_subscription(PointStamped, T.ARM_MAV_REFERENCE, pt("mav_ref"), qos)
        n.create_subscription(WrenchStamped, T.GROUND_TRUTH_CONTACT, lambda m: self.s["contact_gt"].append(
            (st(m), m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.z)), qos)
        n.create_subscription(WrenchStamped, T.ARM_FORCE, lambda m: self.s["arm_force"].append(
            (st(m), m.wrench.force.z)), qos)
        n.create_subscription(WrenchStamped, T.ARM_FORCE_REFERENCE, lambda m: self.s["f_ref"].append(
            (st(m), m.wrench.force.z, m.wrench.torque.z, m.wrench.torque.x)), qos)
        n.create_subscription(PoseStamped, T.ARM_SURFACE, lambda m: self.s["surface"].append(
            (st(m), m.pose.position.x, m.pose.position.y, m.pose.position.z, m.pose.orientation.x,
             m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w)), latched)
        n.create_subscription(ArmCommand, T.ARM_COMMAND, lambda m: self.s["arm_cmd"].append(
            (st(m), m.r_ae.x, m.r_ae.y, m.r_ae.z, *m.joint_angles_rad, float(m.contact), float(m.reprojected))), qos)

    def _on_odom(self, b: bytes):
        self._odom_n += 1
        if self._odom_n % 4:        # 400 Hz → 100 Hz is plenty for evaluation
            return
        t, pose = odometry_pose_cdr(b)
        self.s["odom"].append((t, *pose.tolist()))

    def _on_pred(self, m):
        """The NMPC's predicted path (10 Hz, every 5th node): one row per pose,
        (published at, predicted for, x, y, z, yaw); a path's rows share their first column."""
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        for ps in m.poses:
            p, q = ps.pose.position, ps.pose.orientation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            self.s["pred"].append((t, ps.header.stamp.sec + 1e-9 * ps.header.stamp.nanosec, p.x, p.y, p.z, yaw))

    def _on_ref(self, m):
        if not m.points or not m.points[0].transforms:
            return
        tr = m.points[0].transforms[0]
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        row = (t, tr.translation.x, tr.translation.y, tr.translation.z,
               tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
        self._last_ref = row
        self.s["ref"].append(row)

    def _on_health(self, b: bytes):
        t, h, lo, up, failed = motor_health_cdr(b)
        self.s["health"].append((t, *h.tolist(), *lo.tolist(), *up.tolist(), *failed.astype(float).tolist()))

    def _on_stats(self, key, b: bytes):
        t, solve_ms, fallback, missed, iterations, misses, fallbacks = solver_stats_cdr(b)
        self.s[key].append((t, solve_ms, float(fallback), float(missed), float(iterations), float(misses),
                            float(fallbacks)))

    def _on_mission(self, m):
        if m.state != self.mission_state:
            self._state_since = self._now()
            self.s["mission"].append((self._now(), m.state, m.reason))
        self.mission_state, self.mission_reason = m.state, m.reason

    def _on_diag(self, m):
        for st in m.status:
            if st.name.endswith("/event"):
                t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                self.s["events"].append((t, st.name[:-6], int.from_bytes(st.level, "little")
                                         if isinstance(st.level, bytes) else int(st.level), st.message))
                hit = _MOTOR_FAILED.match(st.message)
                if hit:
                    self._failed_events.add(int(hit.group(1)))

    def _on_fcu(self, m):
        self.s["fcu"].append((self._now(), m.connected, m.armed, m.mode))

    def _on_motors(self, b: bytes):
        t, thrust, rev, failed = motor_commands_cdr(b)
        self.s["motors"].append((t, *thrust.tolist(), *rev.astype(float).tolist(), *failed.astype(float).tolist()))

    def load_recording(self) -> str | None:
        """After the run: the recorded fast streams into the evaluation series, exactly as the live
        subscriptions would have kept them. Returns None, or why the recording could not be read (the
        series then lack those streams and the evaluation says what it misses)."""
        if self.recording is None:
            return None
        from mcap.reader import make_reader

        from safemav.record.bag import readable
        from safemav.record.series import bag_files
        handlers = {"/odometry": self._on_odom, "/motor_health": self._on_health, "/motor_commands": self._on_motors,
                    "/nmpc/stats": lambda b: self._on_stats("nmpc", b),
                    "/allocation/stats": lambda b: self._on_stats("alloc", b),
                    "/mpc/stats": lambda b: self._on_stats("mpc", b)}
        try:
            files = [f for f in bag_files(self.recording) if f.is_file()]
            if not files:
                return f"no recording at {self.recording}"
            for f in files:
                with open(readable(f), "rb") as fh:     # a killed recorder's file: its recovered copy
                    for _, ch, msg in make_reader(fh).iter_messages(topics=list(handlers), log_time_order=True):
                        handlers[ch.topic](msg.data)
        except Exception as e:  # a truncated file (killed recorder) still gives what it holds
            return f"reading {self.recording}: {type(e).__name__}: {e}"
        return None

    # ------------------------------------------------------------------ API
    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=max(0.0, min(0.01, end - time.monotonic())))
        if self._use_sim_time:
            self.t_clock = self._now()

    def start_sim(self, timeout_s: float = 30.0) -> str | None:
        """Call the held simulator's start service. Returns None when started, else why not."""
        from std_srvs.srv import Trigger

        from safemav.common import topics as T
        cli = self.node.create_client(Trigger, T.SRV_SIM_START)
        try:
            end = time.monotonic() + timeout_s
            while not cli.service_is_ready():
                if time.monotonic() > end:
                    return f"the simulator's {T.SRV_SIM_START} service did not appear within {timeout_s:.0f} s"
                self.spin(0.05)
            # the request is asked again when no answer comes within a few seconds: a DDS service reply
            # is lost when the server's reply writer has not yet discovered this client (slow discovery
            # on a loaded machine: the simulator started, its answer never came, the run was aborted
            # while the vehicle flew); starting is idempotent, a repeated call answers "already running"
            while True:
                fut = cli.call_async(Trigger.Request())
                again = time.monotonic() + 3.0
                while not fut.done() and time.monotonic() < min(again, end):
                    self.spin(0.02)
                if fut.done():
                    break
                if time.monotonic() > end:
                    return f"{T.SRV_SIM_START} did not answer within {timeout_s:.0f} s"
                cli.remove_pending_request(fut)
            res = fut.result()
            return None if res is not None and res.success else f"{T.SRV_SIM_START} refused: {getattr(res, 'message', '')}"
        finally:
            self.node.destroy_client(cli)

    def sim_time(self) -> float:
        return max(self.t_clock, self._now() if self.t_clock == 0.0 else self.t_clock)

    def time_in_state(self) -> float:
        return self._now() - self._state_since

    def progress_line(self, duration: float, wall: float) -> str:
        t = self.t_clock
        bar_n = 24
        frac = min(1.0, t / duration) if duration > 0 else 0.0
        bar = "#" * int(frac * bar_n) + "." * (bar_n - int(frac * bar_n))
        err = ""
        if self._last_gt is not None and self._last_ref is not None:
            e = math.dist(self._last_gt[1:4], self._last_ref[1:4])
            err = f" err {e:5.2f} m"
        pos = ""
        if self._last_gt is not None:
            pos = f" z {self._last_gt[3]:5.2f} m"
        rtf = f" {t / wall:4.1f}x" if wall > 0 else ""
        failed = ""
        if self.s["health"]:
            f = self.s["health"][-1][19:25]
            failed = " failed " + ",".join(str(i + 1) for i, x in enumerate(f) if x > 0.5) if any(x > 0.5 for x in f) else ""
        elif self._failed_events:
            failed = " failed " + ",".join(str(i) for i in sorted(self._failed_events))
        return f"[{bar}] t {t:6.1f}/{duration:g} s {self.mission_state or '-':<9}{pos}{err}{rtf}{failed}"

    def series(self) -> dict:
        out = {}
        for k, rows in self.s.items():
            if k in ("mission", "events", "fcu"):
                out[k] = list(rows)
            else:
                a = np.array(rows, dtype=float) if rows else np.zeros((0, 1))
                if len(a) > 1:
                    a = a[np.argsort(a[:, 0], kind="stable")]    # arrival order is not stamp order
                out[k] = a
        return out

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()
