"""The PixRacer emulator through a real third-party MAVLink peer: MAVSDK (mavsdk==3.17.4 with its
bundled mavsdk_server), as a user points their own script at the simulated vehicle (issue 23).

    Px4Emulator (in-process, udp 127.0.0.1:A) <--udp--> mavsdk_server (udpin:A, gRPC :G) <--> mavsdk.System

MAVSDK is independent of this project: it checks the emulator's PX4 behaviour as PX4's own ground
software sees it (identity, streams, parameters with PX4's bytewise integers, the pre-arm summary in
SYS_STATUS behind ``health.is_armable``, refusals with their STATUSTEXT reason, offboard entry after
one setpoint, offboard attitude and position control, hold, land).  The emulator runs with the
standalone CLI's defaults (lockstep gate in OFFBOARD, free-run at 1x real time otherwise) unless a
test says otherwise.  Waits poll for conditions with generous wall-time limits; durations that
matter (a hold) are counted in simulated time.
"""
from __future__ import annotations

import asyncio
import dataclasses
import importlib.resources
import math
import socket
import subprocess
import threading
import time
import warnings

import numpy as np
import pytest

with warnings.catch_warnings():          # 3.17.4 announces the rename to mavsdk-grpc (same API)
    warnings.simplefilter("ignore", FutureWarning)
    from mavsdk import System
    from mavsdk.action import ActionError
    from mavsdk.failure import FailureError, FailureType, FailureUnit
    from mavsdk.info import InfoError
    from mavsdk.offboard import ActuatorControl, ActuatorControlGroup, Attitude, OffboardError, PositionNedYaw
    from mavsdk.telemetry import FlightMode

from safemav.sim.core import Plant
from safemav.sim.emulator import EmulatorParams, Px4Emulator

WAIT_S = 60.0          # wall-time limit of one wait (a loaded 2-core machine; normally seconds)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Rig:
    """Emulator thread + mavsdk_server process + a connected mavsdk.System, and what arrived."""

    def __init__(self, params: EmulatorParams):
        self.udp = free_port()
        self.grpc = free_port(socket.SOCK_STREAM)
        self.emu = Px4Emulator(Plant(), params, udp=("127.0.0.1", self.udp), bind=("127.0.0.1", 0))
        self.emu.start()
        exe = importlib.resources.files("mavsdk.bin") / "mavsdk_server"
        self.server = subprocess.Popen([str(exe), "-p", str(self.grpc), f"udpin://127.0.0.1:{self.udp}"],
                                       stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True)
        self.log: list[str] = []
        threading.Thread(target=lambda: self.log.extend(self.server.stdout), daemon=True).start()
        self.drone = System(mavsdk_server_address="127.0.0.1", port=self.grpc)
        self.latest: dict[str, object] = {}
        self.count: dict[str, int] = {}
        self.texts: list[str] = []
        self._tasks: list[asyncio.Task] = []

    async def connect(self):
        await self.drone.connect()
        await self.until(lambda: self.latest.get("connected"), "connection", self._watch_connection)
        t = self.drone.telemetry
        for name, gen in (("imu", t.imu), ("scaled_imu", t.scaled_imu), ("raw_imu", t.raw_imu),
                          ("attitude", t.attitude_euler), ("quaternion", t.attitude_quaternion),
                          ("position", t.position), ("ned", t.position_velocity_ned), ("odometry", t.odometry),
                          ("battery", t.battery), ("health", t.health), ("armed", t.armed),
                          ("in_air", t.in_air), ("flight_mode", t.flight_mode), ("landed", t.landed_state)):
            self._tasks.append(asyncio.ensure_future(self._collect(name, gen)))
        self._tasks.append(asyncio.ensure_future(self._collect_texts()))
        await self.until(lambda: "health" in self.latest and "ned" in self.latest, "first telemetry")

    async def _watch_connection(self):
        async for st in self.drone.core.connection_state():
            self.latest["connected"] = st.is_connected
            if st.is_connected:
                return

    async def _collect(self, name, gen):
        async for x in gen():
            self.latest[name] = x
            self.count[name] = self.count.get(name, 0) + 1

    async def _collect_texts(self):
        async for x in self.drone.telemetry.status_text():
            self.texts.append(x.text)

    async def until(self, cond, what: str, background=None, timeout: float = WAIT_S):
        task = asyncio.ensure_future(background()) if background else None
        t0 = time.monotonic()
        try:
            while not cond():
                if time.monotonic() - t0 > timeout:
                    raise AssertionError(f"no {what} within {timeout:.0f} s (sim t = {self.emu.t:.2f} s, "
                                         f"mode {self.emu.fcu.mode_name}, armed {self.emu.fcu.armed}, "
                                         f"stats {self.emu.stats}, texts {self.texts[-5:]}, "
                                         f"mavsdk_server: {''.join(self.log[-5:])})")
                await asyncio.sleep(0.02)
        finally:
            if task is not None:
                task.cancel()

    async def sim_sleep(self, seconds: float, check=None):
        """Wait until `seconds` of simulated time passed; `check()` must hold all along."""
        t_end = self.emu.t + seconds
        while self.emu.t < t_end:
            if check is not None:
                check()
            await asyncio.sleep(0.02)

    def alt(self) -> float:
        """Truth height above the start (m, up)."""
        return float(self.emu.plant.state.r_WB[2] - self.z0)

    async def close(self):
        for task in self._tasks:
            task.cancel()
        await asyncio.sleep(0)

    def stop(self):
        self.server.terminate()
        try:
            self.server.wait(5)
        except subprocess.TimeoutExpired:
            self.server.kill()
            self.server.wait(5)
        self.emu.stop()


