"""MAVLink node on a serial URL: a pseudo-terminal stands in for the PixRacer's USB port."""
import os
import threading
import time
import tty

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from safemav.common import topics  # noqa: E402
from safemav.common.rosnode import QOS_STREAM  # noqa: E402
from safemav.mavlink.node import MavlinkNode  # noqa: E402


class PtyFcu:
    """An FCU on the master side of a pty: heartbeat + HIGHRES_IMU out, frames in."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.got = []
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._tx, daemon=True), threading.Thread(target=self._rx, daemon=True)]
        for t in self.threads:
            t.start()

    def _tx(self):
        k = 0
        while not self.stop.is_set():
            try:
                if k % 100 == 0:
                    os.write(self.master, self.mav.heartbeat_encode(13, 12, 1, 3 << 16, 3).pack(self.mav))
                os.write(self.master, self.mav.highres_imu_encode(k * 2500, 0, 0, -9.81, 0.1, 0, 0, 0, 0, 0,
                                                                  0, 0, 0, 0, 0x3F).pack(self.mav))
            except OSError:
                return
            k += 1
            time.sleep(0.0025)

    def _rx(self):
        import select
        while not self.stop.is_set():
            try:
                r, _, _ = select.select([self.master], [], [], 0.05)
                if r:
                    for m in self.rx.parse_buffer(os.read(self.master, 4096)) or []:
                        self.got.append(m)
            except (OSError, ValueError):
                return

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join(2)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def test_serial_url_on_a_pty_and_survival_when_the_device_goes_away(ros):
    fcu = PtyFcu()
    node = ros.add(MavlinkNode(overrides={"url": f"serial:{fcu.path}:921600", "heartbeat_timeout_s": 0.5,
                                          "reconnect_period_s": 0.3}, context=ros.context))
    probe = ros.node("probe")
    imu = []
    probe.create_subscription(Imu, topics.IMU, imu.append, QOS_STREAM)
    try:
        assert ros.spin_until(lambda: node.monitor.connected and len(imu) > 50, 10)
        assert imu[-1].angular_velocity.x == pytest.approx(0.1, abs=1e-6) and imu[-1].linear_acceleration.z > 9.8
        assert ros.spin_until(lambda: any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
                                          for m in list(fcu.got)), 5)
        assert node.fcu_state().mode == "POSCTL"
    finally:
        fcu.close()                      # USB unplugged
    assert ros.spin_until(lambda: not node.monitor.connected, 5)
    assert ros.spin_until(lambda: node.link.open_failures + node.link.reconnects >= 2, 10)
    assert node.link.thread.is_alive()
    n = len(imu)
    ros.spin_for(0.2)
    assert len(imu) == n and node.fcu_state().connected is False

