"""Camera-simulation node (``target``): the ground vehicle with the landing pattern and the MAV's
downward fisheye camera (thesis 3.6, MBZIRC 2017).

* the ground vehicle drives the figure-eight of :mod:`safemav.tracking.vehicle` (``speed``,
  ``arrive_s``, ``seed`` — the simulator's platform contact uses the same function and values);
* from ``/ground_truth/odometry`` (100 Hz, the sim's 10 ms ticks) it renders ``/camera/image``
  (mono8, 752 x 480) at ``camera.rate_hz`` of sim time, at trigger times ``phase_s + k / rate``
  that are not on the IMU's or the sim's tick grid: the MAV pose is interpolated between the two
  ground-truth samples around the trigger time; blur, noise and exposure changes by the renderer;
* ``occlusion.at_s`` / ``occlusion.duration_s`` blank the frames of that window (the pattern hidden);
* ``/ground_truth/target`` (nav_msgs/Odometry, pose of the pattern centre T in W, twist in T) every
  ground-truth tick — for evaluation only, no onboard node may use it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from safemav.common import quat, topics as T
from safemav.common.params import param, section
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_IMAGE, QOS_STREAM, SafemavNode, finite, run_node, s_to_stamp, stamp_to_s

from .render import CameraParams, PatternParams, Renderer, RenderParams, camera_pose
from .vehicle import GroundVehicleParams, vehicle_params

GROUND_TRUTH_TARGET = T.GROUND_TRUTH_TARGET


@dataclass(frozen=True)
class Occlusion:
    at_s: float = param(0.0, lo=0, unit="s", doc="sim time from which the camera sees nothing of the pattern")
    duration_s: float = param(0.0, lo=0, hi=3600, unit="s", doc="how long (0 = never)")
    grey: int = param(110, lo=0, hi=255, doc="the blanked frame's grey level")


@dataclass(frozen=True)
class CameraSimParams(GroundVehicleParams):
    camera: CameraParams = section(CameraParams)
    pattern: PatternParams = section(PatternParams)
    occlusion: Occlusion = section(Occlusion)
    phase_s: float = param(0.0137, lo=0, hi=1, unit="s", assumed=True,
                           doc="first trigger time: the camera is free-running, not synchronised with the IMU")
    exposure_s: float = param(0.006, lo=0.0, hi=0.1, unit="s", assumed=True, doc="motion-blur exposure")
    noise_sigma: float = param(3.0, lo=0.0, hi=50.0, unit="DN", assumed=True, doc="pixel noise std")
    gain_var: float = param(0.25, lo=0.0, hi=0.9, assumed=True, doc="relative exposure gain swing")
    offset_var: float = param(15.0, lo=0.0, hi=100.0, unit="DN", assumed=True, doc="brightness offset swing")
    max_gap_s: float = param(0.1, gt=0, hi=10, unit="s", assumed=True,
                             doc="ground-truth samples further apart than this are not interpolated")

    def render_params(self) -> RenderParams:
        return RenderParams(camera=self.camera, pattern=self.pattern, vehicle=vehicle_params(self),
                            exposure_s=self.exposure_s, noise_sigma=self.noise_sigma, gain_var=self.gain_var,
                            offset_var=self.offset_var)


def image_msg(img: np.ndarray, stamp, frame: str = "camera") -> Image:
    m = Image()
    m.header.stamp = stamp
    m.header.frame_id = frame
    m.height, m.width = int(img.shape[0]), int(img.shape[1])
    m.encoding = "mono8"
    m.is_bigendian = 0
    m.step = int(img.shape[1])
    m.data = np.ascontiguousarray(img, np.uint8).tobytes()
    return m


class CameraSimNode(SafemavNode):
    schema = CameraSimParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("target", overrides=overrides, **kwargs)
        p = self.p
        self.renderer = Renderer(p.render_params(), seed=p.seed)
        self.dt = 1.0 / p.camera.rate_hz
        self.next_t = p.phase_s
        self.last = None        # (t, r_WB, q_WB)
        self.img_pub = self.create_publisher(Image, T.CAMERA_IMAGE, QOS_IMAGE)
        self.truth_pub = self.create_publisher(Odometry, GROUND_TRUTH_TARGET, QOS_STREAM)
        self.create_subscription(Odometry, T.GROUND_TRUTH, self._on_truth, QOS_STREAM)
        self._odom = Odometry()
        self._odom.header.frame_id = T.WORLD_FRAME
        self._odom.child_frame_id = "target"
        self.diag.set("speed_mps", p.speed)
        self.diag.status(0, f"ground vehicle at {p.speed:g} m/s, camera {p.camera.rate_hz:g} Hz")

    def _on_truth(self, m: Odometry) -> None:
        po, q = m.pose.pose.position, m.pose.pose.orientation
        r, qq = np.array([po.x, po.y, po.z]), np.array([q.x, q.y, q.z, q.w])
        t = stamp_to_s(m.header.stamp)
        if not finite(r, qq, [t]) or abs(np.linalg.norm(qq) - 1.0) > 1e-2:
            self.diag.count("rejected_truth")
            return
        if self.last is not None and t <= self.last[0]:
            self.diag.count("stale_truth")
            return
        qq = qq / np.linalg.norm(qq)
        tr = self.renderer.target(t)
        fill_odometry(self._odom, m.header.stamp, tr["r_WT"], tr["q_WT"], tr["v_WT"], [0.0, 0.0, tr["yaw_rate"]])
        self.truth_pub.publish(self._odom)
        prev = self.last
        self.last = (t, r, qq)
        if self.next_t < t - self.p.max_gap_s:          # start-up / a long gap: resume on the grid
            self.next_t += np.ceil((t - self.p.max_gap_s - self.next_t) / self.dt) * self.dt
        while self.next_t <= t:
            tk = self.next_t
            self.next_t += self.dt
            if prev is None or t - prev[0] > self.p.max_gap_s or tk < prev[0]:
                self.diag.count("frames_without_pose")
                continue
            a = (tk - prev[0]) / (t - prev[0])
            q1 = qq if prev[2] @ qq >= 0 else -qq
            r_k = prev[1] + a * (r - prev[1])
            q_k = quat.normalize((1 - a) * prev[2] + a * q1)
            self._frame(tk, r_k, q_k)

    def _frame(self, t: float, r_WB, q_WB) -> None:
        p = self.p
        occ = p.occlusion
        if occ.duration_s > 0 and occ.at_s <= t < occ.at_s + occ.duration_s:
            img = np.full((p.camera.height, p.camera.width), occ.grey, np.uint8)
            self.diag.count("occluded_frames")
        else:
            img = self.renderer.render(t, camera_pose(r_WB, q_WB, p.camera))
        self.img_pub.publish(image_msg(img, s_to_stamp(t)))
        self.diag.count("frames")


def main(argv=None):
    return run_node(CameraSimNode, argv)