def run(params: EmulatorParams, scenario, timeout: float = 240.0):
    rig = Rig(params)
    rig.z0 = float(rig.emu.plant.state.r_WB[2])

    async def main():
        try:
            await rig.connect()
            await scenario(rig)
        finally:
            await rig.close()
    try:
        asyncio.run(asyncio.wait_for(main(), timeout))
    finally:
        rig.stop()
    assert not rig.emu.plant.state.crashed
    return rig


CLI = EmulatorParams(max_speed_factor=1.0)     # `python -m safemav.sim.emulator` defaults


def test_connect_identity_telemetry_rates_and_parameters():
    async def scenario(r: Rig):
        d = r.drone
        version = []

        async def ask():                                   # AUTOPILOT_VERSION arrives after discovery
            while not version:
                try:
                    version.append(await d.info.get_version())
                except InfoError:
                    await asyncio.sleep(0.1)
        await r.until(lambda: version, "AUTOPILOT_VERSION", ask)
        v = version[0]
        assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == (1, 13, 3)
        # SCALED_IMU / RAW_IMU are off on PX4's onboard link: on request, as from PX4
        await d.telemetry.set_rate_scaled_imu(25.0)
        await d.telemetry.set_rate_raw_imu(25.0)
        need = ("imu", "scaled_imu", "raw_imu", "attitude", "quaternion", "position", "ned", "odometry", "battery")
        await r.until(lambda: all(r.count.get(k, 0) >= 5 for k in need), f"telemetry of each of {need}")
        # rates from the samples' own (sim) stamps: HIGHRES_IMU 400 Hz, SCALED_IMU as requested
        n0, t0 = r.count["imu"], r.latest["imu"].timestamp_us
        await r.until(lambda: r.count["imu"] >= n0 + 40, "40 more IMU samples")
        hz = (r.count["imu"] - n0) / ((r.latest["imu"].timestamp_us - t0) * 1e-6)
        assert hz > 100                  # some samples may queue in MAVSDK; the stream is 400 Hz
        truth = r.emu.plant.state                          # at rest on the ground: NED = (y, x, -z) of ENU
        ned, odo = r.latest["ned"].position, r.latest["odometry"].position_body
        assert (ned.north_m, ned.east_m, ned.down_m) == pytest.approx(
            (truth.r_WB[1], truth.r_WB[0], -truth.r_WB[2]), abs=0.05)
        assert (odo.x_m, odo.y_m, odo.z_m) == pytest.approx((ned.north_m, ned.east_m, ned.down_m), abs=0.05)
        assert r.latest["battery"].voltage_v == pytest.approx(r.emu.plant.battery().voltage_v, abs=0.3)
        assert r.latest["position"].relative_altitude_m == pytest.approx(0.0, abs=0.05)
        h = r.latest["health"]
        assert h.is_armable and h.is_local_position_ok and h.is_gyrometer_calibration_ok
        assert h.is_home_position_ok                       # HOME_POSITION on MAVSDK's request
        # parameters MAVSDK reads (the issue's COM_RC_IN_MODE timed out), PX4's bytewise integers
        assert await d.param.get_param_int("COM_RC_IN_MODE") == 1
        assert await d.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(r.emu.p.px4.offboard_loss_s)
        assert await d.action.get_takeoff_altitude() == pytest.approx(r.emu.p.px4.takeoff_alt_m)
        assert await d.action.get_return_to_launch_altitude() == pytest.approx(r.emu.p.px4.takeoff_alt_m)
        await d.param.set_param_int("SYS_FAILURE_EN", 1)
        assert await d.param.get_param_int("SYS_FAILURE_EN") == 1
        assert r.emu._params["SYS_FAILURE_EN"][0] == 1.0
    run(CLI, scenario)


