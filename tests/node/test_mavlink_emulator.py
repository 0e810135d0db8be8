"""MAVLink node against the team's PixRacer emulator (safemav.sim.emulator) over loopback UDP.

The emulator is an independent implementation of PX4's side (its own frame conversions, offboard
rules, mixer and plant), so agreement here checks our conventions against someone else's.
"""
import math
import socket
import time

import numpy as np
import pytest
from safemav_interfaces.msg import AttitudeThrust, FcuState, MotorCommands
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import Imu

from safemav.common import quat as Q
from safemav.common import topics
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.mavlink import core as C
from safemav.mavlink.node import MavlinkNode
from safemav.sim.core import Plant
from safemav.sim.emulator import EmulatorParams, Px4Emulator


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class EmuRig:
    def __init__(self, ros, emu_params: EmulatorParams, overrides=None):
        self.ros = ros
        port = free_port()
        ov = {"url": f"udpin:127.0.0.1:{port}", "voltage_filter_tau_s": 0.0, "command_timeout_s": 0.5}
        ov.update(overrides or {})
        self.node = ros.add(MavlinkNode(overrides=ov, context=ros.context))
        self.plant = Plant()
        self.ticks = 0
        self.emu = Px4Emulator(self.plant, emu_params, udp=("127.0.0.1", port), bind=("127.0.0.1", 0),
                               on_tick=self._tick)
        self.emu.start()
        self.probe = ros.node("probe")
        self.imu, self.state = [], []
        self.probe.create_subscription(Imu, topics.IMU, self.imu.append, QOS_STREAM)
        self.probe.create_subscription(FcuState, topics.FCU_STATE, self.state.append, QOS_LATCHED)
        self.pub_att = self.probe.create_publisher(AttitudeThrust, topics.ATTITUDE_SETPOINT, QOS_STREAM)
        self.pub_mot = self.probe.create_publisher(MotorCommands, topics.MOTOR_COMMANDS, QOS_STREAM)
        self.arm = self.probe.create_client(Arm, topics.SRV_ARM)
        self.timer = None
        assert ros.spin_until(lambda: self.node.monitor.connected, 10)

    def _tick(self, info):
        self.ticks += 1

    def close(self):
        self.emu.stop()

    def attitude(self, q_wb=(0, 0, 0, 1), thrust_n=0.0):
        m = AttitudeThrust()
        m.header.stamp = self.probe.get_clock().now().to_msg()
        m.q_wb.x, m.q_wb.y, m.q_wb.z, m.q_wb.w = (float(v) for v in q_wb)
        m.thrust_n = float(thrust_n)
        self.pub_att.publish(m)

    def motors(self, f):
        m = MotorCommands()
        m.header.stamp = self.probe.get_clock().now().to_msg()
        m.thrust_n = [float(x) for x in f]
        m.reversed = [bool(x < 0) for x in f]
        self.pub_mot.publish(m)

    def stream(self, fn, rate_hz=50.0):
        self.timer = self.probe.create_timer(1.0 / rate_hz, fn)

    def stop_stream(self):
        self.probe.destroy_timer(self.timer)

    def call_arm(self, arm=True):
        assert self.arm.wait_for_service(timeout_sec=5)
        fut = self.arm.call_async(Arm.Request(arm=arm))
        assert self.ros.spin_until(fut.done, 10)
        return fut.result()


@pytest.fixture
def emu_rig(ros):
    rigs = []

    def make(emu_params, overrides=None):
        r = EmuRig(ros, emu_params, overrides)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def test_emulator_imu_and_attitude_agree_with_the_plant_truth(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True))
    yaw = 0.7
    rig.emu.call(lambda: rig.plant.set_state(q_WB=Q.from_yaw(yaw)))     # nose 0.7 rad left of east
    assert ros.spin_until(lambda: len(rig.imu) > 200 and rig.imu[-1].orientation_covariance[0] > 0
                          and abs(Q.yaw(np.array([rig.imu[-1].orientation.x, rig.imu[-1].orientation.y,
                                                  rig.imu[-1].orientation.z, rig.imu[-1].orientation.w])) - yaw) < 0.01, 10)
    m = rig.imu[-1]
    q_truth = rig.plant.state.q_WB
    q_imu = np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
    assert Q.angle_between(q_imu, q_truth) < 2e-3
    # at rest on the ground: the specific force points up in FLU
    acc = np.array([[x.linear_acceleration.x, x.linear_acceleration.y, x.linear_acceleration.z]
                    for x in rig.imu[-100:]]).mean(axis=0)
    assert acc[2] == pytest.approx(9.81, abs=0.3) and abs(acc[0]) < 0.3 and abs(acc[1]) < 0.3
    assert rig.node.fcu_state().imu_rate_hz == pytest.approx(400.0, rel=0.02)
    assert ros.spin_until(lambda: rig.state and rig.state[-1].connected and rig.state[-1].mode == "POSCTL", 5)
    v_plant = rig.plant.battery().voltage_v
    assert ros.spin_until(lambda: rig.node.voltage.get(time.monotonic())[1], 5)
    assert rig.node.voltage.get(time.monotonic())[0] == pytest.approx(v_plant, abs=0.05)


