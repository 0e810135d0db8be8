"""PixRacer emulator: PX4 offboard rules, lockstep, pass-through, robustness, hover."""
from __future__ import annotations

import dataclasses
import math
import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from safemav.common import quat  # noqa: E402
from safemav.sim.core import Plant  # noqa: E402
from safemav.common.frames import enu_to_ned, q_enu_flu_to_ned_frd  # noqa: E402
from safemav.sim.emulator import EmulatorParams, Px4Emulator  # noqa: E402
from safemav.sim.px4 import MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL, SUB_LAND  # noqa: E402


# ---------------------------------------------------------------- a raw MAVLink client

class Client:
    """Minimal offboard computer: a UDP socket + pymavlink codec, with a receive thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.emu_addr = None
        self.mav = mavlink.MAVLink(self, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.msgs: dict[str, list] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._loop, daemon=True)
        self.th.start()

    def write(self, buf):
        if self.emu_addr:
            self.sock.sendto(buf, self.emu_addr)

    def _loop(self):
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            for m in self.rx.parse_buffer(data) or []:
                with self.lock:
                    self.msgs.setdefault(m.get_type(), []).append(m)

    def last(self, typ):
        with self.lock:
            lst = self.msgs.get(typ)
            return lst[-1] if lst else None

    def wait(self, typ, pred=lambda m: True, timeout=10.0):
        t0 = time.monotonic()
        seen = 0
        while time.monotonic() - t0 < timeout:
            with self.lock:
                lst = list(self.msgs.get(typ, []))
            for m in lst[seen:]:
                if pred(m):
                    return m
            seen = len(lst)
            time.sleep(0.005)
        raise AssertionError(f"no {typ} matching within {timeout}s")

    def clear(self, typ):
        with self.lock:
            self.msgs.pop(typ, None)

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.clear("COMMAND_ACK")
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd)

    def close(self):
        self.stop.set()
        self.th.join(2)
        self.sock.close()


class Streamer:
    def __init__(self, client: Client, rate_hz=50.0, kind="attitude", thrust=0.0, motors=None):
        self.c, self.dt, self.kind, self.thrust, self.motors = client, 1.0 / rate_hz, kind, thrust, motors
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._loop, daemon=True)
        self.n = 0

    def _loop(self):
        while not self.stop.is_set():
            if self.kind == "attitude":
                q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))
                self.c.mav.set_attitude_target_send(0, 1, 1, 0b00000111, [q[3], q[0], q[1], q[2]],
                                                    0, 0, 0, self.thrust)
            else:
                ctl = list(self.motors) + [0.0, 0.0]
                self.c.mav.set_actuator_control_target_send(0, 0, 1, 1, ctl)
            self.n += 1
            time.sleep(self.dt)

    def __enter__(self):
        self.th.start()
        return self

    def __exit__(self, *a):
        self.stop.set()
        self.th.join(2)


@pytest.fixture
def link():
    client = Client()
    plant = Plant()
    ticks = []
    emu = Px4Emulator(plant, EmulatorParams(max_speed_factor=4.0, lockstep_timeout_s=0.02),
                      udp=("127.0.0.1", client.port), bind=("127.0.0.1", 0),
                      on_tick=lambda info: ticks.append(info))
    client.emu_addr = ("127.0.0.1", emu.port)
    emu.start()
    yield client, emu, ticks
    emu.stop()
    client.close()
    assert emu._sock.fileno() == -1          # socket closed, no leak


def test_heartbeat_identity_and_imu_frames(link):
    client, emu, _ = link
    hb = client.wait("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_HEXAROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.custom_mode >> 16) & 0xFF == MAIN_POSCTL
    imu = client.wait("HIGHRES_IMU")
    assert imu.zacc == pytest.approx(-9.81, abs=0.5)        # FRD: resting specific force points up = -z
    att = client.wait("ATTITUDE_QUATERNION")
    assert [att.q1, att.q4] == pytest.approx([math.sqrt(0.5), math.sqrt(0.5)], abs=1e-3)
    bat = client.wait("BATTERY_STATUS")
    assert sum(v for v in bat.voltages if v != 65535) / 1000 == pytest.approx(emu.plant.battery().voltage_v, abs=0.3)
    client.wait("SYS_STATUS")
    # IMU at 400 Hz of sim time: count stamps in a 0.5 s window of sim time
    t0 = client.wait("HIGHRES_IMU").time_usec
    client.wait("HIGHRES_IMU", lambda m: m.time_usec > t0 + 600_000)
    with client.lock:
        stamps = [m.time_usec for m in client.msgs["HIGHRES_IMU"] if t0 < m.time_usec <= t0 + 500_000]
    assert 195 <= len(stamps) <= 201
    assert np.all(np.diff(stamps) > 0)


def test_px4_offboard_rules_and_failsafe(link):
    client, emu, ticks = link
    client.wait("HEARTBEAT")
    # OFFBOARD without a stream is refused
    ack = client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    # arming on the ground is allowed, disarming too
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mavlink.MAV_RESULT_ACCEPTED
    with Streamer(client, 50.0, thrust=0.75):
        time.sleep(0.3)
        ack = client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
        client.clear("HEARTBEAT")
        client.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                    and (m.custom_mode >> 16) & 0xFF == MAIN_OFFBOARD)
        client.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.0, timeout=20)   # climbing (NED z up = -)
        # in the air: disarm is refused
        assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mavlink.MAV_RESULT_DENIED
    # stream stopped: within 0.5 s (+1 tick) leave OFFBOARD and land
    client.wait("STATUSTEXT", lambda m: "offboard lost" in m.text, timeout=10)
    hb = client.wait("HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == MAIN_AUTO
                     and (m.custom_mode >> 24) & 0xFF == SUB_LAND)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    t_fs = next(i.t for i in ticks if i.mode == "LAND")
    t_last = emu.fcu.setpoint.t                          # sim time of the last setpoint received
    assert 0.5 <= t_fs - t_last <= 0.5 + 0.021           # COM_OF_LOSS_T, to the 10 ms tick
    assert emu.stats["lockstep_timeouts"] > 0
    # lands and disarms by itself
    client.clear("HEARTBEAT")
    client.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
    assert emu.plant.state.on_ground and not emu.plant.state.crashed


def _arm_in_offboard(client):
    """OFFBOARD, then arm, both ACCEPTED, and wait for the armed heartbeat (a setpoint stream must run)."""
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0).result == 0
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    client.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_lockstep_advances_one_tick_per_setpoint(link):
    client, emu, ticks = link
    emu.p = dataclasses.replace(emu.p, lockstep_timeout_s=0.3)   # slower than the 25 ms stream period
    client.wait("HEARTBEAT")
    with Streamer(client, 40.0, thrust=0.0):
        time.sleep(0.3)
        _arm_in_offboard(client)
        time.sleep(0.2)
        n0, k0, to0 = emu.stats["setpoints"], emu.stats["ticks"], emu.stats["lockstep_timeouts"]
        time.sleep(1.5)
        n1, k1, to1 = emu.stats["setpoints"], emu.stats["ticks"], emu.stats["lockstep_timeouts"]
    assert n1 - n0 > 30
    assert to1 == to0                                  # the stream kept up: no timeouts
    assert abs((k1 - k0) - (n1 - n0)) <= 2             # one 10 ms tick per setpoint


def test_actuator_passthrough_and_reversal(link):
    client, emu, ticks = link
    client.wait("HEARTBEAT")
    motors = [0.3, -0.4, 0.3, 0.35, 0.3, 0.2]
    with Streamer(client, 50.0, kind="actuator", motors=motors):
        time.sleep(0.3)
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0).result == 0
        assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        time.sleep(1.0)
        info = ticks[-1]
    np.testing.assert_allclose(info.motor_cmd, motors)
    assert info.truth.omega[1] < -100 and info.truth.f[1] < 0     # reversed motor
    assert np.all(info.truth.omega[[0, 2, 3, 4, 5]] > 100)


def test_garbage_is_counted_and_ignored(link):
    client, emu, _ = link
    client.wait("HEARTBEAT")
    rng = np.random.default_rng(0)
    for k in range(60):
        blob = rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        if k % 3 == 0:
            blob = b"\xfd" + blob                        # looks like a MAVLink 2 start
        client.sock.sendto(blob, client.emu_addr)
    # a well-formed message inside a datagram with a corrupted one
    time.sleep(0.3)
    assert emu.stats["garbage"] >= 30
    assert emu._thread is not None and emu._thread.is_alive()
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    sys_status = client.wait("SYS_STATUS", lambda m: m.errors_comm >= 30)
    assert sys_status.errors_comm >= 30


def test_unsupported_command_and_wrong_target():
    plant = Plant()
    emu = Px4Emulator(plant, udp=None, bind=None)
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = tx.command_long_encode(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    emu.handle_datagram(buf)
    assert not emu.fcu.armed                               # addressed to system 7
    buf = tx.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    emu.handle_datagram(buf)
    assert emu.fcu.armed
    # NaN attitude setpoint rejected
    buf = tx.set_attitude_target_encode(0, 1, 1, 7, [float("nan"), 0, 0, 0], 0, 0, 0, 0.5).pack(tx)
    emu.handle_datagram(buf)
    assert emu.stats["rejected"] == 1 and emu.stats["setpoints"] == 0


def test_standalone_main_runs_and_closes(capsys):
    from safemav.sim.emulator import main
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.settimeout(5)
    rc = main(["--udp", f"127.0.0.1:{port}", "--bind", "127.0.0.1:0", "--duration", "1.0", "--speed-factor", "0"])
    assert rc == 0
    data, _ = s.recvfrom(65535)
    s.close()
    assert data[0] == 0xFD                                   # MAVLink 2 frame
    out = capsys.readouterr().out
    assert '"ticks": 100' in out


def test_failing_tick_hook_does_not_stop_the_emulator():
    def bad(info):
        raise RuntimeError("subscriber bug")
    emu = Px4Emulator(Plant(), udp=None, bind=None, on_tick=bad)
    for _ in range(20):
        emu.tick()
    assert emu.stats["on_tick_errors"] == 20 and emu.t == pytest.approx(0.2)


def test_position_target_in_ned_flies_to_the_enu_point():
    plant = Plant()
    emu = Px4Emulator(plant, udp=None, bind=None)
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mask = 0b0000_1001_1111_1000                   # position + yaw only (vel, acc, yaw rate ignored)

    def sp():
        return tx.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                       1.0, 2.0, -1.5, 0, 0, 0, 0, 0, 0, 0.0, 0).pack(tx)
    for _ in range(10):
        emu.handle_datagram(sp())
        emu.tick()
    arm = tx.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    mode = tx.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MAIN_OFFBOARD, 0, 0, 0, 0, 0).pack(tx)
    emu.handle_datagram(mode)
    emu.handle_datagram(arm)
    assert emu.fcu.armed and emu.fcu.mode_name == "OFFBOARD"
    while plant.t < 10.0:
        emu.handle_datagram(sp())
        emu.tick()
    s = plant.state
    np.testing.assert_allclose(s.r_WB, [2.0, 1.0, 1.5], atol=0.05)   # NED (1, 2, -1.5) = ENU (2, 1, 1.5)
    assert quat.yaw(s.q_WB) == pytest.approx(math.pi / 2, abs=0.05)  # NED yaw 0 (north) = ENU yaw 90 deg


def _lockstep_run(seed: int) -> tuple[np.ndarray, dict]:
    """Closed loop over UDP in lockstep: a client answers every tick (from the tick hook, as the
    sim node's /clock would trigger the graph) with an attitude/thrust setpoint stamped with the
    tick time.  Returns the trajectory and the emulator's stats."""
    from safemav.sim.schema import PlantParams
    pp = PlantParams()
    pp = dataclasses.replace(pp, wind=dataclasses.replace(pp.wind, gust_sigma_mps=(0.5, 0.5, 0.2)))
    plant = Plant(plant=pp, seed=seed)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    traj = []
    emu = None

    def on_tick(info):
        r, v = info.truth.r_WB, info.truth.v_WB
        thrust = float(np.clip(0.52 + 0.15 * (1.0 - r[2]) - 0.1 * v[2], 0.0, 0.9))
        q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))
        buf = tx.set_attitude_target_encode(int(round(info.t * 1000)), 1, 1, 0b111, [q[3], q[0], q[1], q[2]],
                                            0, 0, 0, thrust).pack(tx)
        sock.sendto(buf, ("127.0.0.1", emu.port))
        traj.append(np.r_[info.t, r, info.truth.omega])

    emu = Px4Emulator(plant, EmulatorParams(max_speed_factor=0.0, lockstep_timeout_s=1.0),
                      udp=("127.0.0.1", sock.getsockname()[1]), bind=("127.0.0.1", 0), on_tick=on_tick)
    try:
        emu.run(until_t=0.2)                       # stream established before the mode switch
        emu.handle_message(tx.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MAIN_OFFBOARD,
                                                  0, 0, 0, 0, 0))
        emu.handle_message(tx.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                  0, 0, 0, 0, 0, 0))
        assert emu.fcu.armed and emu.fcu.mode_name == "OFFBOARD"
        emu.run(until_t=4.0)
    finally:
        emu.close()
        sock.close()
    return np.array(traj), dict(emu.stats)


