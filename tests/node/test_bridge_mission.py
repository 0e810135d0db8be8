"""Ground commands over real Zenoh (mutual TLS + usrpwd + ACL) through the real bridge to the REAL
mission node, and they take effect in the graph.

Both nodes are built with the parameters the launcher gives them in a hover run (the
``sim_showcase`` graph + ``missions/hover.yaml``, resolved by ``safemav_tools.launch.resolve``),
only the bridge's key directory and listen port are the test's.  The test is the rest of the world
(wall clock, no /clock): the flight controller (an ``/fcu/arm`` server, ``/fcu/state``,
``/battery``) and a kinematic MAV whose odometry follows the first point of ``/reference``.

Seen on the ROS side (``/mission/state``, ``/reference``, the MAV's position) *and* at the ground
(the mission state over Zenoh, decoded): the mission's own take-off, then goto, hold, land (to
touchdown, disarmed by the mission itself), a rule refusal based on the real mission state, start
(take-off again) and abort.
"""
import threading

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
import pytest
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import FcuState, MissionState
from safemav_interfaces.srv import Arm
from sensor_msgs.msg import BatteryState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM
from safemav.mission.node import MissionNode
from safemav_bridge import security
from safemav_bridge.gcs import GroundLink
from safemav_bridge.node import BridgeNode
from safemav_tools.launch import load_graph, resolve
from safemav_tools.scenario import free_port


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("bridge_keys")
    security.generate(d)
    return d


def launcher_overrides(keys, port) -> dict:
    """name → overrides, exactly as `safemav sim` would build them for a hover run with the bridge."""
    procs = resolve(load_graph("sim_showcase"), ["missions/hover.yaml"],
                    [f"bridge.zenoh.keys_dir={keys}", f"bridge.zenoh.listen=tls/127.0.0.1:{port}"],
                    use_sim_time=False, only={"mission", "bridge"})
    return {n.name: n.overrides for p in procs for n in p.nodes}


class World:
    """Flight controller + kinematic MAV: velocity follows v_ref + 2 (r_ref - r), the ground at z = 0."""

    DT = 0.02

    def __init__(self, ros):
        self.n = ros.node("world")
        self.r, self.v = np.zeros(3), np.zeros(3)
        self.armed = False
        self.arm_calls = []
        self.ref = None
        self.odom_pub = self.n.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
        self.fcu_pub = self.n.create_publisher(FcuState, T.FCU_STATE, QOS_LATCHED)
        self.batt_pub = self.n.create_publisher(BatteryState, T.BATTERY, 10)
        self.n.create_service(Arm, T.SRV_ARM, self._arm)
        self.n.create_subscription(MultiDOFJointTrajectory, T.REFERENCE, self._on_ref, QOS_STREAM)
        self.n.create_timer(self.DT, self._step)
        self.n.create_timer(0.1, self._slow)

    def _arm(self, req, res):
        self.arm_calls.append(bool(req.arm))
        self.armed = bool(req.arm)
        res.success, res.message = True, "armed" if req.arm else "disarmed"
        self._slow()                                     # FcuState on change, as the MAVLink node does
        return res

    def _on_ref(self, m):
        p0 = m.points[0]
        tr, vel = p0.transforms[0].translation, p0.velocities[0].linear
        self.ref = (np.array([tr.x, tr.y, tr.z]), np.array([vel.x, vel.y, vel.z]))
        self.last_ref_msg = m

    def _step(self):
        if self.armed and self.ref is not None:
            rr, vr = self.ref
            v_cmd = vr + 2.0 * (rr - self.r)
            self.v += (v_cmd - self.v) * (self.DT / 0.15)
            self.r = self.r + self.v * self.DT
        if self.r[2] <= 0.0:                             # on the ground
            self.r[2] = 0.0
            self.v[:] = 0.0
        o = Odometry()
        fill_odometry(o, self.n.get_clock().now().to_msg(), self.r, quat.IDENTITY, self.v, np.zeros(3),
                      pose_cov=np.eye(6) * 1e-4)
        o.header.frame_id = T.WORLD_FRAME
        self.odom_pub.publish(o)

    def _slow(self):
        self.fcu_pub.publish(FcuState(connected=True, armed=self.armed, mode="OFFBOARD" if self.armed else "POSCTL",
                                      output_mode="motors", imu_rate_hz=400.0))
        self.batt_pub.publish(BatteryState(voltage=16.2))


def command(ros, link, cmd, **args):
    """Send a command from a helper thread while the executor spins (bridge and mission answer in it)."""
    out = {}
    th = threading.Thread(target=lambda: out.update(link.command(cmd, timeout=5.0, **args)))
    th.start()
    ros.spin_until(lambda: not th.is_alive(), timeout=8.0)
    th.join()
    return out


def ref_points(m: MultiDOFJointTrajectory) -> np.ndarray:
    return np.array([[p.transforms[0].translation.x, p.transforms[0].translation.y, p.transforms[0].translation.z]
                     for p in m.points])


