"""Parameter schema of the linear MPC (thesis 3.4-3.5, 3.7.1).

The thesis gives the structure of the model (eq 3.3, 3.4, 3.26) but no numeric values for
c_x, c_y, c_z and the b coefficients, nor for the weights and envelope: those defaults are
marked ``assumed=True`` and chosen physically plausible (attitude loop natural frequency
~8 rad/s, damping 0.7; first-order attitude time constant 0.15 s; linear drag 0.1-0.2 1/s).
Thesis values: dt = 50 ms, horizon 1.0 s (AABM, 3.7.1), integral bounds 1.5 deg / 1.0 kg
(eq 3.27), T_ff = g (eq 3.5), 20 Hz position loop.

Cost convention: J = sum_k e_k' Q e_k + (u_k - u_ref_k)' R (u_k - u_ref_k)
                     + (u_k - u_{k-1})' R_d (u_k - u_{k-1}) + lambda 1's + rho/2 s's
with diagonal Q, R, R_d (weights on squared errors, i.e. Q = Q_thesis^2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from safemav.common.params import param, section
from safemav.common.vehicle import Vehicle


@dataclass(frozen=True)
class ModelCoeffs:
    """Coefficients of eq 3.3 (c_*), 3.4 (second order b_*) and 3.26 (first order b1_*)."""
    c_x: float = param(0.15, lo=0, hi=5, unit="1/s", assumed=True, doc="x linear drag, eq 3.3")
    c_y: float = param(0.15, lo=0, hi=5, unit="1/s", assumed=True, doc="y linear drag, eq 3.3")
    c_z: float = param(0.10, lo=0, hi=5, unit="1/s", assumed=True, doc="z linear drag, eq 3.3")
    # eq 3.4 (second order closed-loop attitude): w_n = 8 rad/s, zeta = 0.7, unit DC gain
    b_theta_theta: float = param(64.0, gt=0, hi=1e4, unit="1/s^2", assumed=True)
    b_theta_dtheta: float = param(11.2, gt=0, hi=1e3, unit="1/s", assumed=True)
    b_theta_r: float = param(64.0, gt=0, hi=1e4, unit="1/s^2", assumed=True)
    b_phi_phi: float = param(64.0, gt=0, hi=1e4, unit="1/s^2", assumed=True)
    b_phi_dphi: float = param(11.2, gt=0, hi=1e3, unit="1/s", assumed=True)
    b_phi_r: float = param(64.0, gt=0, hi=1e4, unit="1/s^2", assumed=True)
    # eq 3.26 (first order, AABM): tau = 0.15 s, unit DC gain
    b1_theta_theta: float = param(6.67, gt=0, hi=1e3, unit="1/s", assumed=True)
    b1_theta_r: float = param(6.67, gt=0, hi=1e3, unit="1/s", assumed=True)
    b1_phi_phi: float = param(6.67, gt=0, hi=1e3, unit="1/s", assumed=True)
    b1_phi_r: float = param(6.67, gt=0, hi=1e3, unit="1/s", assumed=True)


@dataclass(frozen=True)
class Weights:
    """Diagonal weights on squared errors (see module doc)."""
    q_pos_xy: float = param(60.0, lo=0, assumed=True, unit="1/m^2")
    q_pos_z: float = param(80.0, lo=0, assumed=True, unit="1/m^2")
    q_vel_xy: float = param(12.0, lo=0, assumed=True, unit="s^2/m^2")
    q_vel_z: float = param(12.0, lo=0, assumed=True, unit="s^2/m^2")
    q_att: float = param(5.0, lo=0, assumed=True, unit="1/rad^2")
    q_att_rate: float = param(0.2, lo=0, assumed=True, unit="s^2/rad^2", doc="second-order model only")
    r_att: float = param(30.0, gt=0, assumed=True, unit="1/rad^2")
    r_thrust: float = param(1.0, gt=0, assumed=True, unit="s^4/m^2")
    rd_att: float = param(20.0, lo=0, assumed=True, unit="1/rad^2", doc="input-rate smoothness")
    rd_thrust: float = param(0.5, lo=0, assumed=True, unit="s^4/m^2", doc="input-rate smoothness")
    terminal_factor: float = param(3.0, gt=0, hi=1e3, assumed=True, doc="Q_N = factor * Q")


@dataclass(frozen=True)
class Envelope:
    """Hard input bounds (eq 3.11) and soft state envelope G x <= h (eq 3.17-3.19)."""
    tilt_cmd_max_deg: float = param(30.0, gt=0, lt=80, unit="deg", assumed=True, doc="|theta_r|,|phi_r| hard")
    vert_acc_min: float = param(-5.0, lt=0, gt=-9.81, unit="m/s^2", assumed=True, doc="T^r lower bound")
    vert_acc_max: float = param(6.0, gt=0, hi=30, unit="m/s^2", assumed=True, doc="T^r upper bound")
    tilt_soft_max_deg: float = param(20.0, gt=0, lt=80, unit="deg", assumed=True,
                                     doc="soft |theta|,|phi| (far from the 90 deg gimbal lock)")
    vel_xy_soft_max: float = param(2.0, gt=0, hi=30, unit="m/s", assumed=True)
    vel_z_soft_max: float = param(1.0, gt=0, hi=10, unit="m/s", assumed=True)
    slack_linear: float = param(2.0e4, gt=0, assumed=True, doc="lambda of eq 3.17 (exact penalty)")
    slack_quadratic: float = param(1.0, gt=0, assumed=True,
                                   doc="rho: small quadratic slack weight keeping the QP strictly convex")
    slack_mode: str = param("stage", choices=("stage", "horizon"),
                            doc="stage: one slack per constraint and stage (eq 3.18); horizon: one per constraint")


@dataclass(frozen=True)
class Integral:
    """Bounded integral action of eq 3.27 (AABM)."""
    enabled: bool = param(True)
    k_att: float = param(0.3, lo=0, hi=10, unit="rad/(m s)", assumed=True, doc="Q_I for theta_I, phi_I")
    k_thrust: float = param(3.0, lo=0, hi=100, unit="1/s^3", assumed=True, doc="Q_I for T_I (vert. acc.)")
    att_max_deg: float = param(1.5, gt=0, hi=10, unit="deg", doc="thesis 3.7.1")
    mass_max_kg: float = param(1.0, gt=0, hi=10, unit="kg", doc="thesis 3.7.1: bound of T_I in kg-equivalent")
    active_err_max_m: float = param(0.15, gt=0, unit="m", assumed=True,
                                    doc="integrate only while |position error| is below this (anti wind-up)")


@dataclass(frozen=True)
class ThrustModel:
    """The collective thrust [N] the MPC commands. Its conversion to PX4's normalised thrust at the battery
    voltage (Fig 3.4) is the link's (``safemav.mavlink.core.ThrustCommandModel``, ``mavlink.thrust.*``)."""
    tilt_compensation: bool = param(True, assumed=True, doc="collective = m (T^r + g) / (cos phi cos theta)")