def test_lockstep_closed_loop_is_deterministic_for_a_seed():
    a, sa = _lockstep_run(5)
    b, sb = _lockstep_run(5)
    c, _ = _lockstep_run(6)
    assert sa["lockstep_timeouts"] == 0 and sb["lockstep_timeouts"] == 0
    assert a.shape == b.shape and np.array_equal(a, b)
    assert a[-1, 3] > 0.7                                # it did take off under the client's control
    assert not np.array_equal(a, c)


def test_every_command_is_acked_nan_parameters_are_not_set_and_errors_say_why(link):
    """MAVSDK sends unused COMMAND_LONG parameters as NaN (PX4's "not set"): arm and disarm must be
    answered; COMMAND_INT too; a handler error is an ACK with MAV_RESULT_FAILED and a STATUSTEXT."""
    c, emu, _ = link
    nan = float("nan")
    c.clear("COMMAND_ACK")
    c.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, nan, nan, nan, nan, nan, nan)
    ack = c.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED)
    c.clear("COMMAND_ACK")
    c.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 1.0, MAIN_AUTO, nan, nan, 0, 0, nan)
    ack = c.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED)
    ack = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, nan)            # which message: not set
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED

    def broken(*a, **k):                                            # a bug in the flight stack
        raise ZeroDivisionError("boom")
    emu.fcu.request_arm = broken
    c.clear("STATUSTEXT")
    ack = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    text = c.wait("STATUSTEXT", lambda m: "failed" in m.text)
    assert "ZeroDivisionError" in text.text and emu.stats["command_errors"] == 1