def test_ground_commands_reach_the_real_mission_node_and_take_effect(ros, keys):
    port = free_port("tcp")
    over = launcher_overrides(keys, port)
    assert over["mission"]["mission"] == "hover" and over["mission"]["auto_start"] is True
    bridge = ros.add(BridgeNode(overrides=over["bridge"], context=ros.context))
    ros.add(MissionNode(overrides=over["mission"], context=ros.context))
    world = World(ros)
    ros_states = []                                      # every /mission/state the graph saw: a deep
    # history (QOS_LATCHED keeps 1: on a loaded machine two states between spins lost one of them here)
    every = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
    world.n.create_subscription(MissionState, T.MISSION_STATE, ros_states.append, every)
    ground_states = []                                   # every mission state the ground decoded (not resyncs)

    def on_sample(topic, m, t_rx, resync):
        if topic == "/mission/state" and not resync:
            ground_states.append(m)
    link = GroundLink("mav1", keys, f"tls/127.0.0.1:{port}", timeout_ms=2000, on_sample=on_sample)

    def on_ros(state, reason=None):
        return any(m.state == state and (reason is None or m.reason == reason) for m in ros_states)

    def since(k, state, reason=None):
        return lambda: any(m.state == state and (reason is None or m.reason == reason) for m in ros_states[k:])

    def at_ground(k, state):
        return lambda: any(m.state == state for m in ground_states[k:])

    try:
        # the mission's own behaviour with its real parameters: auto-start, take-off to 2 m, hover
        assert ros.spin_until(lambda: on_ros("Hold", "take-off complete: hovering"), timeout=40), \
            [(m.state, m.reason) for m in ros_states[-5:]]
        assert world.arm_calls == [True] and abs(world.r[2] - 2.0) < 0.3
        assert ros.spin_until(at_ground(0, "Hold"), timeout=10)

        # goto: the mission's reference heads for the goal and the MAV follows it
        r = command(ros, link, "goto", goal=[6.0, 0.0, 2.0, 0.0])
        assert r["accepted"] and r["stage"] == "service" and r["reason"] == "going" and r["state"] == "Hold", r
        # (Hold -> Hold is no transition; the published reason says what was commanded)
        assert ros.spin_until(lambda: on_ros("Hold", "goto commanded"), timeout=5)
        assert ros.spin_until(lambda: ref_points(world.last_ref_msg)[-1, 0] > 0.5, timeout=5)
        assert ros.spin_until(lambda: world.r[0] > 0.5, timeout=15), world.r   # it moved toward x = 6
        assert world.r[0] < 5.0                                                  # and has not arrived

        # hold: the reference freezes where it is, short of the goal
        r = command(ros, link, "hold")
        assert r["accepted"] and r["reason"] == "holding" and r["state"] == "Hold", r
        assert ros.spin_until(lambda: on_ros("Hold", "hold commanded"), timeout=5)
        # resume: the bridge lets it through (holding), the mission has no interrupted plan to go back to
        r = command(ros, link, "resume")
        assert not r["accepted"] and r["stage"] == "service" and "nothing to resume" in r["reason"], r
        # one point over the whole horizon (the goto's reference was a moving one)
        assert ros.spin_until(lambda: np.ptp(ref_points(world.last_ref_msg), axis=0).max() < 1e-9, timeout=5)
        held = ref_points(world.last_ref_msg)
        assert 0.5 < held[0, 0] < 5.9 and abs(held[0, 2] - 2.0) < 0.05, held[0]
        assert ros.spin_until(lambda: np.linalg.norm(world.r - held[0]) < 0.05, timeout=10)

        # land: descent to touchdown, and the mission disarms the vehicle by itself
        k, kg = len(ros_states), len(ground_states)
        r = command(ros, link, "land")
        assert r["accepted"] and r["reason"] == "landing" and r["state"] == "Land", r
        assert ros.spin_until(since(k, "Land", "land commanded"), timeout=5)
        assert ros.spin_until(at_ground(kg, "Land"), timeout=5)
        # the ground's decoded message is one the graph published, field for field (stamp included)
        g = next(m for m in ground_states[kg:] if m.state == "Land")
        # (the ground may hold a newer publication than this process's own subscriber has taken yet:
        # under load it did, by half a second; wait for it here rather than race it)
        assert ros.spin_until(lambda: g in ros_states[k:], timeout=5), (g, ros_states[k:])
        assert ros.spin_until(since(k, "Landed", "touchdown"), timeout=30), world.r
        assert ros.spin_until(lambda: world.arm_calls == [True, False] and not world.armed, timeout=5)
        assert world.r[2] == 0.0 and abs(world.r[0] - held[0, 0]) < 0.05   # landed below the held point
        assert ros.spin_until(at_ground(kg, "Landed"), timeout=5)

        # a rule of the bridge, evaluated on the real mission's state: no land on the ground
        r = command(ros, link, "land")
        assert not r["accepted"] and r["stage"] == "validation" and "not flying (state Landed)" in r["reason"], r

        # start: the mission runs again from Landed (arms, takes off)
        k, kg = len(ros_states), len(ground_states)
        r = command(ros, link, "start")
        assert r["accepted"] and r["reason"] == "starting" and r["state"] == "Arming", r
        assert ros.spin_until(since(k, "TakeOff", "armed in offboard"), timeout=10)
        assert world.arm_calls == [True, False, True]
        assert ros.spin_until(lambda: world.r[2] > 0.3, timeout=10)
        assert ros.spin_until(at_ground(kg, "TakeOff"), timeout=5)

        # abort: land now, from wherever the take-off has got to
        k, kg = len(ros_states), len(ground_states)
        r = command(ros, link, "abort")
        assert r["accepted"] and r["state"] == "Abort", r
        assert ros.spin_until(since(k, "Abort", "abort commanded"), timeout=5)
        assert ros.spin_until(at_ground(kg, "Abort"), timeout=5)
        z_abort = world.r[2]
        assert ros.spin_until(lambda: world.r[2] < z_abort - 0.2, timeout=10)   # it descends
        assert bridge.diag.counters.get("commands_accepted") == 5
        assert bridge.diag.counters.get("commands_rejected") == 1
        assert bridge.diag.counters.get("commands_refused_onboard") == 1          # the resume
    finally:
        link.close()
