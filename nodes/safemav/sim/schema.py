"""Parameter schema of the simulated vehicle (``sim: ros__parameters: plant: {...}``).

The simulator takes the controllers' :class:`safemav.common.vehicle.Vehicle` (geometry, motor
coefficients, eq 2.9 PWM curves) and this :class:`PlantParams`, which holds what the controllers
do not model (motor dynamics, drag, battery, wind, sensors) and the deliberate model/plant mismatch
(mass scale, a *physical* inertia tensor, CoM offset, per-motor thrust scale).

Values the thesis does not give are marked ``assumed=True``; the reason is in ``doc``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safemav.common.params import param, section
from safemav.common.vehicle import Vehicle


@dataclass(frozen=True)
class MotorDynamics:
    tau_up_s: float = param(0.030, gt=0.001, hi=0.5, unit="s", assumed=True,
                            doc="first-order spin-up time constant (brief: ~30 ms)")
    tau_down_s: float = param(0.045, gt=0.001, hi=0.5, unit="s", assumed=True,
                              doc="spin-down time constant; ESCs without active braking are slower down")
    tau_reverse_s: float = param(0.120, gt=0.001, hi=2.0, unit="s", assumed=True,
                                 doc="braking time constant when the opposite direction is commanded (4.5.3)")
    omega_stall_radps: float = param(60.0, gt=0, hi=500, unit="rad/s", assumed=True,
                                     doc="below this speed a braking motor counts as stopped")
    restart_delay_s: float = param(0.050, lo=0, hi=1.0, unit="s", assumed=True,
                                   doc="sensorless ESC re-synchronisation after a reversal")
    rotor_inertia_kgm2: float = param(6.0e-5, lo=0, hi=1e-2, unit="kg m^2", assumed=True,
                                      doc="propeller + motor bell; 12 g 9.5in prop ~ mL^2/12 + bell")
    command_delay_s: float = param(0.0, lo=0, hi=0.15, unit="s", assumed=True,
                                   doc="dead time from the flight controller's mixer output to the ESCs "
                                       "(PWM/OneShot frame + ESC input filter); 0 = none")

    def validate(self):
        if self.tau_reverse_s <= self.tau_up_s:
            raise ValueError("tau_reverse_s must exceed tau_up_s (reversal is markedly slower, thesis 4.5.3)")


@dataclass(frozen=True)
class Drag:
    rotor_drag_coeff: float = param(8.0e-5, lo=0, hi=1e-2, unit="N s/(m rad)", assumed=True,
                                    doc="per-rotor induced drag F = -k |omega| v_air,xy (Faessler 2017 form)")
    body_cda_m2: tuple[float, ...] = param([0.04, 0.04, 0.08], length=3, lo=0, hi=2.0, unit="m^2",
                                           assumed=True, doc="body drag coefficient x area along x, y, z of B")
    air_density_kgm3: float = param(1.225, gt=0, hi=2.0, unit="kg/m^3")


@dataclass(frozen=True)
class Battery:
    cells: int = param(4, gt=0, hi=14, assumed=True, doc="4S LiPo (DJI E310 ESC range; eq 2.9 table 13.2-16.8 V)")
    capacity_mah: float = param(5000.0, gt=10, hi=1e5, unit="mAh", assumed=True)
    soc_init: float = param(1.0, gt=0, hi=1, doc="state of charge at start")
    r0_ohm: float = param(0.025, lo=0, hi=1, unit="ohm", assumed=True, doc="series resistance (pack + wiring)")
    r1_ohm: float = param(0.012, lo=0, hi=1, unit="ohm", assumed=True, doc="polarisation RC pair resistance")
    c1_farad: float = param(1500.0, gt=0, hi=1e6, unit="F", assumed=True, doc="polarisation RC capacitance (tau 18 s)")
    ocv_cell_v: tuple[float, ...] = param([3.30, 3.55, 3.65, 3.70, 3.74, 3.78, 3.83, 3.89, 3.96, 4.06, 4.20],
                                          length=11, gt=2.5, hi=4.4, unit="V", assumed=True,
                                          doc="open-circuit cell voltage at SoC 0, 0.1, ..., 1 (typical LiPo)")
    drive_efficiency: float = param(0.72, gt=0.1, hi=1, assumed=True,
                                    doc="mechanical shaft power / electrical power of ESC + motor")
    avionics_power_w: float = param(45.0, lo=0, hi=500, unit="W", assumed=True,
                                    doc="NUC (< 40 W, thesis 2.2.1) + PixRacer + sensors")

    def validate(self):
        if any(b < a for a, b in zip(self.ocv_cell_v, self.ocv_cell_v[1:])):
            raise ValueError("ocv_cell_v must be non-decreasing with SoC")


@dataclass(frozen=True)
class Wind:
    steady_mps: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-30, hi=30, unit="m/s",
                                          doc="mean wind in W (ENU)")
    gust_sigma_mps: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=0, hi=10, unit="m/s",
                                              doc="gust standard deviation per W axis (0 = no gusts)")
    gust_length_m: tuple[float, ...] = param([30.0, 30.0, 10.0], length=3, gt=0.1, hi=1000, unit="m",
                                             assumed=True, doc="Dryden-like scale length; tau = L / max(V_air, 1)")


@dataclass(frozen=True)
class Imu:
    enabled: bool = param(True, doc="false: imu() returns the exact specific force and rate")
    rate_hz: float = param(400.0, gt=1, hi=2000, unit="Hz", doc="sample rate (thesis: 400 Hz)")
    acc_noise_density: float = param(2.0e-2, lo=0, hi=1, unit="m/s^2/sqrt(Hz)", assumed=True,
                                     doc="sigma_a of eq 2.19, incl. vibration (soft-mounted PixRacer)")
    gyro_noise_density: float = param(1.0e-3, lo=0, hi=1, unit="rad/s/sqrt(Hz)", assumed=True,
                                      doc="sigma_omega of eq 2.19")
    acc_bias_rw: float = param(1.0e-3, lo=0, hi=1, unit="m/s^3/sqrt(Hz)", assumed=True, doc="sigma_ba, eq 2.19e")
    gyro_bias_rw: float = param(2.0e-5, lo=0, hi=1, unit="rad/s^2/sqrt(Hz)", assumed=True, doc="sigma_bw, eq 2.19d")
    acc_bias_tau_s: float = param(3600.0, gt=0, unit="s", assumed=True, doc="tau of the bounded random walk, eq 2.19e")
    acc_bias_init_sigma: float = param(0.05, lo=0, hi=2, unit="m/s^2", assumed=True)
    gyro_bias_init_sigma: float = param(0.005, lo=0, hi=0.5, unit="rad/s", assumed=True)
    acc_range_mps2: float = param(156.9, gt=10, hi=1000, unit="m/s^2", doc="+-16 g (PixRacer ICM-20608)")
    gyro_range_radps: float = param(34.9, gt=1, hi=100, unit="rad/s", doc="+-2000 deg/s")
    r_BS_m: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-0.5, hi=0.5, unit="m",
                                      doc="IMU frame S origin in B (lever arm from the CoM)")
    q_BS: tuple[float, ...] = param([0.0, 0.0, 0.0, 1.0], length=4, lo=-1, hi=1, doc="IMU frame orientation in B")

    def validate(self):
        if abs(float(np.linalg.norm(self.q_BS)) - 1.0) > 1e-6:
            raise ValueError("q_BS must be a unit quaternion [x, y, z, w]")


@dataclass(frozen=True)
class Mocap:
    enabled: bool = param(True)
    rate_hz: float = param(100.0, gt=1, hi=1000, unit="Hz", doc="thesis: 100 Hz")
    latency_s: float = param(0.008, lo=0, hi=0.5, unit="s", assumed=True, doc="Vicon + network latency")
    pos_noise_m: float = param(5.0e-4, lo=0, hi=0.5, unit="m", assumed=True)
    att_noise_rad: float = param(2.0e-3, lo=0, hi=0.5, unit="rad", assumed=True)
    latency_jitter_s: float = param(0.0, lo=0, hi=0.1, unit="s", assumed=True,
                                    doc="extra delivery latency, uniform in [0, this] per sample (network)")
    stamp_error_s: float = param(0.0, lo=0, hi=0.05, unit="s", assumed=True,
                                 doc="the stamp is the capture time up to this (1 sigma): clocks of the "
                                     "mocap PC and the onboard computer are synchronised, not identical")
    r_BV_m: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-1, hi=1, unit="m",
                                      doc="marker frame V origin in B (calibration r_SV of eq 2.23 when S = B)")
    q_BV: tuple[float, ...] = param([0.0, 0.0, 0.0, 1.0], length=4, lo=-1, hi=1, doc="marker frame orientation")

    def validate(self):
        if abs(float(np.linalg.norm(self.q_BV)) - 1.0) > 1e-6:
            raise ValueError("q_BV must be a unit quaternion [x, y, z, w]")


@dataclass(frozen=True)
class Ground:
    enabled: bool = param(True)
    z_m: float = param(0.0, lo=-100, hi=1000, unit="m", doc="ground height in W")
    gear_height_m: float = param(0.10, lo=0, hi=1.0, unit="m", assumed=True,
                                 doc="CoM height above the ground when landed")
    crash_speed_mps: float = param(2.5, gt=0, hi=50, unit="m/s", assumed=True,
                                   doc="touchdown speed reported as a crash")
    init_xy_m: tuple[float, ...] = param([0.0, 0.0], length=2, lo=-1e4, hi=1e4, unit="m")
    init_yaw_rad: float = param(0.0, lo=-7, hi=7, unit="rad")


@dataclass(frozen=True)
class PlantParams:
    """What the simulated vehicle is, beyond the controllers' Vehicle."""
    mass_scale: float = param(1.0, gt=0.5, lt=2.0, doc="plant mass = Vehicle.mass_kg * mass_scale")
    inertia_kgm2: tuple[float, ...] = param([0.033, 0.035, 0.067], length=3, gt=0, hi=10, unit="kg m^2",
                                            assumed=True,
                                            doc="physical Jxx, Jyy, Jzz close to Table 4.2 (which violates "
                                                "the triangle inequality)")
    inertia_products_kgm2: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-1, hi=1, unit="kg m^2",
                                                     doc="Jxy, Jxz, Jyz")
    com_offset_m: tuple[float, ...] = param([0.0, 0.0, 0.0], length=3, lo=-0.2, hi=0.2, unit="m",
                                            doc="CoM position relative to the geometric centre (mismatch)")
    rotor_height_m: float = param(0.03, lo=-0.3, hi=0.3, unit="m", assumed=True,
                                  doc="rotor plane above the geometric centre")
    k_T_scale: tuple[float, ...] = param([1.0] * 6, length=6, gt=0.5, lt=1.5,
                                         doc="per-motor thrust coefficient scale (mismatch)")
    k_M_scale: float = param(1.0, gt=0.5, lt=1.5, doc="moment coefficient scale (mismatch)")
    seed: int = param(0, lo=0, doc="random seed of noise and gusts")
    motors: MotorDynamics = section(MotorDynamics)
    drag: Drag = section(Drag)
    battery: Battery = section(Battery)
    wind: Wind = section(Wind)
    imu: Imu = section(Imu)
    mocap: Mocap = section(Mocap)
    ground: Ground = section(Ground)

    @property
    def J(self) -> np.ndarray:
        jx, jy, jz = self.inertia_kgm2
        pxy, pxz, pyz = self.inertia_products_kgm2
        return np.array([[jx, pxy, pxz], [pxy, jy, pyz], [pxz, pyz, jz]])

    def validate(self):
        ev = np.linalg.eigvalsh(self.J)
        if ev[0] <= 0:
            raise ValueError("inertia tensor must be positive definite")
        a, b, c = sorted(ev)
        if c > a + b:
            raise ValueError(f"inertia principal moments {a:.4g}, {b:.4g}, {c:.4g} violate the triangle "
                             "inequality (no physical body has them)")


@dataclass(frozen=True)
class SimConfig:
    """What the sim node reads from a vehicle file: the shared vehicle and its plant."""
    vehicle: Vehicle = section(Vehicle)
    plant: PlantParams = section(PlantParams)