# ---------------------------------------------------------------- PX4's rules toward third-party peers (issue 23)

def _offline():
    """An emulator without sockets: handle_datagram in, everything it sends captured and decoded."""
    emu = Px4Emulator(Plant(), udp=None, bind=None)
    out = []
    rx = mavlink.MAVLink(None)
    emu._send_raw = lambda buf: out.extend(rx.parse_buffer(buf) or [])
    tx = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    return emu, tx, out


def _of(out, typ):
    return [m for m in out if m.get_type() == typ]


def test_offboard_entry_after_one_setpoint_even_when_the_mode_command_comes_first():
    emu, tx, out = _offline()
    nan = float("nan")
    q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))
    att = tx.set_attitude_target_encode(0, 1, 1, 7, [q[3], q[0], q[1], q[2]], 0, 0, 0, 0.0).pack(tx)
    mode = tx.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129, MAIN_OFFBOARD, nan, nan, nan, nan,
                                  nan).pack(tx)
    emu.handle_datagram(att)                    # one setpoint, then the switch: accepted (PX4 commander)
    emu.handle_datagram(mode)
    assert _of(out, "COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_ACCEPTED and emu.fcu.mode_name == "OFFBOARD"
    emu2, tx2, out2 = _offline()
    emu2.handle_datagram(mode)                  # the command overtook the setpoint on the wire (MAVSDK)
    assert not _of(out2, "COMMAND_ACK")         # decided in the next tick, as PX4's commander cycle
    emu2.handle_datagram(att)
    emu2.tick()
    assert _of(out2, "COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_ACCEPTED
    emu3, tx3, out3 = _offline()
    emu3.handle_datagram(mode)                  # and no setpoint at all: DENIED with PX4's reason
    emu3.tick()
    assert _of(out3, "COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_DENIED
    assert any("Offboard denied" in m.text for m in _of(out3, "STATUSTEXT"))


def test_sys_status_prearm_bits_failure_injection_and_the_arming_refusal():
    emu, tx, out = _offline()
    nan = float("nan")

    def cmd(c, *p):
        p = list(p) + [nan] * (7 - len(p))
        emu.handle_datagram(tx.command_long_encode(1, 1, c, 0, *p).pack(tx))
        return [m for m in out if m.get_type() == "COMMAND_ACK" and m.command == c][-1].result
    emu._send_sys_status()
    s = _of(out, "SYS_STATUS")[-1]
    assert s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK     # armable (PX4: health only)
    assert s.onboard_control_sensors_health & s.onboard_control_sensors_present == s.onboard_control_sensors_present
    assert s.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    assert not s.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert cmd(mavlink.MAV_CMD_INJECT_FAILURE, 0, 1, 0) == mavlink.MAV_RESULT_DENIED   # SYS_FAILURE_EN = 0
    emu._params["SYS_FAILURE_EN"] = (1.0, mavlink.MAV_PARAM_TYPE_INT32)
    assert cmd(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_TYPE_OFF, 0) == 0
    s = _of(out, "SYS_STATUS")[-1]
    assert not s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert not s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_DENIED and not emu.fcu.armed
    assert _of(out, "STATUSTEXT")[-1].text == "Preflight Fail: Gyro Sensor 0 missing"
    assert cmd(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_TYPE_OK, 0) == 0
    assert _of(out, "SYS_STATUS")[-1].onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED and emu.fcu.armed


def test_onboard_link_streams_message_intervals_and_identity():
    emu, tx, out = _offline()
    for _ in range(100):                         # 1 s of sim time
        emu.tick()
    n = {k: len(_of(out, k)) for k in ("HIGHRES_IMU", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                         "ODOMETRY", "GLOBAL_POSITION_INT", "ALTITUDE", "EXTENDED_SYS_STATE",
                                         "SYS_STATUS", "BATTERY_STATUS", "HOME_POSITION", "HEARTBEAT",
                                         "SCALED_IMU", "RAW_IMU")}
    assert n["HIGHRES_IMU"] == pytest.approx(400, abs=2) and n["ATTITUDE"] == pytest.approx(50, abs=1)
    assert n["ODOMETRY"] == pytest.approx(30, abs=1) and n["LOCAL_POSITION_NED"] == pytest.approx(30, abs=1)
    assert n["GLOBAL_POSITION_INT"] == pytest.approx(50, abs=1) and n["SYS_STATUS"] == pytest.approx(5, abs=1)
    assert n["HOME_POSITION"] >= 1 and n["EXTENDED_SYS_STATE"] >= 4 and n["BATTERY_STATUS"] >= 2
    assert n["SCALED_IMU"] == 0 and n["RAW_IMU"] == 0                   # off on PX4's onboard link
    odo, truth = _of(out, "ODOMETRY")[-1], emu.plant.state
    assert (odo.x, odo.y, odo.z) == pytest.approx(tuple(enu_to_ned(truth.r_WB)), abs=1e-6)
    assert odo.frame_id == mavlink.MAV_FRAME_LOCAL_NED and odo.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    g = _of(out, "GLOBAL_POSITION_INT")[-1]
    assert g.lat == pytest.approx(emu.p.home_lat_deg * 1e7, abs=2e3) and g.relative_alt == 0

    def cmd(c, *p):
        p = list(p) + [0.0] * (7 - len(p))
        emu.handle_datagram(tx.command_long_encode(1, 1, c, 0, *p).pack(tx))
        return [m for m in out if m.get_type() == "COMMAND_ACK" and m.command == c][-1].result
    assert cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SCALED_IMU, 1e6 / 25) == 0
    assert cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ODOMETRY, -1) == 0       # off
    out.clear()
    for _ in range(100):
        emu.tick()
    assert len(_of(out, "SCALED_IMU")) == pytest.approx(25, abs=1) and not _of(out, "ODOMETRY")
    imu = _of(out, "SCALED_IMU")[-1]
    assert imu.zacc == pytest.approx(-1000, abs=60)                     # mG, FRD at rest
    assert cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ODOMETRY, 0) == 0        # default
    assert cmd(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ODOMETRY) == 0
    assert _of(out, "MESSAGE_INTERVAL")[-1].interval_us == round(1e6 / 30)
    assert cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mavlink.MAV_RESULT_UNSUPPORTED
    assert cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    v = _of(out, "AUTOPILOT_VERSION")[-1]
    assert v.flight_sw_version >> 8 == (1 << 16) | (13 << 8) | 3
    assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == 0


