"""MAVLink 2 transport over pymavlink: connection, receive thread, heartbeat, reconnect, locked sends.

No rclpy.  The receive thread calls ``on_message(msg, t_rx_mono)`` for every decoded message and
``on_error(kind, detail)`` for every malformed frame (CRC failure, unknown id, garbage bytes) or I/O
error; the callbacks must be quick and thread-safe (the node only enqueues).

For ``udpin`` the peer address is learned only from well-formed frames of the target system, so
garbage or foreign datagrams arriving on the port cannot redirect or copy our outgoing stream
(pymavlink's own server-mode ``mavudp`` sends to every address it ever heard from).
"""
from __future__ import annotations

import errno
import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from .core import parse_url  # noqa: E402

mavlink = mavutil.mavlink


class _Udp(mavutil.mavudp):
    """mavudp with two fixes for a flight link.

    * Server mode (udpin) replies only to one *trusted* peer, set by the link from well-formed frames
      of the target system; pymavlink 2.4.50 sends to every address that ever sent a datagram.
    * A frame never spans two datagrams, so a partial frame left in the parser when a new datagram
      arrives is garbage: it is dropped (counted) instead of swallowing the next good frame.
    """

    trusted_address = None
    last_sender = None
    partial_drops = 0

    def recv(self, n=None):
        try:
            data, addr = self.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except socket.error as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        self.last_sender = addr
        mav = self.mav
        if 0 < mav.buf_len() < mav.expected_length:
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self.partial_drops += 1
        if not self.udp_server and self.broadcast:
            self.last_address = addr
        return data

    def recv_next(self, timeout: float):
        """The next message: one still in the last datagram, else the first of the next one (waits up
        to ``timeout`` s; None when nothing came). pymavlink's ``recv_match`` polls: select(), then a
        non-blocking read that raises EAGAIN once per message, in Python; this blocks in the socket's
        own wait, about a sixth less CPU per message here (issue 18: the receive thread wakes ~500
        times a second)."""
        mav = self.mav
        m = mav.parse_char(b"")
        if m is None:
            if self.port.gettimeout() != timeout:
                self.port.settimeout(timeout)
            try:
                data = self.recv()
            except TimeoutError:
                return None
            if not data:
                return None
            if self.first_byte:
                self.auto_mavlink_version(data)
            m = mav.parse_char(data)
        if m is not None:
            self.post_message(m)
        return m

    def write(self, buf):
        if not self.udp_server:
            return super().write(buf)
        addr = self.trusted_address
        if addr is None:
            return
        try:
            self.port.sendto(buf, addr)
        except OSError:
            pass


def open_connection(url: str, source_system: int, source_component: int):
    """Our URL → an open pymavlink connection (MAVLink 2)."""
    scheme, device, baud = parse_url(url)
    if scheme in ("udpin", "udpout"):
        conn = _Udp(device.split(":", 1)[1], input=(scheme == "udpin"), source_system=source_system,
                    source_component=source_component, use_native=False)
    elif scheme == "serial":
        conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                          source_component=source_component, autoreconnect=False)
    else:
        conn = mavutil.mavlink_connection(device, source_system=source_system,
                                          source_component=source_component)
    if isinstance(conn, _Udp):
        try:   # room for bursts while the receive thread is descheduled (400 Hz IMU + everything else)
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
    conn.mav.robust_parsing = True
    return conn