def test_arming_refused_while_a_prearm_check_fails_with_its_reason_then_arm_and_disarm():
    async def scenario(r: Rig):
        d = r.drone
        await r.until(lambda: r.latest["health"].is_armable, "is_armable")
        with pytest.raises(Exception):                   # PX4 denies failure injection until enabled
            await d.failure.inject(FailureUnit.SENSOR_GYRO, FailureType.OFF, 0)
        await d.param.set_param_int("SYS_FAILURE_EN", 1)
        injected = []

        async def inject():          # MAVSDK's failure plugin learns SYS_FAILURE_EN from PX4's re-send
            while not injected:      # of changed parameters, a moment after the PARAM_SET's echo
                try:
                    await d.failure.inject(FailureUnit.SENSOR_GYRO, FailureType.OFF, 0)
                    injected.append(True)
                except FailureError as e:
                    assert e._result.result.name == "DISABLED", e
                    await asyncio.sleep(0.1)
        await r.until(lambda: injected, "failure injection accepted", inject)
        assert r.emu.fcu.sensor_failures == {"gyro": "off"}
        await r.until(lambda: not r.latest["health"].is_armable
                      and not r.latest["health"].is_gyrometer_calibration_ok, "is_armable False, gyro unhealthy")
        with pytest.raises(ActionError) as e:
            await d.action.arm()
        assert e.value._result.result.name == "COMMAND_DENIED"
        await r.until(lambda: any("Gyro Sensor 0 missing" in t for t in r.texts), "the refusal's reason")
        assert not r.emu.fcu.armed
        await d.failure.inject(FailureUnit.SENSOR_GYRO, FailureType.OK, 0)
        await r.until(lambda: r.latest["health"].is_armable, "is_armable again")
        await d.action.arm()
        await r.until(lambda: r.latest["armed"], "armed telemetry")
        assert r.emu.fcu.armed
        await d.action.disarm()
        await r.until(lambda: not r.latest["armed"], "disarmed telemetry")
    run(CLI, scenario)