def test_parameters_integers_bytewise_as_px4_and_the_changed_one_sent_again():
    import struct
    emu, tx, out = _offline()
    emu.handle_datagram(tx.param_request_read_encode(1, 1, b"COM_RC_IN_MODE", -1).pack(tx))
    p = _of(out, "PARAM_VALUE")[-1]
    assert p.param_id == "COM_RC_IN_MODE" and p.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 1        # bytewise, not 1.0
    one = struct.unpack("<f", struct.pack("<i", 1))[0]
    emu.handle_datagram(tx.param_set_encode(1, 1, b"SYS_FAILURE_EN", one, mavlink.MAV_PARAM_TYPE_INT32).pack(tx))
    assert emu._params["SYS_FAILURE_EN"][0] == 1.0
    n = len(_of(out, "PARAM_VALUE"))
    emu.tick()                                                                 # PX4's send_untransmitted
    assert len(_of(out, "PARAM_VALUE")) == n + 1 and _of(out, "PARAM_VALUE")[-1].param_id == "SYS_FAILURE_EN"
    emu.handle_datagram(tx.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1).pack(tx))
    assert len(_of(out, "PARAM_VALUE")) == n + 1                               # PX4: no answer
    emu.handle_datagram(tx.param_request_list_encode(1, 1).pack(tx))
    names = {m.param_id for m in _of(out, "PARAM_VALUE")}
    assert {"COM_RC_IN_MODE", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "SYS_FAILURE_EN", "COM_OF_LOSS_T",
            "SYS_AUTOSTART", "CAL_GYRO0_ID", "BAT1_N_CELLS"} <= names


