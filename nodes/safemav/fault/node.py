"""Fault node: the motor-health EKF at IMU rate (thesis 4.7).

Inputs: /imu (gyro and body-z specific force), /motor_commands (the allocation's reference thrusts
f_r, capped at what the motors can deliver at the /battery voltage), /odometry (to remove the
estimator's gyro bias, and its height: the filter is held on the ground and starts afresh at each
lift-off, ``ground_hold``), /fcu/state (it runs while armed only).  Output: /motor_health with L(h) ± 3σ and the
latched failed flags; a detection is a /diagnostics event.
"""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from safemav_interfaces.msg import FcuState, MotorCommands, MotorHealth
from sensor_msgs.msg import BatteryState, Imu

from safemav.common import topics as T
from safemav.common.rosnode import ERROR, OK, QOS_LATCHED, QOS_STREAM, SafemavNode, finite, run_node, stamp_to_s

from .core import HealthEkf, deliverable, thrust_caps
from .params import FaultNodeParams


# a stamp older than this on the node's clock is not the process running late but another clock (a recording
# replayed without its /clock): the timing rules below leave it alone
_LAG_MAX_S = 1.0


class FaultNode(SafemavNode):
    schema = FaultNodeParams

    def __init__(self, overrides: dict | None = None, **kwargs):
        super().__init__("fault", overrides=overrides, **kwargs)
        self.core = HealthEkf(self.p)
        self.f_ref = np.zeros(6)
        self.t_ref = -1e9
        self.history: list = []     # (stamp, f_ref): the command in force at an IMU stamp is looked up
        self.bias = np.zeros(3)
        self.t_last = None
        self.last_gyro = {}
        self.pub = self.create_publisher(MotorHealth, T.MOTOR_HEALTH, QOS_STREAM)
        self.create_subscription(Imu, T.IMU, self._on_imu, QOS_STREAM)
        self.create_subscription(MotorCommands, T.MOTOR_COMMANDS, self._on_cmd, QOS_STREAM)
        self.create_subscription(Odometry, T.ODOMETRY, self._on_odom, QOS_STREAM)
        self.create_subscription(FcuState, T.FCU_STATE, self._on_fcu, QOS_LATCHED)
        self.create_subscription(BatteryState, T.BATTERY, self._on_battery, 10)
        self.armed = False
        self.z = float("nan")           # newest /odometry height, m
        self.z_armed = float("nan")     # the height when armed (the ground under the vehicle)
        self.airborne = False
        self._n_pub = 0
        self.voltage = float("nan")     # no reading yet: f_r is taken as deliverable
        self.caps = thrust_caps(self.p.vehicle.propulsion, self.voltage)
        self.msg = MotorHealth()

    def _on_battery(self, m: BatteryState) -> None:
        if np.isfinite(m.voltage) and m.voltage > 0:
            self.voltage = float(m.voltage)
            self.caps = thrust_caps(self.p.vehicle.propulsion, self.voltage)   # once per reading, not at 400 Hz

    def _on_fcu(self, m: FcuState) -> None:
        if not m.connected:
            return                          # link down: keep what we knew (a glitch must not reset a failure)
        armed = bool(m.armed)
        if armed and not self.armed:
            self.core.reset()               # a new flight starts from healthy motors
            self.t_last = None
            self.z_armed = self.z
            self.airborne = False
            self.diag.event(OK, "armed: motor health estimation running")
        elif self.armed and not armed:
            self.diag.event(OK, "disarmed: motor health estimation paused")
        self.armed = armed

    def _on_cmd(self, m: MotorCommands) -> None:
        f = np.array(m.thrust_n, dtype=float)
        if f.shape != (6,) or not finite(f):
            self.diag.count("rejected_commands")
            return
        # a command acts after its stamp (the state it was computed from) and not before it was computed:
        # behind the vehicle (real time on a loaded computer, issue 18) the two differ by tens of ms, and
        # pairing the IMU of those ms with a command not yet sent read as a motor failure
        t, now = stamp_to_s(m.header.stamp), self.now_s()
        if t < now < t + _LAG_MAX_S:
            t = now
        self.history.append((t, f))
        if len(self.history) > 16:
            self.history.pop(0)
        self.f_ref = f
        self.t_ref = t

    def _on_odom(self, m: Odometry) -> None:
        z = m.pose.pose.position.z
        if np.isfinite(z):
            self.z = float(z)
            if self.armed and not np.isfinite(self.z_armed):
                self.z_armed = self.z        # armed before the first state estimate
        g = self.last_gyro.get((m.header.stamp.sec, m.header.stamp.nanosec))
        if g is None:
            return
        w = m.twist.twist.angular
        b = g - np.array([w.x, w.y, w.z])
        if finite(b):
            k = min(1.0, (1.0 / 400.0) / self.p.bias_filter_s)
            self.bias += k * (b - self.bias)

    def _command_at(self, t: float):
        """The newest reference thrusts stamped before t (a command acts after its stamp)."""
        for tc, f in reversed(self.history):
            if tc < t:
                return f, tc
        return self.f_ref, self.t_ref

    def _on_imu(self, m: Imu) -> None:
        t = stamp_to_s(m.header.stamp)
        g = np.array([m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z])
        key = (m.header.stamp.sec, m.header.stamp.nanosec)
        self.last_gyro[key] = g
        if len(self.last_gyro) > 8:
            self.last_gyro.pop(next(iter(self.last_gyro)))
        if self.t_last is None or t <= self.t_last:
            self.t_last = t
            return
        dt, self.t_last = t - self.t_last, t
        f_ref, t_ref = self._command_at(t)
        # motors not commanded (on the ground / disarmed), or disarmed (the motors are stopped whatever f_r
        # says): nothing to learn. The estimate as it stands is still published at the IMU rate, so that a
        # ground station tells "disarmed, held" from "the monitor is gone" (issue 18: /motor_health at 400 Hz)
        if (t - t_ref > self.p.command_timeout_s or not np.any(np.abs(f_ref) > 0)
                or (self.p.require_armed and not self.armed)):
            self._publish(m, self.core.current())
            return
        f_ref = deliverable(f_ref, self.p.vehicle.propulsion, self.voltage, self.caps)   # a sagging battery caps them
        # behind the vehicle (the sample is older than hold_when_behind_s on the graph clock when it is taken):
        # commands and IMU are paired with tens of ms of timing error and the control is degraded: no motor is
        # declared from such data, the filter runs on and decides on the first timely sample (issue 18)
        hold = 0 < self.p.hold_when_behind_s < self.now_s() - t < _LAG_MAX_S
        if hold:
            self.diag.count("held_behind")
        # False while either height is unknown; half the height to come down again (no flicker at touchdown)
        airborne = self.z - self.z_armed > self.p.airborne_height_m * (0.5 if self.airborne else 1.0)
        if airborne != self.airborne:
            if airborne and not self.core.failed.any():
                self.core.reset()           # lift-off: what the filter saw on the ground is no evidence
            self.diag.event(OK, "airborne: motor health estimation running" if airborne else
                            "on the ground: motor health estimation held")
            self.airborne = airborne
        if self.p.ground_hold and not airborne:
            # on the ground, with the thrust ramping up, m a_z stays g while sum f_r passes the weight: a
            # heavier vehicle or weaker propellers read as a deficit there that drove two motors' L to 0.4
            # before lift-off (robustness campaign, -15 % thrust). Nothing to learn: hold, publish as is.
            est = self.core.current()
        else:
            est = self.core.step(dt, f_ref, g - self.bias, m.linear_acceleration.z, hold=hold, learn_scale=airborne)
        if est.rejected:
            self.diag.count("rejected_imu")
            return
        for i in est.newly_failed:
            iso = est.isolation
            why = (f"isolated (EKF choice {iso['suggested'] + 1}, onset {iso['onset_ago_s'] * 1e3:.0f} ms ago, "
                   f"gain {iso['gain']:.0f})" if iso else f"L(h+3σ) = {est.L_hi[i]:.3f} < {self.p.fail_threshold}")
            self.diag.event(ERROR, f"motor {i + 1} failed: {why}")
        if est.isolation is not None and not est.newly_failed:
            self.diag.count("isolation_no_failure")   # the no-failure model won: a false alarm avoided
        self._publish(m, est)

    def _publish(self, m: Imu, est) -> None:
        msg = self.msg
        msg.header.stamp = m.header.stamp
        msg.health = [float(x) for x in est.L]
        msg.health_lower = [float(x) for x in est.L_lo]
        msg.health_upper = [float(x) for x in est.L_hi]
        msg.failed = [bool(x) for x in est.failed]
        msg.thrust_est_n = [float(x) for x in est.f]
        self.pub.publish(msg)
        self._n_pub += 1
        if self._n_pub % 400 == 0:                          # about once a second
            self.diag.set("thrust_scale", f"{est.thrust_scale:.3f}")
        self.diag.status(ERROR if est.failed.any() else OK,
                         "failed: " + ",".join(str(i + 1) for i in np.flatnonzero(est.failed)) if est.failed.any()
                         else "all motors healthy")


def main(argv=None):
    return run_node(FaultNode, argv)
