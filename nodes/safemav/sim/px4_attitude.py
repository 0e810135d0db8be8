"""The emulated PixRacer's own attitude estimate (issue 19: the inner loop must not fly on the truth).

PX4's attitude and rate loops run on PX4's estimate, not on the vehicle's state: the gyro through a
low-pass filter (IMU_GYRO_CUTOFF) and an attitude that the gyro propagates and the accelerometer and an
external heading correct. This is the complementary filter of PX4's ``attitude_estimator_q``
(src/modules/attitude_estimator_q: ATT_W_ACC, ATT_W_EXT_HDG, ATT_W_GYRO_BIAS, ATT_BIAS_MAX, and
ATT_ACC_COMP, which removes the vehicle's own acceleration from the accelerometer with a velocity
reference), written in ENU/FLU:

    corr_B = w_acc * (f_B x k_B)  +  w_hdg * C_WB^T [0, 0, wrap(yaw_ext - yaw)]     [rad/s]
    k_B    = C_WB^T e_z                    (the estimate's "up" in the body)
    f_B    = normalize(acc_B - C_WB^T a_W)  (measured "up": specific force less the known acceleration)
    b     += w_bias * corr_B * dt,  |b| <= bias_max                                  [rad/s]
    q_WB  <- q_WB (x) exp(0.5 (gyro_B + b + corr_B) dt)

The sensors are the plant's IMU with its true biases and white noise of the plant's densities, drawn
at the rate loop's rate from a generator of its own (the MAVLink IMU stream is another draw of the same
sensor model); the emulator starts the bias at the plant's (PX4's gyro calibration) and the attitude at
the plant's. What it leaves out: EKF2's fusion of the vision pose (position and velocity stay the
plant's, the heading reference is the true yaw), vibration, magnetometer disturbances.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.params import param


@dataclass(frozen=True)
class Px4AttitudeParams:
    enabled: bool = param(True, doc="the rate and attitude loops run on this estimate (false: on the plant's "
                                    "true attitude and rates, the perfect inner loop of earlier sessions)")
    gyro_cutoff_hz: float = param(40.0, gt=1, hi=500, unit="Hz", doc="IMU_GYRO_CUTOFF (PX4 default 40 Hz): "
                                                                        "first-order low-pass on the rate loop's gyro")
    w_acc: float = param(0.2, lo=0, hi=10, unit="1/s", doc="ATT_W_ACC (PX4 default 0.2)")
    w_ext_hdg: float = param(0.1, lo=0, hi=10, unit="1/s", doc="ATT_W_EXT_HDG (PX4 default 0.1): vision heading")
    w_gyro_bias: float = param(0.1, lo=0, hi=10, unit="1/s", doc="ATT_W_GYRO_BIAS (PX4 default 0.1)")
    bias_max: float = param(0.05, lo=0, hi=1, unit="rad/s", doc="ATT_BIAS_MAX (PX4 default 0.05)")
    acc_comp: bool = param(True, doc="ATT_ACC_COMP: subtract the vehicle's acceleration (PX4: from GPS or "
                                     "vision velocity; here the plant's) from the accelerometer")


class Px4Attitude:
    """Pure: call :meth:`update` with dt and the sensor readings; read ``q_WB`` and ``w_B``."""

    def __init__(self, p: Px4AttitudeParams):
        self.p = p
        self.reset(np.array([0.0, 0.0, 0.0, 1.0]))

    def reset(self, q_WB: np.ndarray, w_B: np.ndarray | None = None) -> None:
        self.q_WB = np.asarray(q_WB, dtype=float) / np.linalg.norm(q_WB)
        self.w_B = np.zeros(3) if w_B is None else np.asarray(w_B, dtype=float).copy()   # filtered, bias-corrected
        self.bias_B = np.zeros(3)       # PX4's sign: the correction added to the gyro [rad/s]

    def update(self, dt: float, gyro_B: np.ndarray, acc_B: np.ndarray, a_W: np.ndarray | None = None,
               yaw_ext: float | None = None) -> None:
        """One step of dt [s]: gyro [rad/s], accelerometer specific force [m/s^2] (FLU), the vehicle's
        acceleration in the world [m/s^2] (ATT_ACC_COMP; None = 0) and an external heading [rad]."""
        p = self.p
        q = self.q_WB
        C = quat.to_matrix(q)
        corr = np.zeros(3)
        f = np.asarray(acc_B, dtype=float)
        if p.acc_comp and a_W is not None:
            f = f - C.T @ np.asarray(a_W, dtype=float)
        nf = float(np.linalg.norm(f))
        if p.w_acc > 0 and nf > 1e-3:
            k = C[2, :]                             # C^T e_z: the estimate's up in the body
            fn = f / nf
            corr += p.w_acc * np.array([fn[1] * k[2] - fn[2] * k[1], fn[2] * k[0] - fn[0] * k[2],
                                        fn[0] * k[1] - fn[1] * k[0]])
        if p.w_ext_hdg > 0 and yaw_ext is not None:
            corr += p.w_ext_hdg * quat.wrap_pi(yaw_ext - quat.yaw(q)) * C[2, :]
        if p.w_gyro_bias > 0:
            self.bias_B = np.clip(self.bias_B + p.w_gyro_bias * corr * dt, -p.bias_max, p.bias_max)
        rates = np.asarray(gyro_B, dtype=float) + self.bias_B
        w = rates + corr
        ang = float(np.linalg.norm(w)) * dt
        if ang > 1e-12:
            ax = w / np.linalg.norm(w)
            s = math.sin(0.5 * ang)
            dq = np.array([ax[0] * s, ax[1] * s, ax[2] * s, math.cos(0.5 * ang)])
            q = quat.multiply(q, dq)
            self.q_WB = q / np.linalg.norm(q)
        a = 1.0 - math.exp(-2.0 * math.pi * p.gyro_cutoff_hz * dt)      # first-order low-pass
        self.w_B = self.w_B + a * (rates - self.w_B)