def test_a_peer_stamping_with_its_own_clock_does_not_take_over_the_lockstep_gate():
    """MAVSDK stamps SET_ATTITUDE_TARGET.time_boot_ms with the host's steady clock (hours) and
    SET_ACTUATOR_CONTROL_TARGET.time_usec with milliseconds of it: neither is the sim clock."""
    emu, tx, out = _offline()
    for _ in range(5):
        emu.tick()
    q = q_enu_flu_to_ned_frd(np.array([0, 0, 0, 1.0]))
    emu.handle_datagram(tx.set_attitude_target_encode(11_605_871, 1, 1, 7, [q[3], q[0], q[1], q[2]],
                                                      0, 0, 0, 0.0).pack(tx))
    emu.handle_datagram(tx.set_actuator_control_target_encode(11_675_258, 0, 1, 1, [0.0] * 8).pack(tx))
    assert not emu._stamped_stream and emu.stats["foreign_stamps"] == 2 and emu._new_setpoint
    # the MAVLink node's stamps (the sim time of the tick they were computed from) still gate
    emu.handle_datagram(tx.set_actuator_control_target_encode(int(round(emu.t * 1e6)), 0, 1, 1,
                                                              [0.0] * 8).pack(tx))
    assert emu._stamped_stream and emu.stats["foreign_stamps"] == 2


