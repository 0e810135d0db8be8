"""``safemav identify`` on an MCAP recording: /odometry + /attitude_setpoint of a (synthetic) flight,
written as the recorder writes them, give the same coefficients as the raw signals."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from safemav_interfaces.msg import AttitudeThrust

from safemav.common import quat
from safemav.common.rosconv import fill_odometry
from safemav.common.rosnode import s_to_stamp
from safemav.common.vehicle import G
from safemav.mpc import identify as idf
from safemav.mpc.params import MpcParams
from safemav.record.bag import BagWriter
from safemav.record.schema import ros2msg_schema

TRUE = dict(dataclasses.asdict(MpcParams().coeffs))
TRUE.update(c_x=0.23, c_y=0.12, c_z=0.31, b_theta_theta=49.0, b_theta_dtheta=9.8, b_theta_r=47.0,
            b_phi_phi=81.0, b_phi_dphi=12.6, b_phi_r=83.0)
MASS = 1.871


def write_flight(path, sig, t0=100.0, yaw=0.4):
    """Odometry (pose in W, twist in B) and setpoints at the signals' rate."""
    w = BagWriter(path)
    w.add_topic("/odometry", "nav_msgs/msg/Odometry", ros2msg_schema("nav_msgs/msg/Odometry"))
    w.add_topic("/attitude_setpoint", "safemav_interfaces/msg/AttitudeThrust",
                ros2msg_schema("safemav_interfaces/msg/AttitudeThrust"))
    c, s = math.cos(yaw), math.sin(yaw)
    for k, t in enumerate(sig["t"]):
        ts = t0 + t
        vN = sig["v_N"][k]
        vW = np.array([c * vN[0] - s * vN[1], s * vN[0] + c * vN[1], vN[2]])
        q = quat.from_euler(sig["phi"][k], sig["theta"][k], yaw)
        m = fill_odometry(Odometry(), s_to_stamp(ts), np.zeros(3), q, vW, np.zeros(3))
        ns = int(round(ts * 1e9))
        w.write("/odometry", serialize_message(m), ns)
        a = AttitudeThrust()
        a.header.stamp = s_to_stamp(ts)
        qc = quat.from_euler(sig["phi_cmd"][k], sig["theta_cmd"][k], yaw)
        a.q_wb.x, a.q_wb.y, a.q_wb.z, a.q_wb.w = (float(x) for x in qc)
        tz = math.cos(sig["phi_cmd"][k]) * math.cos(sig["theta_cmd"][k])
        a.thrust_n = MASS * (sig["az_cmd"][k] + G) / tz
        w.write("/attitude_setpoint", serialize_message(a), ns)
    w.close()


def test_identify_from_mcap_matches_the_raw_signals(tmp_path):
    raw = idf.synthetic_flight(TRUE, duration_s=40.0, dt=0.01, seed=3)
    path = tmp_path / "flight.mcap"
    write_flight(path, raw)
    sig = idf.load_signals(path)
    assert len(sig["t"]) == pytest.approx(len(raw["t"]), abs=2)
    n = min(len(sig["t"]), len(raw["t"]))
    assert np.allclose(sig["theta_cmd"][:n], raw["theta_cmd"][:n], atol=1e-6)
    assert np.allclose(sig["az_cmd"][:n], raw["az_cmd"][:n], atol=1e-6)
    assert np.allclose(sig["theta"][:n], raw["theta"][:n], atol=1e-6)
    ident = idf.identify(sig)
    p = ident.params()
    for k in ("c_x", "c_y", "c_z"):
        assert p[f"coeffs.{k}"] == pytest.approx(TRUE[k], rel=0.1, abs=0.015), k
    for k in ("b_theta_theta", "b_theta_dtheta", "b_theta_r", "b_phi_phi", "b_phi_dphi", "b_phi_r"):
        assert p[f"coeffs.{k}"] == pytest.approx(TRUE[k], rel=0.06), k
    assert idf.main([str(path)]) == 0
    assert idf.main([str(tmp_path / "missing.mcap")]) == 2
