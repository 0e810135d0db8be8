"""The aerial-writing node and the simulated arm over real topics (rclpy, Fast DDS, no mocks).

1. ArmNmpcNode: odometry + the mission's hold reference + mission state in; /control/wrench (hover
   thrust m_c g), /arm/command (servo angles within the joint limits) out; after the mission has
   held for settle_s the writing sequence starts (approach); NaN odometry is rejected, not fatal.
2. SimNode with sim.arm.enabled: /arm/command in; the servo angles on /arm/joint_states follow the
   command with a lag, the true pen tip on /ground_truth/end_effector is the forward kinematics.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, WrenchStamped
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import ArmCommand, MissionState
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from safemav.arm import kinematics as AK
from safemav.arm import sequence as SQ
from safemav.arm.node import ArmNmpcNode
from safemav.common import quat, topics as T
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import QOS_LATCHED, QOS_STREAM, s_to_stamp
from safemav.common.vehicle import G
from safemav.mission.core import Reference
from safemav.mission.node import reference_msg


def spin_for(ros, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ros.executor.spin_once(timeout_sec=0.005)


def test_writing_node_hovers_commands_the_arm_starts_the_sequence_and_survives_nan(ros):
    node = ros.add(ArmNmpcNode(overrides={"sequence.settle_s": 0.5, "nmpc.horizon_steps": 25, "nmpc.dt_s": 0.08},
                               context=ros.context))
    h = ros.node("writing_test_helper")
    odom_pub = h.create_publisher(Odometry, T.ODOMETRY, QOS_STREAM)
    ref_pub = h.create_publisher(MultiDOFJointTrajectory, T.REFERENCE, QOS_STREAM)
    st_pub = h.create_publisher(MissionState, T.MISSION_STATE, QOS_LATCHED)
    wrench, cmds, fref = [], [], []
    h.create_subscription(WrenchStamped, T.WRENCH_CMD, wrench.append, QOS_STREAM)
    h.create_subscription(ArmCommand, T.ARM_COMMAND, cmds.append, QOS_STREAM)
    h.create_subscription(WrenchStamped, T.ARM_FORCE_REFERENCE, fref.append, QOS_STREAM)
    assert ros.spin_until(lambda: odom_pub.get_subscription_count() > 0 and h.count_publishers(T.ARM_COMMAND) > 0, 10.0)
    r = np.array([0.0, 0.0, 1.5])

    def now():
        return h.get_clock().now().nanoseconds * 1e-9

    def fly(seconds, state=None, nan=False):
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            if k % 10 == 0:
                n = 51
                ref = Reference(now(), 0.05, np.tile(r, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n),
                                np.zeros(n))
                ref_pub.publish(reference_msg(ref, s_to_stamp(now())))
                if state:
                    st_pub.publish(MissionState(mission="hover", state=state))
            m = Odometry()
            x = np.full(3, np.nan) if nan and k % 2 else r
            fill_odometry(m, s_to_stamp(now()), x, quat.IDENTITY, np.zeros(3), np.zeros(3))
            odom_pub.publish(m)
            k += 1
            spin_for(ros, 0.005)

    fly(1.0, state="TakeOff")
    assert len(wrench) > 30 and len(cmds) > 30, (len(wrench), len(cmds))
    m_c = node.p.nmpc.model.mass_kg + node.p.nmpc.model.m_e_kg
    assert wrench[-1].wrench.force.z == pytest.approx(m_c * G, rel=0.05)
    assert max(abs(wrench[-1].wrench.torque.x), abs(wrench[-1].wrench.torque.y)) < 0.05
    lim = node.p.delta.limits
    th = np.array(cmds[-1].joint_angles_rad)
    assert np.all(th >= lim.theta_min_rad) and np.all(th <= lim.theta_max_rad)
    # the arm holds its nominal position in free flight
    r_AE = np.array([cmds[-1].r_ae.x, cmds[-1].r_ae.y, cmds[-1].r_ae.z])
    assert np.linalg.norm(r_AE - AK.nominal_position(node.p.delta)) < 0.01
    assert not cmds[-1].contact
    assert all(f.wrench.torque.x == SQ.STATES.index(SQ.IDLE) for f in fref)
    # the mission holds: after settle_s the writing sequence starts from the hover point
    fly(1.5, state="Hold")
    assert fref[-1].wrench.torque.x == SQ.STATES.index(SQ.APPROACH)
    # NaN odometry every other sample: rejected and counted, the node keeps commanding
    n_before = len(wrench)
    fly(0.5, state="Hold", nan=True)
    assert node.diag.counters.get("rejected_odometry", 0) > 10
    assert len(wrench) > n_before + 10
    assert np.isfinite(wrench[-1].wrench.force.z)


def test_simulated_arm_follows_the_servo_command_with_a_lag(ros):
    from safemav.sim.node import SimNode
    sim = ros.add(SimNode(overrides={"arm.enabled": True, "lockstep": False, "bind_port": 0,
                                     "mavlink_port": 14999}, context=ros.context))
    h = ros.node("sim_arm_test_helper")
    pub = h.create_publisher(ArmCommand, T.ARM_COMMAND, QOS_STREAM)
    joints, ee = [], []
    h.create_subscription(JointState, T.ARM_JOINT_STATES, joints.append, QOS_STREAM)
    h.create_subscription(PointStamped, T.GROUND_TRUTH_END_EFFECTOR, ee.append, QOS_STREAM)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and len(joints) > 5, 15.0)
    th0 = np.array(joints[-1].position)
    assert np.allclose(th0, sim.arm.delta.nominal_theta_rad, atol=1e-6)
    goal = th0 + np.array([0.3, -0.2, 0.1])
    k0 = len(joints)
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        pub.publish(ArmCommand(joint_angles_rad=[float(x) for x in goal]))
        spin_for(ros, 0.02)
    seq = np.array([j.position for j in joints[k0:]])
    assert len(seq) > 20
    # a lag, not a jump: the first sample after the command is still far from the goal ...
    assert np.abs(seq[0] - goal).max() > 0.05
    # ... and the servos get there
    assert np.abs(seq[-1] - goal).max() < 1e-3
    # the true pen tip is the forward kinematics of the reached angles, mounted on the body
    p = ee[-1].point
    r_BE = sim.arm.C_BA @ AK.forward(seq[-1], sim.arm.geo) + sim.arm.r_BA
    st = sim.plant.state
    expect = st.r_WB + quat.to_matrix(st.q_WB) @ r_BE
    assert np.allclose([p.x, p.y, p.z], expect, atol=2e-3)
    # out-of-limit goals are refused (the servo keeps its goal)
    pub.publish(ArmCommand(joint_angles_rad=[3.0, 0.0, 0.0]))
    spin_for(ros, 0.3)
    assert sim.diag.counters.get("rejected_arm_commands", 0) >= 1
    assert np.abs(np.array(joints[-1].position) - goal).max() < 1e-3