def test_every_mocap_sample_reaches_a_tick_even_with_latency_jitter():
    """With delivery jitter two samples can arrive within one 10 ms tick: TickInfo.mocaps has both (the
    sim node publishes each; it had published only the newest, and /mocap/pose ran at 75 Hz)."""
    from safemav.sim.schema import PlantParams
    pp = PlantParams()
    pp = dataclasses.replace(pp, mocap=dataclasses.replace(pp.mocap, latency_jitter_s=0.004, stamp_error_s=0.001))
    seen = []
    emu = Px4Emulator(Plant(plant=pp, seed=3), udp=None, bind=None,
                      on_tick=lambda info: seen.extend(m.seq for m in info.mocaps))
    for _ in range(300):
        emu.tick()
    assert len(seen) >= 295 and seen == list(range(seen[0], seen[0] + len(seen))), seen[:20]


def test_lockstep_lets_go_of_a_peer_that_stopped_so_the_failsafe_runs_in_sim_time(link):
    """A graph that stops answering (a killed onboard process) must not hold the vehicle's clock: after
    lockstep_release_after timeouts in a row the emulator runs free and PX4's offboard-loss failsafe lands."""
    client, emu, ticks = link
    emu.p = dataclasses.replace(emu.p, lockstep_timeout_s=0.2)
    client.wait("HEARTBEAT")
    with Streamer(client, 40.0, thrust=0.5):
        time.sleep(0.3)
        _arm_in_offboard(client)
        time.sleep(0.3)
    k0, to0 = emu.stats["ticks"], emu.stats["lockstep_timeouts"]
    t0 = time.monotonic()
    while emu.fcu.main_mode == MAIN_OFFBOARD and time.monotonic() - t0 < 5.0:
        time.sleep(0.02)
    # 3 timeouts of 0.2 s, then the 0.5 s of COM_OF_LOSS_T at up to 4x real time: well within 5 s; held in
    # lockstep it would have taken 50 timeouts (10 s). On the ground the failsafe's mode is POSCTL, in the
    # air AUTO.LAND (tests/scenario/test_graph_faults.py)
    assert emu.fcu.main_mode in (MAIN_POSCTL, MAIN_AUTO) and emu.fcu.n_offboard_losses == 1, emu.fcu.mode_name
    assert emu.stats["lockstep_timeouts"] - to0 == emu.p.lockstep_release_after
    assert emu.stats.get("lockstep_releases") == 1
    assert emu.stats["ticks"] - k0 >= 50