def test_attitude_mode_arms_offboard_lifts_off_and_failsafe_lands(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True))
    mg = rig.plant.vehicle.mass_kg * 9.81
    rig.stream(lambda: rig.attitude(thrust_n=1.25 * mg))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    assert rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD"
    # the normalised thrust on the wire is our battery model's command for 1.25 m g
    sp = rig.emu.fcu.setpoint
    v = rig.node.voltage.get(time.monotonic())[0]
    c, _ = C.collective_thrust_command(1.25 * mg, v, rig.node.p.vehicle)
    assert sp.kind == "attitude" and sp.thrust == pytest.approx(c, abs=2e-3)
    assert ros.spin_until(lambda: rig.plant.state.r_WB[2] > 0.6, 10)      # it climbs
    assert ros.spin_until(lambda: rig.state[-1].armed and rig.state[-1].mode == "OFFBOARD", 5)
    rig.stop_stream()   # controllers stop: we stop streaming, the emulated PX4 failsafe lands
    assert ros.spin_until(lambda: rig.state[-1].mode == "AUTO.LAND", 10)
    assert rig.state[-1].output_mode == "none"


def test_motor_mode_commands_reach_the_mixer_including_a_reversed_motor(emu_rig, ros):
    rig = emu_rig(EmulatorParams(realtime=True), {"output_mode": "motors"})
    f = [1.0, 0.8, -0.6, 1.0, 0.9, 0.7]                # light: stays on the ground
    rig.stream(lambda: rig.motors(f))
    ros.spin_for(0.3)
    res = rig.call_arm(True)
    assert res.success, res.message
    assert ros.spin_until(lambda: rig.emu.fcu.setpoint is not None and rig.emu.fcu.setpoint.kind == "actuator", 5)
    v = rig.node.voltage.get(time.monotonic())[0]
    expect = C.motor_controls(f, v, rig.node.p.vehicle.propulsion, rig.node.p.motor_to_output).controls[:6]
    assert np.allclose(rig.emu.fcu.setpoint.motors, expect, atol=2e-3)
    assert rig.emu.fcu.setpoint.motors[2] < 0
    # what the emulated ESCs do with them: the plant's motor commands are ours (pass-through)
    assert ros.spin_until(lambda: np.allclose(rig.emu.fcu.last_cmd, expect, atol=2e-3), 5)
    rig.stop_stream()
    assert ros.spin_until(lambda: rig.emu.fcu.mode_name != "OFFBOARD", 10)


def test_lockstep_each_fresh_setpoint_advances_exactly_one_tick(emu_rig, ros):
    # keep-alive cannot repeat (a setpoint is stale before the next keep-alive tick): only fresh
    # setpoints reach the emulator, and in lockstep each one advances the plant by one control tick
    rig = emu_rig(EmulatorParams(lockstep=True, realtime=False, lockstep_timeout_s=3.0, max_speed_factor=1.0),
                  {"output_mode": "motors", "stream_rate_hz": 20.0, "max_command_age_s": 0.04})
    rig.stream(lambda: rig.motors([0.5] * 6), rate_hz=50.0)
    ros.spin_for(0.3)
    assert rig.call_arm(True).success
    assert ros.spin_until(lambda: rig.emu.fcu.armed and rig.emu.fcu.mode_name == "OFFBOARD", 5)
    rig.stop_stream()
    assert ros.spin_until(lambda: not rig.node.gate.streaming, 5)
    ros.spin_for(0.1)
    t0, n0 = rig.emu.t, rig.ticks
    for k in range(1, 11):
        rig.motors([0.5] * 6)
        assert ros.spin_until(lambda: rig.ticks >= n0 + k, 5)
        ros.spin_for(0.06)                          # no extra tick without a new setpoint
        assert rig.ticks == n0 + k
    assert rig.emu.t == pytest.approx(t0 + 10 * rig.emu.p.tick_s, abs=1e-9)
