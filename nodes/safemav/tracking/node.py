"""Tracker node: /camera/image + /odometry in, /target (safemav_interfaces/TargetState) out.

The camera pose of an image is the MAV pose (odometry, interpolated at the image stamp) composed
with the downward camera mount (``camera.r_BC``, optical axis along -z_B, image up = +x_B).
Images: ``sensor_msgs/Image`` mono8 (bgr8/rgb8 are converted), the configured size.
"""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import TargetState
from sensor_msgs.msg import Image

from safemav.common import quat, topics as T
from safemav.common.rosnode import QOS_IMAGE, QOS_STREAM, SafemavNode, finite, run_node, s_to_stamp, stamp_to_s

from .core import TargetTracker, TrackerParams
from .render import camera_pose


def image_to_gray(m: Image) -> np.ndarray | None:
    ch = {"mono8": 1, "bgr8": 3, "rgb8": 3}.get(m.encoding)
    if ch is None or m.step < m.width * ch or len(m.data) < m.step * m.height:
        return None
    a = np.frombuffer(bytes(m.data), np.uint8, count=m.step * m.height).reshape(m.height, m.step)
    a = a[:, :m.width * ch].reshape(m.height, m.width, ch) if ch > 1 else a[:, :m.width]
    if ch == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if m.encoding == "bgr8" else cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a)


def target_msg(est, stamp) -> TargetState:
    m = TargetState()
    m.header.stamp = stamp
    m.header.frame_id = T.WORLD_FRAME
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in est.r_WT)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = (float(x) for x in est.q_WT)
    m.velocity.x, m.velocity.y, m.velocity.z = (float(x) for x in est.v_WT)
    m.yaw_rate = float(est.yaw_rate)
    m.dim = 9
    m.covariance = [float(x) for x in est.P_r_v_theta().reshape(-1)]
    m.valid = bool(est.valid)
    m.time_since_detection_s = float(min(est.time_since_detection_s, 1e9))
    m.tracked_keypoints = int(est.n_keypoints)
    return m


class TrackerNode(SafemavNode):
    schema = TrackerParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("tracker", overrides=overrides, **kwargs)
        self.core = TargetTracker(self.p)
        self.poses: deque = deque(maxlen=400)          # (t, r_WB, q_WB)
        self.pending: deque = deque()                  # (t, image) newer than the newest odometry
        self.pub = self.create_publisher(TargetState, T.TARGET, QOS_STREAM)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(Image, T.CAMERA_IMAGE, self._on_image, QOS_IMAGE)

    def _on_odom(self, m: Odometry) -> None:
        p, q = m.pose.pose.position, m.pose.pose.orientation
        r, qq = np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
        t = stamp_to_s(m.header.stamp)
        if not finite(r, qq, [t]) or abs(np.linalg.norm(qq) - 1.0) > 1e-2:
            self.diag.count("rejected_odometry")
            return
        if self.poses and t <= self.poses[-1][0]:
            self.diag.count("stale_odometry")
            return
        self.poses.append((t, r, qq / np.linalg.norm(qq)))
        while self.pending and self.pending[0][0] <= t:      # images that waited for their pose
            self._process(*self.pending.popleft())

    def pose_at(self, t: float):
        """MAV pose at t, interpolated between the odometry samples around it (None if too far)."""
        if not self.poses:
            return None
        ts = np.fromiter((x[0] for x in self.poses), float, len(self.poses))
        k = int(np.searchsorted(ts, t))
        tol = self.p.pose_max_age_s
        if k == 0:
            return self.poses[0][1:] if ts[0] - t <= tol else None
        if k == len(ts):
            return self.poses[-1][1:] if t - ts[-1] <= tol else None
        (t0, r0, q0), (t1, r1, q1) = self.poses[k - 1], self.poses[k]
        a = (t - t0) / (t1 - t0)
        if q0 @ q1 < 0:
            q1 = -q1
        return r0 + a * (r1 - r0), quat.normalize((1 - a) * q0 + a * q1)

    def _on_image(self, m: Image) -> None:
        img = image_to_gray(m)
        if img is None or img.shape != (self.p.camera.height, self.p.camera.width):
            self.diag.count("rejected_image")
            return
        t = stamp_to_s(m.header.stamp)
        if self.poses and self.poses[-1][0] < t <= self.poses[-1][0] + self.p.pose_max_age_s:
            # the camera runs ahead of the state estimate: wait for the odometry that brackets the
            # exposure (a pose extrapolated by up to pose_max_age_s is off by degrees in fast turns)
            self.pending.append((t, img))
            while len(self.pending) > 4:
                self.diag.count("image_pose_wait_overflow")
                self._process(*self.pending.popleft())
            return
        self._process(t, img)

    def _process(self, t: float, img: np.ndarray) -> None:
        pose = self.pose_at(t)
        if pose is None:
            self.diag.count("image_without_pose")
            return
        est = self.core.process(t, img, camera_pose(pose[0], pose[1], self.p.camera))
        for k, v in self.core.counters.items():
            self.diag.counters[k] = v
        self.diag.status(0 if est.valid else 1, est.mode)
        self.pub.publish(target_msg(est, s_to_stamp(t)))


def main(argv=None):
    return run_node(TrackerNode, argv)