class MavLink:
    """One MAVLink connection with its receive/heartbeat thread."""

    def __init__(self, url: str, source_system: int, source_component: int, target_system: int,
                 on_message, on_error, heartbeat_period_s: float = 1.0, reconnect_period_s: float = 2.0,
                 link_timeout_s: float = 2.0):
        self.url = url
        self.source_system, self.source_component = source_system, source_component
        self.target_system = target_system
        self.on_message, self.on_error = on_message, on_error
        self.heartbeat_period = heartbeat_period_s
        self.reconnect_period = reconnect_period_s
        self.link_timeout = link_timeout_s
        self.conn = None
        self.lock = threading.Lock()          # around every send and around swapping the connection
        self.stop_event = threading.Event()
        self.thread: threading.Thread | None = None
        self.rx = self.rx_errors = self.tx = self.reconnects = self.open_failures = 0
        self.t_last_target_rx = None          # monotonic time of the last frame from the target
        self.t_open = 0.0
        self.t_heartbeat_sent = 0.0
        self.last_open_error = ""
        self.reconnect_requested = False
        self._partial_drops_seen = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._open()
        self.thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout=2.0)
        with self.lock:
            self._close_conn()

    def _open(self) -> bool:
        with self.lock:
            self._close_conn()
            self.t_open = time.monotonic()
            try:
                self.conn = open_connection(self.url, self.source_system, self.source_component)
                self._partial_drops_seen = 0
                self.last_open_error = ""
                return True
            except Exception as e:   # serial device absent, port in use, ...
                self.conn = None
                self.open_failures += 1
                self.last_open_error = f"{type(e).__name__}: {e}"
                return False

    def _close_conn(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None

    def request_reconnect(self) -> None:
        self.reconnect_requested = True

    @property
    def is_open(self) -> bool:
        return self.conn is not None

    # ------------------------------------------------------------------ sending
    def send(self, name: str, *args) -> bool:
        """``send("set_attitude_target", ...)`` → ``conn.mav.set_attitude_target_send(...)`` under the lock."""
        with self.lock:
            conn = self.conn
            if conn is None:
                return False
            try:
                getattr(conn.mav, name + "_send")(*args)
            except Exception as e:
                self.on_error("send", f"{name}: {type(e).__name__}: {e}")
                return False
            self.tx += 1
            return True

    def send_heartbeat(self) -> bool:
        return self.send("heartbeat", mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                         0, 0, mavlink.MAV_STATE_ACTIVE)

    # ------------------------------------------------------------------ receive thread
    def _run(self) -> None:
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now - self.t_heartbeat_sent >= self.heartbeat_period:
                self.t_heartbeat_sent = now
                self.send_heartbeat()
            if self._should_reconnect(now):
                self.reconnect_requested = False
                if self._open():
                    self.reconnects += 1
            conn = self.conn
            if conn is None:
                self.stop_event.wait(0.05)
                continue
            try:
                msg = (conn.recv_next(0.02) if isinstance(conn, _Udp)
                       else conn.recv_match(blocking=True, timeout=0.02))
            except Exception as e:   # I/O error (serial unplugged, socket closed): reopen later
                self.rx_errors += 1
                self.on_error("io", f"{type(e).__name__}: {e}")
                self.stop_event.wait(0.05)
                self.request_reconnect()
                continue
            drops = getattr(conn, "partial_drops", 0)
            if drops != self._partial_drops_seen:
                self.rx_errors += drops - self._partial_drops_seen
                self._partial_drops_seen = drops
                self.on_error("truncated_frame", "partial frame at the end of a datagram")
            if msg is None:
                continue
            self._handle(conn, msg)

    def _should_reconnect(self, now: float) -> bool:
        if now - self.t_open < self.reconnect_period:
            return False
        if self.conn is None or self.reconnect_requested:
            return True                   # no socket yet, or an I/O error on it
        if self.url.startswith("udpout:"):
            # UDP has no connection to lose, and a new socket means a new source port that the FCU has
            # never heard of (its replies would go to the old one): keep the socket, keep sending
            return False
        last = self.t_last_target_rx
        return last is None or now - last > max(self.link_timeout, self.reconnect_period)

    def _handle(self, conn, msg) -> None:
        t = time.monotonic()
        try:
            mtype = msg.get_type()
        except Exception:
            mtype = "BAD_DATA"
        if mtype == "BAD_DATA":
            self.rx_errors += 1
            reason = getattr(msg, "reason", "")
            self.on_error("bad_frame", str(reason)[:120])
            return
        self.rx += 1
        try:
            from_target = msg.get_srcSystem() == self.target_system
        except Exception:
            from_target = False
        if from_target:
            if isinstance(conn, _Udp) and conn.udp_server:
                sender = conn.last_sender
                # sticky: switch peers only when the trusted one has been silent for a link timeout
                if conn.trusted_address is None or sender == conn.trusted_address or \
                        self.t_last_target_rx is None or t - self.t_last_target_rx > self.link_timeout:
                    conn.trusted_address = sender
                    self.t_last_target_rx = t
            else:
                self.t_last_target_rx = t
        try:
            self.on_message(msg, t)
        except Exception as e:   # never let a consumer bug stop the receive thread
            self.on_error("handler", f"{mtype}: {type(e).__name__}: {e}")
