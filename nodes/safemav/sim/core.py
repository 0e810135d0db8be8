"""Simulated hexacopter (plant), its sensors and disturbances — the pure simulator core.

``Plant(vehicle, plant_params, seed)`` steps the vehicle at 1 kHz (any dt works; 1 ms is what
it is tuned and tested for).  Inputs are the normalised motor commands a pass-through mixer
gets (6,) in [-1, 1] (negative = reversed rotation), or for tests desired thrusts (6,) in N.

Frames and names: W is ENU (z up), B is FLU at the CoM; r_WB, v_WB in W, q_WB [x, y, z, w],
w_B body rate in B; motor arrays are 0-based (motor 1 = index 0).  SI units.

The heavy lifting is the numba kernel in :mod:`safemav.sim.kernel`; this class packs
parameters, owns the random generator (reproducible per seed), the IMU bias/noise model of
eq 2.19, the mocap delay line and the fault schedule.  No clock, no threads.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from safemav.common import quat
from safemav.common.vehicle import N_MOTORS, Vehicle, motor_positions, spin_signs

from . import kernel as K
from .schema import PlantParams


class Periodic:
    """Due times ``anchor + k / rate``: computed, not accumulated, so that a long run keeps its phase.

    (Adding 1/rate to a running sum drifts by ~1e-8 s in 350 s of 1 ms steps; compared with a
    clock that drifts the other way, a sample then slips by one step and stays slipped.)"""

    def __init__(self, rate_hz: float, t0: float = 0.0):
        self.reset(rate_hz, t0)

    def reset(self, rate_hz: float, t0: float) -> None:
        self.rate, self.anchor, self.k = float(rate_hz), float(t0), 0

    @property
    def next(self) -> float:
        return self.anchor + self.k / self.rate

    def due(self, t: float, tol: float = 1e-9) -> bool:
        """True (and advance) if the next due time has come by t."""
        if t + tol < self.next:
            return False
        self.k += 1
        if self.next <= t + tol:           # fell behind (a long step, a rate change): restart here
            self.anchor, self.k = t, 1
        return True

__all__ = ["Plant", "PlantState", "ImuSample", "MocapSample", "BatteryState", "pack_params"]


@dataclass
class PlantState:
    """Ground truth of the vehicle (copies; safe to keep)."""
    t: float
    r_WB: np.ndarray          # (3,) m, W
    q_WB: np.ndarray          # (4,) [x, y, z, w]
    v_WB: np.ndarray          # (3,) m/s, W
    w_B: np.ndarray           # (3,) rad/s, B
    omega: np.ndarray         # (6,) signed motor speeds, rad/s (negative = reversed)
    f: np.ndarray             # (6,) signed motor thrusts, N (after efficiency)
    a_WB: np.ndarray          # (3,) acceleration, W
    specific_force_B: np.ndarray  # (3,) true specific force, B
    M_B: np.ndarray           # (3,) total moment on the body last step, B
    efficiency: np.ndarray    # (6,) motor efficiencies (1 healthy, 0 failed)
    wind_W: np.ndarray        # (3,) wind incl. gust, W
    on_ground: bool
    crashed: bool


@dataclass
class ImuSample:
    t: float
    acc_B: np.ndarray         # (3,) specific force, m/s^2, B (FLU)
    gyro_B: np.ndarray        # (3,) rad/s, B (FLU)


@dataclass
class MocapSample:
    seq: int
    t_capture: float          # the stamp to publish: when the pose was true, up to Mocap.stamp_error_s
    t_available: float        # when it reaches the computer (t_capture + latency)
    r_WV: np.ndarray          # (3,) marker frame V position in W
    q_WV: np.ndarray          # (4,) marker frame orientation


@dataclass
class BatteryState:
    voltage_v: float          # terminal voltage (under load)
    current_a: float
    remaining: float          # state of charge 0..1
    consumed_mah: float
    ocv_v: float              # open-circuit voltage
    power_w: float
    cells: int = 4


def pack_params(vehicle: Vehicle, pp: PlantParams) -> np.ndarray:
    """The kernel's flat parameter vector (layout ``kernel.P_*``)."""
    P = np.zeros(K.P_SIZE)
    prop = vehicle.propulsion
    P[K.P_MASS] = vehicle.mass_kg * pp.mass_scale
    J = pp.J
    P[K.P_J:K.P_J + 9] = J.ravel()
    P[K.P_JINV:K.P_JINV + 9] = np.linalg.inv(J).ravel()
    r = motor_positions(vehicle.arm_length_m).copy()
    r[:, 2] = pp.rotor_height_m
    r -= np.asarray(pp.com_offset_m)
    P[K.P_RPOS:K.P_RPOS + 18] = r.ravel()
    P[K.P_SPIN:K.P_SPIN + 6] = spin_signs()
    ks = np.asarray(pp.k_T_scale)
    P[K.P_KTP:K.P_KTP + 6] = prop.k_T_pos * ks
    P[K.P_KTN:K.P_KTN + 6] = prop.k_T_neg * ks
    P[K.P_KMP] = prop.k_M_pos * pp.k_M_scale
    P[K.P_KMN] = prop.k_M_neg * pp.k_M_scale
    P[K.P_BIDIR] = 1.0 if prop.bidirectional else 0.0
    n = len(prop.pwm_voltages_v)
    if n > K.NPWM:
        raise ValueError(f"at most {K.NPWM} eq 2.9 voltage points are supported, got {n}")
    P[K.P_NV] = n
    if n == 1:  # a single curve: duplicate so interpolation is well defined
        P[K.P_NV] = 2
        V = [prop.pwm_voltages_v[0], prop.pwm_voltages_v[0] + 1.0]
        a2, a1, a0 = [prop.pwm_a2[0]] * 2, [prop.pwm_a1[0]] * 2, [prop.pwm_a0[0]] * 2
        n = 2
    else:
        V, a2, a1, a0 = list(prop.pwm_voltages_v), list(prop.pwm_a2), list(prop.pwm_a1), list(prop.pwm_a0)
    P[K.P_PWMV:K.P_PWMV + n] = V
    P[K.P_A2:K.P_A2 + n] = a2
    P[K.P_A1:K.P_A1 + n] = a1
    P[K.P_A0:K.P_A0 + n] = a0
    md = pp.motors
    P[K.P_TAU_UP] = md.tau_up_s
    P[K.P_TAU_DOWN] = md.tau_down_s
    P[K.P_TAU_REV] = md.tau_reverse_s
    P[K.P_OMEGA_STALL] = md.omega_stall_radps
    P[K.P_RESTART] = md.restart_delay_s
    P[K.P_JROT] = md.rotor_inertia_kgm2
    P[K.P_KRD] = pp.drag.rotor_drag_coeff
    P[K.P_CDA:K.P_CDA + 3] = pp.drag.body_cda_m2
    P[K.P_RHO] = pp.drag.air_density_kgm3
    P[K.P_WIND:K.P_WIND + 3] = pp.wind.steady_mps
    P[K.P_GSIG:K.P_GSIG + 3] = pp.wind.gust_sigma_mps
    P[K.P_GLEN:K.P_GLEN + 3] = pp.wind.gust_length_m
    g = pp.ground
    P[K.P_GROUND_ON] = 1.0 if g.enabled else 0.0
    P[K.P_GROUND_Z] = g.z_m
    P[K.P_GEAR_H] = g.gear_height_m
    P[K.P_CRASH_V] = g.crash_speed_mps
    b = pp.battery
    P[K.P_CELLS] = b.cells
    P[K.P_CAP_C] = b.capacity_mah * 3.6
    P[K.P_R0] = b.r0_ohm
    P[K.P_R1] = b.r1_ohm
    P[K.P_C1] = b.c1_farad
    P[K.P_OCV:K.P_OCV + K.NOCV] = b.ocv_cell_v
    P[K.P_DRIVE_EFF] = b.drive_efficiency
    P[K.P_AVIONICS] = b.avionics_power_w
    return P