@dataclass(frozen=True)
class MpcParams:
    vehicle: Vehicle = section(Vehicle)
    model: str = param("aabm", choices=("second_order", "aabm"),
                       doc="eq 3.1-3.10 (second order attitude) or 3.7.1 (first order, AABM)")
    dt_s: float = param(0.05, gt=0, hi=0.5, unit="s", doc="thesis: 50 ms")
    horizon_steps: int = param(20, lo=1, hi=200, doc="thesis AABM: 1.0 s / 50 ms = 20")
    coeffs: ModelCoeffs = section(ModelCoeffs)
    weights: Weights = section(Weights)
    envelope: Envelope = section(Envelope)
    integral: Integral = section(Integral)
    thrust: ThrustModel = section(ThrustModel)
    yaw_rate_gain: float = param(1.5, lo=0, hi=20, unit="1/s", assumed=True,
                                 doc="yaw_rate_cmd = yaw_rate_ref + gain * wrap(yaw_ref - yaw)")
    max_iterations: int = param(400, lo=10, hi=100000, doc="active-set iteration cap per axis QP")
    warm_start: bool = param(True, doc="start each axis QP from the previous tick's optimal active set, one "
                                       "stage on (same optimum; fewer iterations while constraints are active)")

    def validate(self):
        if self.envelope.tilt_soft_max_deg > self.envelope.tilt_cmd_max_deg + 30.0:
            raise ValueError("envelope.tilt_soft_max_deg must not exceed tilt_cmd_max_deg by more than 30 deg")
        if self.dt_s * self.horizon_steps > 10.0:
            raise ValueError("horizon dt_s * horizon_steps must be <= 10 s")

    @property
    def n_att(self) -> int:
        return 2 if self.model == "second_order" else 1

    @property
    def integral_att_max_rad(self) -> float:
        return math.radians(self.integral.att_max_deg)

    @property
    def integral_thrust_max(self) -> float:
        """T_I bound as vertical acceleration (m/s^2): 1 kg-equivalent of weight on this mass."""
        return self.integral.mass_max_kg * 9.81 / self.vehicle.mass_kg


# the node's schema (what the shipped parameter file holds): pure, so that harnesses and other plants load
# the shipped files without ROS (issue 20)
@dataclass(frozen=True)
class MpcNodeParams(MpcParams):
    rate_hz: float = param(20.0, gt=0, hi=1000, unit="Hz", doc="solve rate (thesis: 20 Hz position loop)")
    output_rate_hz: float = param(100.0, gt=0, hi=1000, unit="Hz",
                                  doc="setpoint rate: the last solve is re-sent in between (PX4 stream, lockstep)")
    state_timeout_s: float = param(0.1, gt=0, hi=5, unit="s", doc="older odometry → stop commanding")
    tick_deadline_ms: float = param(10.0, gt=0, hi=1000, unit="ms",
                                    doc="a solve longer than this is a deadline miss (counted, reported)")
    use_rates: bool = param(False, doc="send the yaw-rate command as feed-forward body rate (w_b, use_rates)")
    reset_when_disarmed: bool = param(True, doc="reset the MPC (integral terms) while the FCU is disarmed")

    def validate(self):
        super().validate()
        if self.output_rate_hz < self.rate_hz - 1e-9:
            raise ValueError("output_rate_hz must be >= rate_hz")
