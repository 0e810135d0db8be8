"""The tracker node over real topics: odometry + rendered camera images in, /target out."""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import TargetState
from sensor_msgs.msg import Image

from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_STREAM, s_to_stamp
from safemav.tracking.node import TrackerNode
from safemav.tracking.render import Renderer, RenderParams, VehicleParams, camera_pose


def test_tracker_node_publishes_the_target_and_survives_bad_inputs(ros):
    node = ros.add(TrackerNode(context=ros.context))
    h = ros.node("tracker_test_helper")
    odom_pub = h.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
    img_pub = h.create_publisher(Image, T.CAMERA_IMAGE, QOS_STREAM)
    got: list[TargetState] = []
    h.create_subscription(TargetState, T.TARGET, got.append, QOS_STREAM)
    assert ros.spin_until(lambda: img_pub.get_subscription_count() > 0 and h.count_publishers(T.TARGET) > 0, 10.0)
    R = Renderer(RenderParams(vehicle=VehicleParams(speed_mps=2.0)), seed=4)
    q_WB = quat.from_yaw(0.3)
    truth = []

    def image(t, r_WB, data=None, encoding="mono8", width=752):
        m = Image()
        m.header.stamp = s_to_stamp(t)
        m.header.frame_id = "camera"
        img = R.render(t, camera_pose(r_WB, q_WB)) if data is None else data
        m.height, m.width, m.encoding, m.step = 480, width, encoding, width
        m.data = img.tobytes()
        return m

    for k in range(30):
        t = 100.0 + 0.05 * k
        tr = R.target(t)
        r_WB = tr["r_WT"] + np.array([0.3, -0.2, 3.0])
        for dt in (-0.01, 0.0, 0.01):           # odometry around the image stamp
            o = Odometry()
            fill_odometry(o, s_to_stamp(t + dt), r_WB, q_WB, tr["v_WT"], np.zeros(3))
            odom_pub.publish(o)
        ros.spin_for(0.01)
        img_pub.publish(image(t, r_WB))
        truth.append((t, tr))
        if k == 10:   # bad inputs: wrong size, unknown encoding, image without a pose
            img_pub.publish(image(t + 0.01, r_WB, data=np.zeros((480, 100), np.uint8), width=100))
            img_pub.publish(image(t + 0.02, r_WB, encoding="32FC1"))
            img_pub.publish(image(t + 5.0, r_WB))
        ros.spin_until(lambda: len(got) >= k + 1, 2.0)
    assert ros.spin_until(lambda: len(got) >= 30, 5.0)
    last = got[-1]
    t_last = last.header.stamp.sec + 1e-9 * last.header.stamp.nanosec
    tr = dict(truth)[min(dict(truth), key=lambda x: abs(x - t_last))]
    r = np.array([last.pose.position.x, last.pose.position.y, last.pose.position.z])
    v = np.array([last.velocity.x, last.velocity.y, last.velocity.z])
    assert last.valid and last.tracked_keypoints >= 8 and last.dim == 9 and len(last.covariance) == 81
    assert np.linalg.norm(r - tr["r_WT"]) < 0.05
    assert np.linalg.norm(v - tr["v_WT"]) < 0.3
    P = np.array(last.covariance).reshape(9, 9)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    c = node.diag.counters
    assert c.get("rejected_image", 0) == 2 and c.get("image_without_pose", 0) == 1