def test_lockstep_link_delay_has_the_measured_median_and_p99_and_keeps_the_setpoints_in_order():
    from safemav.sim.node import link_delay_sampler
    f = link_delay_sampler(0.003, 0.013, seed=4)
    d = np.array([f() for _ in range(40000)])
    assert np.median(d) == pytest.approx(0.003, rel=0.03)
    assert np.percentile(d, 99) == pytest.approx(0.013, rel=0.08)
    assert d.min() >= 0.001
    g = link_delay_sampler(0.003, 0.013, seed=4)
    assert [g() for _ in range(5)] == list(d[:5])                       # seeded
    emu = Px4Emulator(Plant(), udp=None, bind=None)
    seq = iter([0.012, 0.001, 0.004])                                  # a late one, then two quick ones
    emu.set_link_delay(lambda: next(seq))
    for k in range(3):
        m = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.1 * (k + 1)] * 6 + [0, 0])
        emu.handle_message(m)
    due = [t for t, _ in emu._delayed]
    assert due == sorted(due) and due[0] == pytest.approx(emu.plant.t + 0.012)   # no overtaking
    assert emu.fcu.setpoint is None                                    # nothing reached the mixer yet
    emu.tick()                                                         # 10 ms: the first is not due yet
    assert len(emu._delayed) == 3
    emu.tick()
    assert not emu._delayed and np.allclose(emu.fcu.setpoint.motors[:6], 0.3)   # the newest, in order
    emu.close()
