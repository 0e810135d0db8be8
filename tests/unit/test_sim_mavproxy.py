"""The emulator answers a real third-party MAVLink client: MAVProxy (tools/requirements.txt).

MAVProxy is the ground station (arms, switches mode, reads attitude and battery); a companion
computer (this test, raw pymavlink) streams SET_ATTITUDE_TARGET, as in the thesis's set-up.
Note: MAVProxy 1.8.75's ``mode OFFBOARD`` is broken for PX4 (pymavlink's px4_map tuple is passed
as a float), so the mode is set with ``long DO_SET_MODE 1 6 0`` — exactly what a GCS sends.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from safemav.sim.core import Plant  # noqa: E402
from safemav.common.frames import q_enu_flu_to_ned_frd  # noqa: E402
from safemav.sim.emulator import EmulatorParams, Px4Emulator  # noqa: E402

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class MavProxy:
    def __init__(self, port: int, tmp: Path):
        exe = str(MAVPROXY) if MAVPROXY.exists() else shutil.which("mavproxy.py")
        assert exe, "mavproxy.py not installed (pip install -r tools/requirements.txt)"
        self.proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--no-state",
             f"--state-basedir={tmp}", "--default-modules=param,arm,mode,cmdlong,battery,misc,link"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            cwd=tmp, env={**os.environ, "MAVLINK20": "1"})
        self.lines: list[str] = []
        self.lock = threading.Lock()
        self.th = threading.Thread(target=self._read, daemon=True)
        self.th.start()

    def _read(self):
        for line in self.proc.stdout:
            with self.lock:
                self.lines.append(line)

    def send(self, cmd: str):
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout=20.0, start=0) -> re.Match:
        rx = re.compile(pattern)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            with self.lock:
                text = "".join(self.lines[start:])
            m = rx.search(text)
            if m:
                return m
            time.sleep(0.05)
        with self.lock:
            tail = "".join(self.lines)[-3000:]
        raise AssertionError(f"MAVProxy never printed /{pattern}/; output:\n{tail}")

    def mark(self) -> int:
        with self.lock:
            return len(self.lines)

    def close(self):
        try:
            self.send("exit")
        except OSError:
            pass
        try:
            self.proc.wait(3)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(3)
        self.proc.stdout.close()
        self.proc.stdin.close()


def test_mavproxy_connects_arms_enters_offboard_and_reads_telemetry(tmp_path):
    port = _free_udp_port()
    plant = Plant()
    # a GCS link: IMU at 50 Hz so a slow (loaded) MAVProxy never overflows its socket buffer
    emu = Px4Emulator(plant, EmulatorParams(max_speed_factor=1.0, lockstep_timeout_s=0.1, imu_rate_hz=50.0),
                      udp=("127.0.0.1", port), bind=("127.0.0.1", 0))
    emu.start()
    # the companion computer's setpoint stream (hover-ish thrust, level, nose east)
    cc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cc.bind(("127.0.0.1", 0))
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    stop = threading.Event()
    q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))

    def stream():
        while not stop.is_set():
            buf = tx.set_attitude_target_encode(0, 1, 1, 0b111, [q[3], q[0], q[1], q[2]], 0, 0, 0, 0.62).pack(tx)
            cc.sendto(buf, ("127.0.0.1", emu.port))
            time.sleep(0.02)

    mp = MavProxy(port, tmp_path)
    th = threading.Thread(target=stream, daemon=True)
    try:
        mp.wait_for(r"Detected vehicle 1:1")
        mp.wait_for(r"Mode POSCTL")
        # OFFBOARD before any setpoint stream: refused
        k = mp.mark()
        mp.send("long DO_SET_MODE 1 6 0")
        mp.wait_for(r"DO_SET_MODE: (DENIED|FAILED)", start=k)
        th.start()
        time.sleep(0.5)
        k = mp.mark()
        mp.send("long DO_SET_MODE 1 6 0")
        mp.wait_for(r"DO_SET_MODE: ACCEPTED", start=k)
        mp.wait_for(r"Mode OFFBOARD", start=k)
        k = mp.mark()
        mp.send("arm throttle")
        mp.wait_for(r"COMPONENT_ARM_DISARM: ACCEPTED", start=k)
        mp.wait_for(r"ARMED", start=k)
        assert emu.fcu.armed and emu.fcu.mode_name == "OFFBOARD"
        time.sleep(1.0)
        k = mp.mark()
        mp.send("status ATTITUDE_QUATERNION")
        m = mp.wait_for(r"ATTITUDE_QUATERNION \{[^}]*q1 : ([-\d.e]+), q2 : ([-\d.e]+), q3 : ([-\d.e]+), "
                        r"q4 : ([-\d.e]+)", start=k)
        qm = np.array([float(x) for x in m.groups()])
        assert abs(np.linalg.norm(qm) - 1) < 1e-3
        assert min(np.abs(qm - [q[3], q[0], q[1], q[2]]).max(), np.abs(qm + [q[3], q[0], q[1], q[2]]).max()) < 0.05
        k = mp.mark()
        mp.send("status BATTERY_STATUS")
        m = mp.wait_for(r"BATTERY_STATUS \{[^}]*voltages : \[(\d+), (\d+), (\d+), (\d+),[^}]*"
                        r"current_battery : (-?\d+)", start=k)
        cells = [int(x) for x in m.groups()[:4]]
        assert 3.3 < sum(cells) / 4000 * 1 < 4.25
        assert sum(cells) / 1000 == __import__("pytest").approx(plant.battery().voltage_v, abs=0.5)
        assert int(m.group(5)) > 300                   # > 3 A: motors are running
        assert emu.stats["garbage"] == 0 and emu.stats["setpoints"] > 20
    except AssertionError as e:
        raise AssertionError(f"{e}\nemulator stats: {emu.stats}") from None
    finally:
        stop.set()
        if th.is_alive():
            th.join(2)
        mp.close()
        emu.stop()
        cc.close()
