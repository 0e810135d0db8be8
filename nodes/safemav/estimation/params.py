"""Parameters of the IMU + pose error-state EKF (thesis 2.4.1, eq 2.18-2.27).

The thesis gives the model (eq 2.19-2.26) but no numeric noise values; every number below is
therefore an assumption, chosen for the mRo PixRacer IMU (ICM-20608 / MPU-9250, soft-mounted, with
the datasheet densities inflated for propeller vibration) and a Vicon-class motion-capture system.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from safemav.common import topics as T
from safemav.common.params import param, section


@dataclass(frozen=True)
class ImuParams:
    """Continuous-time noise densities of eq 2.19 / Q_c of eq 2.21 and input sanity limits."""
    rate_hz: float = param(400.0, gt=0, hi=10000, unit="Hz", doc="nominal IMU rate (thesis: 400 Hz)")
    gyro_noise_density: float = param(3.0e-3, gt=0, hi=1.0, unit="rad/s/sqrt(Hz)", assumed=True,
                                      doc="sigma_omega; ICM-20608 datasheet 1.4e-4, inflated for vibration")
    acc_noise_density: float = param(3.0e-2, gt=0, hi=10.0, unit="m/s^2/sqrt(Hz)", assumed=True,
                                     doc="sigma_a; datasheet ~2e-3, inflated for vibration")
    gyro_bias_rw: float = param(1.0e-4, gt=0, hi=1.0, unit="rad/s^2/sqrt(Hz)", assumed=True,
                                doc="sigma_b_omega: gyro bias random walk (eq 2.19d)")
    acc_bias_rw: float = param(1.0e-3, gt=0, hi=10.0, unit="m/s^3/sqrt(Hz)", assumed=True,
                               doc="sigma_b_a: accelerometer bias bounded random walk (eq 2.19e)")
    acc_bias_tau_s: float = param(600.0, gt=0, hi=1e6, unit="s", assumed=True,
                                  doc="tau of the accelerometer bias bounded random walk (eq 2.19e)")
    acc_max: float = param(16 * 9.81, gt=0, unit="m/s^2", assumed=True,
                           doc="samples beyond this norm are rejected (ICM-20608 +-16 g range)")
    gyro_max: float = param(math.radians(2000.0), gt=0, unit="rad/s", assumed=True,
                            doc="samples beyond this norm are rejected (+-2000 deg/s range)")
    max_gap_s: float = param(0.05, gt=0, hi=10, unit="s", assumed=True,
                             doc="an IMU gap longer than this is counted (still integrated in one step)")
    clock_reset_jump_s: float = param(1.0, gt=0, unit="s", assumed=True,
                                      doc="a stamp this far before the newest one counts as a clock reset")
    clock_reset_after: int = param(20, lo=1, hi=100000, assumed=True,
                                   doc="this many consecutive clock-reset samples restart the time base"
                                       " (biases and calibration are kept)")


@dataclass(frozen=True)
class PoseParams:
    """Pose measurement model (eq 2.24) and its robustness handling."""
    sigma_r_m: float = param(2.0e-3, gt=0, hi=10, unit="m", assumed=True,
                             doc="sigma_r~ of eq 2.24a (position noise per axis)")
    sigma_q_rad: float = param(5.0e-3, gt=0, hi=1, unit="rad", assumed=True,
                               doc="sigma_q~ of eq 2.24b (orientation noise per axis)")
    chi2_gate: float = param(22.46, gt=0, unit="-", assumed=True,
                             doc="NIS gate on the 6-dof residual (chi2, 6 dof, 99.9 % quantile)")
    buffer_s: float = param(0.25, gt=0, hi=5.0, unit="s", assumed=True,
                            doc="IMU/state history kept for delayed or out-of-order poses")
    max_future_s: float = param(0.02, lo=0, hi=1.0, unit="s", assumed=True,
                                doc="a pose stamped up to this far ahead of the newest IMU sample waits"
                                    " for the IMU; further ahead it is rejected")
    reinit_after_outliers: int = param(50, lo=1, hi=100000, assumed=True,
                                       doc="this many consecutive gate rejections re-initialise the filter")
    max_quat_norm_error: float = param(0.1, gt=0, lt=1, unit="-", assumed=True,
                                       doc="reject a pose whose quaternion norm differs from 1 by more")
    max_abs_position_m: float = param(1.0e4, gt=0, unit="m", assumed=True,
                                      doc="reject a pose whose position is beyond this")


@dataclass(frozen=True)
class InitParams:
    """Initial covariances (standard deviations) and initialisation from the first two poses."""
    sigma_v_mps: float = param(0.3, gt=0, hi=100, unit="m/s", assumed=True,
                               doc="floor of the initial velocity sigma (finite difference of 2 poses)")
    sigma_bg_rps: float = param(5.0e-3, gt=0, hi=1, unit="rad/s", assumed=True,
                                doc="initial gyro bias sigma (after the PX4 start-up calibration)")
    sigma_ba_mps2: float = param(5.0e-2, gt=0, hi=10, unit="m/s^2", assumed=True,
                                 doc="initial accelerometer bias sigma")
    estimate_calibration: bool = param(True, doc="estimate S_r_V, q_SV (thesis); false keeps them at"
                                                   " extrinsics.r_SV_m / q_SV (zero covariance)")
    sigma_r_SV_m: float = param(1.0e-2, gt=0, hi=10, unit="m", assumed=True,
                                doc="initial sigma of the calibration position S_r_V (offset known from"
                                    " CAD to ~1 cm); without rotation S_r_V is not observable and its"
                                    " estimate wanders within about this sigma")
    sigma_theta_SV_rad: float = param(3.0e-2, gt=0, hi=3, unit="rad", assumed=True,
                                      doc="initial sigma of the calibration orientation q_SV")
    max_pair_dt_s: float = param(0.1, gt=0, hi=10, unit="s", assumed=True,
                                 doc="the two initialising poses must be at most this far apart")
    max_accel_mps2: float = param(5.0, gt=0, hi=100, unit="m/s^2", assumed=True,
                                  doc="acceleration allowed for when sizing the initial velocity sigma")


@dataclass(frozen=True)
class TimeoutParams:
    """Status rules (see Eskf.status)."""
    degraded_s: float = param(0.1, gt=0, unit="s", assumed=True,
                              doc="no accepted pose for longer than this -> 'degraded'")
    lost_s: float = param(1.0, gt=0, unit="s", assumed=True,
                          doc="no accepted pose for longer than this -> 'lost' (next pose re-initialises)")
    imu_s: float = param(0.05, gt=0, unit="s", assumed=True,
                         doc="no IMU sample for longer than this -> 'lost'")
    max_extrapolation_s: float = param(0.02, lo=0, hi=1, unit="s", assumed=True,
                                       doc="output(t) extrapolates at most this far beyond the newest IMU"
                                           " sample")

    def validate(self):
        if self.lost_s <= self.degraded_s:
            raise ValueError("lost_s must be greater than degraded_s")


@dataclass(frozen=True)
class ExtrinsicParams:
    """T_BS (IMU frame S in body frame B) and the initial calibration state S_r_V, q_SV."""
    r_BS_m: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-2, hi=2, unit="m", assumed=True,
                                      doc="B_r_S: position of the IMU in B (thesis gives none; 0 = IMU at"
                                          " the CoM, as in the simulator where S = B)")
    q_BS: tuple[float, ...] = param([0.0, 0.0, 0.0, 1.0], length=4, lo=-1, hi=1,
                                    doc="q_BS [x, y, z, w]: IMU frame S to body B (S is FLU after the"
                                        " MAVLink FRD->FLU conversion)")
    r_SV_m: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-2, hi=2, unit="m", assumed=True,
                                      doc="initial S_r_V: mocap frame V origin in S")
    q_SV: tuple[float, ...] = param([0.0, 0.0, 0.0, 1.0], length=4, lo=-1, hi=1, assumed=True,
                                    doc="initial q_SV [x, y, z, w]")

    def validate(self):
        for name in ("q_BS", "q_SV"):
            n = math.sqrt(sum(c * c for c in getattr(self, name)))
            if abs(n - 1.0) > 1e-3:
                raise ValueError(f"{name} must be a unit quaternion (norm {n:.6f})")


@dataclass(frozen=True)
class EstimationParams:
    """Everything the Eskf needs (ROS parameters ``estimation.<section>.<key>``)."""
    imu: ImuParams = section(ImuParams)
    pose: PoseParams = section(PoseParams)
    init: InitParams = section(InitParams)
    timeouts: TimeoutParams = section(TimeoutParams)
    extrinsics: ExtrinsicParams = section(ExtrinsicParams)
    gravity_mps2: float = param(9.81, gt=9.7, lt=9.9, unit="m/s^2", doc="|W_g| (thesis: 9.81)")

    def validate(self):
        if self.pose.buffer_s * self.imu.rate_hz > 20000:
            raise ValueError("pose.buffer_s * imu.rate_hz must be <= 20000 samples")
        if self.pose.buffer_s * self.imu.rate_hz < 2:
            raise ValueError("pose.buffer_s must hold at least 2 IMU samples")


# the node's schema (what the shipped parameter file holds): pure, so that harnesses and other plants load
# the shipped files without ROS (issue 20)
@dataclass(frozen=True)
class EstimationNodeParams(EstimationParams):
    publish_every: int = param(1, lo=1, hi=100, doc="publish /odometry every n-th IMU sample (1 = IMU rate)")
    pose_topic: str = param(T.MOCAP_POSE)
    lockstep_echo: bool = param(False, doc="simulation in lockstep only: after each pose, publish its stamp on "
                                           "/sim/lockstep/pose so that the simulator holds its clock until "
                                           "the pose is fused (the scenario runner sets it; off on a vehicle)")
