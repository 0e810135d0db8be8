"""MAVLink node through a real third-party MAVLink peer: MAVProxy (mavproxy==1.8.75) as a relay.

    PX4-like peer --udp--> MAVProxy (--master udpin:A, --out udpout:B) --udp--> MAVLink node (udpin:B)

This is how a companion computer often sits behind a GCS router; MAVProxy re-frames and routes
every message (and adds its own GCS heartbeats and requests), so the node must work with a
real router between it and the FCU, not only with our own peer.
"""
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from safemav_interfaces.msg import AttitudeThrust
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import Imu

from safemav.common import quat as Q
from safemav.common import topics
from safemav.common.rosnode import QOS_STREAM
from safemav.mavlink import core as C
from safemav.mavlink.node import MavlinkNode
from safemav.mavlink.peer import Px4LikePeer
from safemav_tools.scenario import free_port


MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


@pytest.fixture
def mavproxy(tmp_path):
    exe = str(MAVPROXY) if MAVPROXY.exists() else shutil.which("mavproxy.py")
    assert exe, "mavproxy.py not installed (pip install -r tools/requirements.txt)"
    a, b = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, exe, f"--master=udpin:127.0.0.1:{a}", f"--out=udpout:127.0.0.1:{b}", "--daemon",
         "--no-state", f"--state-basedir={tmp_path}", "--default-modules=link"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "MAVLINK20": "1"})
    lines = []
    th = threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True)
    th.start()
    try:
        yield a, b, lines
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_imu_arm_and_attitude_setpoints_through_mavproxy(ros, mavproxy):
    a, b, lines = mavproxy
    node = ros.add(MavlinkNode(overrides={"url": f"udpin:127.0.0.1:{b}", "command_timeout_s": 0.5,
                                          "voltage_filter_tau_s": 0.0}, context=ros.context))
    q_nf = Q.from_euler(-0.2, 0.1, 2.0)
    peer = Px4LikePeer(f"udpout:127.0.0.1:{a}", q_ned_frd=[q_nf[3], q_nf[0], q_nf[1], q_nf[2]],
                       gyro_frd=[0.3, -0.1, 0.2]).start()
    probe = ros.node("probe")
    imu = []
    probe.create_subscription(Imu, topics.IMU, imu.append, QOS_STREAM)
    pub = probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
    try:
        assert ros.spin_until(lambda: node.monitor.connected and len(imu) > 100, 30), "".join(lines)[-2000:]
        m = imu[-1]
        expect = C.q_enu_flu_from_px4([q_nf[3], q_nf[0], q_nf[1], q_nf[2]])
        got = np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
        assert Q.angle_between(got, expect) < 1e-5
        assert (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) == pytest.approx((0.3, 0.1, -0.2), abs=1e-6)
        # setpoints and commands travel back through MAVProxy to the FCU
        q_wb = Q.from_yaw(0.4)

        def send():
            s = AttitudeThrust()
            s.header.stamp = probe.get_clock().now().to_msg()
            s.q_wb.x, s.q_wb.y, s.q_wb.z, s.q_wb.w = (float(v) for v in q_wb)
            s.thrust_n = 19.0
            pub.publish(s)
        probe.create_timer(0.02, send)
        assert ros.spin_until(lambda: len(peer.snapshot("attitude_targets")) > 5, 10)
        cli = probe.create_client(Arm, topics.SRV_ARM)
        res = ros.call(cli, Arm.Request(arm=True), 15)
        assert res.success, res.message
        assert peer.state.armed and peer.mode == "OFFBOARD"
        t = peer.snapshot("attitude_targets")[-1].msg
        assert np.allclose(t.q, C.px4_q_from_enu_flu(q_wb), atol=1e-6)
        v = node.voltage.get(time.monotonic())[0]
        assert t.thrust == pytest.approx(C.collective_thrust_command(19.0, v, node.p.vehicle)[0], abs=1e-6)
        assert node.fcu_state().connected and node.fcu_state().rx_errors == 0
    finally:
        peer.close()