def test_offboard_start_after_one_setpoint_hold_and_land():
    async def scenario(r: Rig):
        d = r.drone
        with pytest.raises(OffboardError):               # MAVSDK itself: no setpoint yet
            await d.offboard.start()
        await r.until(lambda: r.latest["health"].is_armable, "is_armable")
        p0 = r.latest["ned"].position
        yaw = r.latest["attitude"].yaw_deg
        await d.action.arm()
        target_down = p0.down_m - 1.5
        await d.offboard.set_position_ned(PositionNedYaw(p0.north_m, p0.east_m, target_down, yaw))
        await d.offboard.start()                          # right after the one setpoint, as MAVSDK's examples
        assert r.emu.fcu.mode_name == "OFFBOARD"
        await r.until(lambda: r.alt() > 1.35, "climb to the 1.5 m setpoint")
        await r.until(lambda: abs(r.emu.plant.state.v_WB[2]) < 0.2 and abs(r.alt() - 1.5) < 0.15, "settling")

        def holding():
            assert r.emu.fcu.mode_name == "OFFBOARD", r.texts[-5:]
            assert abs(r.alt() - 1.5) < 0.2
            assert np.hypot(*(r.emu.plant.state.r_WB[:2] - [p0.east_m, p0.north_m])) < 0.2
        await r.sim_sleep(2.0, holding)                   # 2 s of sim time in OFFBOARD position hold
        assert r.latest["flight_mode"] == FlightMode.OFFBOARD
        await d.action.land()
        await r.until(lambda: not r.latest["in_air"] and not r.latest["armed"], "landed and auto-disarmed")
        assert r.alt() < 0.05
    run(dataclasses.replace(CLI, lockstep=False), scenario)


def test_takeoff_in_offboard_attitude_mode_reaches_1m():
    """The issue's failing case: offboard attitude at 0.6 thrust stayed on the ground."""
    async def scenario(r: Rig):
        d = r.drone
        await r.until(lambda: r.latest["health"].is_armable, "is_armable")
        yaw = r.latest["attitude"].yaw_deg
        await d.action.arm()
        await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, 0.6))
        await d.offboard.start()
        await r.until(lambda: r.alt() >= 1.0, "1 m of height in offboard attitude mode")
        assert r.emu.fcu.mode_name == "OFFBOARD"
        att = r.emu.plant.state.q_WB
        assert 2.0 * math.degrees(math.asin(min(1.0, math.hypot(att[0], att[1])))) < 10.0   # level
        assert r.emu.stats.get("foreign_stamps", 0) > 0   # MAVSDK's own clock was not taken for the sim's
        await d.offboard.stop()                          # -> Hold (AUTO LOITER) where it is
        await r.until(lambda: r.emu.fcu.mode_name == "LOITER", "Hold")
        await d.action.land()
        await r.until(lambda: not r.latest["in_air"] and not r.latest["armed"], "landed and auto-disarmed")
    run(CLI, scenario)


def test_offboard_actuator_control_stays_in_offboard():
    """The issue's other case: after set_actuator_control the mode fell back to POSCTL within 1 s.
    MAVSDK 3.x sends SET_ACTUATOR_CONTROL_TARGET (group 0; time_usec filled with milliseconds of its own
    clock) at 20 Hz; on the ground at 0.2 the six motors spin, and OFFBOARD must hold."""
    async def scenario(r: Rig):
        d = r.drone
        await r.until(lambda: r.latest["health"].is_armable, "is_armable")
        await d.action.arm()
        await d.offboard.set_actuator_control(ActuatorControl([ActuatorControlGroup([0.2] * 6 + [0.0, 0.0])]))
        await d.offboard.start()

        def in_offboard():
            assert r.emu.fcu.mode_name == "OFFBOARD" and r.emu.fcu.armed, r.texts[-5:]
        await r.sim_sleep(2.0, in_offboard)                # 2 s of sim time: no "Offboard lost"
        np.testing.assert_allclose(r.emu.fcu.last_cmd, [0.2] * 6, atol=1e-6)
        assert np.all(r.emu.plant.state.omega > 100) and r.alt() < 0.05      # spinning, on the ground
        assert r.emu.fcu.n_offboard_losses == 0
        await d.offboard.stop()
        await d.action.disarm()
        await r.until(lambda: not r.latest["armed"], "disarmed telemetry")
    run(CLI, scenario)