_NOISE_BLOCK = 4096


class Plant:
    """The simulated vehicle.  See the module docstring for frames and units."""

    def __init__(self, vehicle: Vehicle | None = None, plant: PlantParams | None = None,
                 seed: int | None = None):
        self.vehicle = vehicle or Vehicle()
        self.params = plant or PlantParams()
        self.seed = int(self.params.seed if seed is None else seed)
        self.teleports = 0                  # set_state and reset calls so far
        self._P = pack_params(self.vehicle, self.params)
        self.mass_kg = float(self._P[K.P_MASS])
        self.J = self.params.J
        self._Jinv = np.linalg.inv(self.J)
        imu = self.params.imu
        self._r_BS = np.asarray(imu.r_BS_m, dtype=float)
        self._C_SB = quat.to_matrix(quat.normalize(np.asarray(imu.q_BS, dtype=float))).T
        self._imu_offset = bool(np.any(self._r_BS != 0.0) or np.any(np.asarray(imu.q_BS) != [0, 0, 0, 1]))
        self.contact = None     # optional extra contact after every step (safemav.sim.platform.PlatformContact)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def reset(self, seed: int | None = None) -> None:
        """Back to the initial state: landed at Ground.init_xy_m / init_yaw_rad, full battery (counted in
        ``teleports`` as set_state is)."""
        self.teleports += 1
        if seed is not None:
            self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        S = np.zeros(K.S_SIZE)
        g = self.params.ground
        S[0:2] = g.init_xy_m
        S[2] = g.z_m + g.gear_height_m if g.enabled else 0.0
        S[K.S_Q:K.S_Q + 4] = quat.from_yaw(g.init_yaw_rad)
        S[K.S_GROUND] = 1.0 if g.enabled else 0.0
        S[K.S_ETA:K.S_ETA + 6] = 1.0
        b = self.params.battery
        S[K.S_CHARGE] = (1.0 - b.soc_init) * b.capacity_mah * 3.6
        S[K.S_VTERM] = K._ocv(b.soc_init, self._P)
        S[K.S_SF + 2] = K.G
        self._S = S
        self._noise = self._rng.standard_normal((_NOISE_BLOCK, 3))
        self._noise_i = 0
        self._faults: list[tuple[float, int, float]] = []
        imu = self.params.imu
        if imu.enabled:
            self._bg = self._rng.normal(0.0, imu.gyro_bias_init_sigma, 3)
            self._ba = self._rng.normal(0.0, imu.acc_bias_init_sigma, 3)
        else:
            self._bg = np.zeros(3)
            self._ba = np.zeros(3)
        self._bias_noise = self._rng.standard_normal((_NOISE_BLOCK, 6))
        self._bias_i = 0
        self._mocap_queue: deque = deque()
        self._mocap_clock = Periodic(self.params.mocap.rate_hz, 0.0)
        self._clk = (0.0, 0.0, 0)         # (t0, dt, n): t = t0 + n dt, exact over long runs (see Periodic)
        self._mocap_seq = 0
        self._mocap_latest: MocapSample | None = None
        self._cmd = np.zeros(6)
        # command dead time (propulsion.motors.command_delay_s) in whole plant steps of the first step's dt
        self._delay_s = float(self.params.motors.command_delay_s) if hasattr(self.params, "motors") else 0.0
        self._delay_n = 0
        self._delay_buf: deque = deque()

    def set_state(self, r_WB=None, q_WB=None, v_WB=None, w_B=None, omega=None,
                  on_ground: bool | None = None) -> None:
        """Overwrite parts of the true state (tests, scenario start in the air). Counted in
        ``teleports``: what estimates the state from sensors (the emulated PX4's) starts again from it."""
        self.teleports += 1
        S = self._S
        if r_WB is not None:
            S[0:3] = _vec(r_WB, 3, "r_WB")
        if q_WB is not None:
            S[6:10] = quat.normalize(_vec(q_WB, 4, "q_WB"))
        if v_WB is not None:
            S[3:6] = _vec(v_WB, 3, "v_WB")
        if w_B is not None:
            S[10:13] = _vec(w_B, 3, "w_B")
        if omega is not None:
            S[K.S_OMEGA:K.S_OMEGA + 6] = _vec(omega, 6, "omega")
        if on_ground is None:
            if r_WB is not None:
                g = self.params.ground
                S[K.S_GROUND] = 1.0 if (g.enabled and S[2] <= g.z_m + g.gear_height_m + 1e-9) else 0.0
        else:
            S[K.S_GROUND] = 1.0 if on_ground else 0.0

    def set_external_wrench(self, F_W=(0.0, 0.0, 0.0), M_B=(0.0, 0.0, 0.0)) -> None:
        """Constant disturbance force (W, at the CoM) and moment (B) until changed."""
        self._S[K.S_FEXT:K.S_FEXT + 3] = _vec(F_W, 3, "F_W")
        self._S[K.S_MEXT:K.S_MEXT + 3] = _vec(M_B, 3, "M_B")

    def inject_fault(self, motor_index: int, efficiency: float, at_time: float | None = None) -> None:
        """Motor ``motor_index`` (0-based) produces ``efficiency`` x its thrust from ``at_time``
        (sim seconds; None = now).  0 = complete failure (motor stops), 1 = healthy."""
        i = int(motor_index)
        if not 0 <= i < N_MOTORS:
            raise ValueError(f"motor_index must be 0..5, got {motor_index}")
        e = float(efficiency)
        if not (0.0 <= e <= 1.0):
            raise ValueError(f"efficiency must be in [0, 1], got {efficiency}")
        t = self.t if at_time is None else float(at_time)
        if t <= self.t:
            self._S[K.S_ETA + i] = e
        else:
            self._faults.append((t, i, e))
            self._faults.sort()

    # ------------------------------------------------------------------ stepping
    @property
    def t(self) -> float:
        return float(self._S[K.S_T])

    def step(self, dt: float, cmd) -> None:
        """Advance by dt (s) with normalised motor commands cmd (6,) in [-1, 1]."""
        c = np.asarray(cmd, dtype=float)
        if c.shape != (6,):
            raise ValueError(f"cmd must have shape (6,), got {c.shape}")
        if not (dt > 0.0 and dt <= 0.02):
            raise ValueError(f"dt must be in (0, 0.02] s, got {dt}")
        self._cmd = c
        if self._delay_s > 0.0:            # the ESCs act on the command of delay_n steps ago
            if not self._delay_n:
                self._delay_n = max(1, int(round(self._delay_s / dt)))
                self._delay_buf = deque([np.zeros(6)] * self._delay_n)
            self._delay_buf.append(c)
            c = self._delay_buf.popleft()
        if self._faults and self._faults[0][0] <= self.t + 1e-12:
            self._apply_faults()
        if self._noise_i >= _NOISE_BLOCK:
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, 3))
            self._noise_i = 0
        t_before = self.t
        K.step(self._S, self._P, c, self._noise[self._noise_i], dt)
        self._exact_time(t_before, dt, 1)
        self._noise_i += 1
        if self.contact is not None:
            self.contact.after_step(self._S)
        self._after_step(dt)

    def _exact_time(self, t_before: float, dt: float, n: int) -> None:
        """The kernel adds dt to the time; keep it t0 + n dt instead (no accumulated rounding)."""
        t0, dt0, n0 = self._clk
        if dt != dt0 or t_before != t0 + n0 * dt0:     # new step size, or the time was set: rebase
            t0, n0 = t_before, 0
        self._clk = (t0, dt, n0 + n)
        self._S[K.S_T] = t0 + (n0 + n) * dt

    def step_n(self, dt: float, cmd, n: int) -> None:
        """n steps with a constant command (faster; sensors/faults are handled per step)."""
        c = np.ascontiguousarray(cmd, dtype=float)
        if c.shape != (6,):
            raise ValueError(f"cmd must have shape (6,), got {c.shape}")
        n = int(n)
        if self.contact is not None or self._delay_s > 0.0:   # per step: the contact, the command dead time
            for _ in range(n):
                self.step(dt, c)
            return
        mocap_on = self.params.mocap.enabled
        while n > 0:
            # run in chunks that end at the next fault time or mocap sample
            k = n
            if self._faults:
                k = min(k, max(1, int(math.ceil((self._faults[0][0] - self.t) / dt - 1e-9))))
            if mocap_on:
                k = min(k, max(1, int(math.ceil((self._mocap_clock.next - self.t) / dt - 1e-9))))
            if self._noise_i + k > _NOISE_BLOCK:
                self._noise = self._rng.standard_normal((_NOISE_BLOCK, 3))
                self._noise_i = 0
                k = min(k, _NOISE_BLOCK)
            if self._faults and self._faults[0][0] <= self.t + 1e-12:
                self._apply_faults()
            t_before = self.t
            if k == 1:
                K.step(self._S, self._P, c, self._noise[self._noise_i], dt)
            else:
                K.step_n(self._S, self._P, c, self._noise[self._noise_i:self._noise_i + k], dt, k)
            self._exact_time(t_before, dt, k)
            self._noise_i += k
            n -= k
            self._after_step(dt * k)
        self._cmd = c

    def step_thrust(self, dt: float, f_ref) -> None:
        """Advance with desired motor thrusts f_ref (6,) in N, converted with the controllers'
        model (eq 2.8 + 2.9 at the present terminal voltage) as the thesis's pipeline does."""
        f = np.asarray(f_ref, dtype=float)
        if f.shape != (6,):
            raise ValueError(f"f_ref must have shape (6,), got {f.shape}")
        c = self.vehicle.propulsion.command_from_thrust(f, self.battery().voltage_v)
        self.step(dt, c)

    def _apply_faults(self) -> None:
        while self._faults and self._faults[0][0] <= self.t + 1e-12:
            _, i, e = self._faults.pop(0)
            self._S[K.S_ETA + i] = e

    def _after_step(self, dt_total: float) -> None:
        # IMU biases: random walk (gyro) and bounded random walk (acc), eq 2.19d/e
        imu = self.params.imu
        if imu.enabled:
            if self._bias_i >= _NOISE_BLOCK:
                self._bias_noise = self._rng.standard_normal((_NOISE_BLOCK, 6))
                self._bias_i = 0
            n = self._bias_noise[self._bias_i]
            self._bias_i += 1
            sq = math.sqrt(dt_total)
            self._bg += (imu.gyro_bias_rw * sq) * n[:3]
            a = math.exp(-dt_total / imu.acc_bias_tau_s)
            self._ba = a * self._ba + (imu.acc_bias_rw * sq) * n[3:]
        mc = self.params.mocap
        if mc.enabled:
            t = self.t
            if self._mocap_clock.due(t):
                self._capture_mocap(t)

    def _capture_mocap(self, t: float) -> None:
        mc = self.params.mocap
        S = self._S
        q_WB = S[6:10].copy()
        C = quat.to_matrix(q_WB)
        r_WV = S[0:3] + C @ np.asarray(mc.r_BV_m)
        q_WV = quat.multiply(q_WB, np.asarray(mc.q_BV))
        if mc.pos_noise_m > 0:
            r_WV = r_WV + self._rng.normal(0.0, mc.pos_noise_m, 3)
        if mc.att_noise_rad > 0:
            q_WV = quat.boxplus(q_WV, self._rng.normal(0.0, mc.att_noise_rad, 3))
        if q_WV[3] < 0:
            q_WV = -q_WV
        self._mocap_seq += 1
        t_stamp = t + (self._rng.normal(0.0, mc.stamp_error_s) if mc.stamp_error_s > 0 else 0.0)
        t_avail = t + mc.latency_s + (self._rng.uniform(0.0, mc.latency_jitter_s) if mc.latency_jitter_s > 0 else 0.0)
        if self._mocap_queue:                      # a network delivers in order
            t_avail = max(t_avail, self._mocap_queue[-1].t_available)
        self._mocap_queue.append(MocapSample(self._mocap_seq, t_stamp, max(t_avail, t_stamp), r_WV, q_WV))

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> PlantState:
        S = self._S
        return PlantState(
            t=float(S[K.S_T]), r_WB=S[0:3].copy(), q_WB=S[6:10].copy(), v_WB=S[3:6].copy(),
            w_B=S[10:13].copy(), omega=S[K.S_OMEGA:K.S_OMEGA + 6].copy(), f=S[K.S_F:K.S_F + 6].copy(),
            a_WB=S[K.S_ACC:K.S_ACC + 3].copy(), specific_force_B=S[K.S_SF:K.S_SF + 3].copy(),
            M_B=S[K.S_MTOT:K.S_MTOT + 3].copy(), efficiency=S[K.S_ETA:K.S_ETA + 6].copy(),
            wind_W=self._P[K.P_WIND:K.P_WIND + 3] + S[K.S_GUST:K.S_GUST + 3],
            on_ground=bool(S[K.S_GROUND] > 0.5), crashed=bool(S[K.S_CRASHED] > 0.5))

    def ground_truth(self) -> PlantState:
        return self.state

    @property
    def last_command(self) -> np.ndarray:
        return self._cmd.copy()

    def imu(self) -> ImuSample:
        """IMU sample now: specific force and rate in the IMU frame S (= B unless Imu.r_BS_m /
        Imu.q_BS say otherwise; then the lever-arm terms alpha x r + w x (w x r) are included).

        White noise of density sigma is sampled as sigma * sqrt(rate) — call it at Imu.rate_hz.
        """
        S = self._S
        acc = S[K.S_SF:K.S_SF + 3].copy()
        gyro = S[10:13].copy()
        imu = self.params.imu
        dv_W = S[K.S_DV:K.S_DV + 3]
        if dv_W.any():
            # a touchdown's contact impulse (the kinematic contact stops the body within one 1 ms step):
            # an IMU integrating over its sample period sees dv / T there, so the estimator's velocity
            # stops with the body's (without it the estimate sank on through the ground)
            acc += quat.to_matrix(S[6:10]).T @ dv_W * imu.rate_hz
            S[K.S_DV:K.S_DV + 3] = 0.0
        if self._imu_offset:
            r = self._r_BS
            w = gyro
            if S[K.S_GROUND] > 0.5:
                alpha = np.zeros(3)
            else:
                Jw = self.J @ w
                alpha = self._Jinv @ (S[K.S_MTOT:K.S_MTOT + 3] - np.cross(w, Jw))
            acc = acc + np.cross(alpha, r) + np.cross(w, np.cross(w, r))
            acc = self._C_SB @ acc
            gyro = self._C_SB @ gyro
        if imu.enabled:
            srt = math.sqrt(imu.rate_hz)
            n = self._rng.standard_normal(6)
            acc += self._ba + imu.acc_noise_density * srt * n[:3]
            gyro += self._bg + imu.gyro_noise_density * srt * n[3:]
        ar, gr = imu.acc_range_mps2, imu.gyro_range_radps
        acc = np.minimum(np.maximum(acc, -ar), ar)
        gyro = np.minimum(np.maximum(gyro, -gr), gr)
        return ImuSample(self.t, acc, gyro)

    @property
    def imu_biases(self) -> tuple[np.ndarray, np.ndarray]:
        """(gyro bias, acc bias) now — ground truth for estimator tests."""
        return self._bg.copy(), self._ba.copy()

    def mocap(self) -> MocapSample | None:
        """The newest mocap sample that has arrived by now (None before the first one).

        Compare ``seq`` with the last one seen to know whether it is new."""
        t = self.t
        q = self._mocap_queue
        while q and q[0].t_available <= t + 1e-9:
            self._mocap_latest = q.popleft()
        return self._mocap_latest

    def battery(self) -> BatteryState:
        S = self._S
        b = self.params.battery
        cap_c = b.capacity_mah * 3.6
        soc = max(0.0, 1.0 - S[K.S_CHARGE] / cap_c)
        return BatteryState(voltage_v=float(S[K.S_VTERM]), current_a=float(S[K.S_CURRENT]),
                            remaining=float(soc), consumed_mah=float(S[K.S_CHARGE] / 3.6),
                            ocv_v=float(K._ocv(soc, self._P)), power_w=float(S[K.S_POWER]), cells=b.cells)

    def angular_momentum_W(self) -> np.ndarray:
        """Body angular momentum C_WB J w_B in W (rotor momentum excluded)."""
        S = self._S
        return quat.to_matrix(S[6:10]) @ (self.J @ S[10:13])


def _vec(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {x!r}")
    return a
