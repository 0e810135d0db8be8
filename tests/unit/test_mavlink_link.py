"""MAVLink transport against real pymavlink peers on loopback UDP (no ROS)."""
import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from safemav.mavlink.link import MavLink  # noqa: E402
from safemav_tools.scenario import free_port

mavlink = mavutil.mavlink


class Sink:
    def __init__(self):
        self.msgs, self.errors = [], []
        self.lock = threading.Lock()

    def on_message(self, msg, t):
        with self.lock:
            self.msgs.append(msg)

    def on_error(self, kind, detail):
        with self.lock:
            self.errors.append((kind, detail))

    def types(self):
        with self.lock:
            return [m.get_type() for m in self.msgs]


def wait(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def make_link(url, sink, **kw):
    return MavLink(url, 1, 191, 1, sink.on_message, sink.on_error, **kw)


def test_udpin_receives_sends_heartbeats_and_counts_garbage():
    port = free_port()
    sink = Sink()
    link = make_link(f"udpin:127.0.0.1:{port}", sink, heartbeat_period_s=0.2)
    link.start()
    fcu = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    try:
        fcu.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        assert wait(lambda: "HEARTBEAT" in sink.types())
        # the link now answers the FCU: our heartbeat says onboard computer, MAVLink 2
        hb = fcu.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None and hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 191
        assert hb.get_msgbuf()[0] == 0xFD       # MAVLink 2 magic
        # garbage, a bit-flipped frame, a truncated frame: counted, thread keeps going
        good = fcu.mav.highres_imu_encode(1, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(fcu.mav)
        bad = bytearray(good)
        bad[12] ^= 0x40
        fcu.write(bytes(bad))
        fcu.write(good[:10])        # before the random bytes: random bytes ahead of it may hide its header
        fcu.write(os.urandom(300))
        assert wait(lambda: link.rx_errors >= 1)
        fcu.mav.highres_imu_send(2, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        assert wait(lambda: "HIGHRES_IMU" in sink.types())
        assert any(k == "bad_frame" for k, _ in sink.errors)
        assert any(k == "truncated_frame" for k, _ in sink.errors)   # dropped, did not eat the next frame
        assert link.thread.is_alive()
    finally:
        link.close()
        fcu.close()
    assert not link.thread.is_alive()


def test_garbage_from_another_address_does_not_redirect_the_stream():
    port = free_port()
    sink = Sink()
    link = make_link(f"udpin:127.0.0.1:{port}", sink, heartbeat_period_s=0.1)
    link.start()
    fcu = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.settimeout(0.05)
    try:
        fcu.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        assert fcu.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        # a foreign sender floods the port, even with well-formed frames of another system id
        other = mavutil.mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
        frame = other.heartbeat_encode(6, 8, 0, 0, 0).pack(other)
        for _ in range(20):
            intruder.sendto(os.urandom(64), ("127.0.0.1", port))
            intruder.sendto(frame, ("127.0.0.1", port))
        time.sleep(0.3)
        n_before = link.tx
        got_intruder = 0
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            try:
                intruder.recvfrom(4096)
                got_intruder += 1
            except socket.timeout:
                pass
        assert link.tx > n_before               # we kept sending heartbeats ...
        assert got_intruder == 0                # ... but none went to the intruder
        assert fcu.recv_match(type="HEARTBEAT", blocking=True, timeout=2) is not None
    finally:
        link.close()
        fcu.close()
        intruder.close()


def test_missing_serial_device_is_retried_not_fatal():
    sink = Sink()
    link = make_link("serial:/dev/does-not-exist-safemav:921600", sink, reconnect_period_s=0.2)
    link.start()
    try:
        assert not link.is_open and link.last_open_error
        assert wait(lambda: link.open_failures >= 3)
        assert link.thread.is_alive()
        assert link.send("heartbeat", 18, 8, 0, 0, 4) is False      # nothing to send on
    finally:
        link.close()


def test_udpin_reopens_after_silence_and_hears_the_fcu_again():
    port = free_port()
    sink = Sink()
    link = make_link(f"udpin:127.0.0.1:{port}", sink, reconnect_period_s=0.3, link_timeout_s=0.3)
    link.start()
    try:
        assert wait(lambda: link.reconnects >= 1)       # nobody there: the link keeps reopening
        fcu = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        try:
            def beat():
                fcu.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
                return "HEARTBEAT" in sink.types()
            assert wait(beat)
        finally:
            fcu.close()
    finally:
        link.close()
