"""Pure closed-loop harness for motor-failure recovery (no ROS): plant (1 kHz) + NMPC and
allocation (100 Hz) + health EKF (400 Hz) + the reconfiguration policy.

State feedback is the plant's true state (the estimator is not in the loop); the EKF gets the IMU
(noisy if ``imu_noise``, with the true biases removed as the estimator would) and the allocation's
signed reference thrusts, as in the node graph.  A declared failure reaches the allocation at once
and the NMPC at its next tick (as over /motor_health).

Scenarios: ``hover`` at [0, 0, 2] (thesis Fig 4.15), ``square``: the 2 m square at 2 m height and
1 m/s (thesis Fig 4.18, mission defaults: 1.5 m/s^2, 2 s hold), the failure half-way along the
first edge at cruise speed.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safemav.common import params as P
from safemav.common import quat
from safemav.fault.core import deliverable

from .policy import RecoveryParams, RecoveryPolicy, apply_allocation, apply_nmpc

ROOT = Path(__file__).resolve().parents[3]
# The plant as the controllers' model (the vehicle file's deliberate mismatch, issue 19, undone): the
# harness checks the recovery logic itself; the mismatched plant is flown in the graph (scenarios)
PLANT_AS_MODEL = ["sim.plant.mass_scale=1.0", "sim.plant.k_T_scale=[1.0,1.0,1.0,1.0,1.0,1.0]",
                  "sim.plant.k_M_scale=1.0", "sim.plant.com_offset_m=[0.0,0.0,0.0]",
                  "sim.plant.inertia_products_kgm2=[0.0,0.0,0.0]", "sim.plant.mocap.latency_jitter_s=0.0",
                  "sim.plant.mocap.stamp_error_s=0.0"]
FILES = ["params/vehicles/hex_bidir.yaml", "params/controllers/nmpc.yaml", "params/controllers/allocation.yaml",
         "params/controllers/fault.yaml"]
HOVER_R = np.array([0.0, 0.0, 2.0])
SQUARE_WP = [(2.0, 0.0, 2.0, 0.0), (2.0, 2.0, 2.0, 0.0), (0.0, 2.0, 2.0, 0.0), (0.0, 0.0, 2.0, 0.0)]


@dataclass(frozen=True)
class Case:
    motor: int = 0                  # 0-based failed motor
    scenario: str = "hover"         # hover | square
    seed: int = 0
    t_fail: float | None = None     # None: hover 2.0 s, square half-way along the first edge
    duration_s: float | None = None  # None: hover 8 s, square 9 s (ends in the hold at waypoint 2)
    imu_noise: bool = True
    strategy: str = "reverse_opposite"
    known_failure: bool = False     # True: skip the EKF, declare at t_fail + detect_delay_s
    detect_delay_s: float = 0.085
    m_ext_B: tuple = (0.0, 0.0, 0.0)  # constant body moment (N m), e.g. a yaw-moment model mismatch
    delay_comp_s: float = 0.0       # the NMPC starts from the state predicted this far ahead (nmpc.delay_compensation_s)
    latency_s: float = 0.0          # state sample -> command at the motors (whole plant steps of 1 ms):
                                    # the graph's IMU -> mixer chain, ~3-8 ms in real time (safemav bench graph)


@dataclass
class Result:
    case: Case
    detected: bool
    detect_delay_s: float
    wrong_motor: bool
    alt_loss_m: float
    max_pos_err_m: float
    max_yaw_err_deg: float
    final_pos_err_m: float
    final_yaw_err_deg: float
    recovered: bool
    recovery_time_s: float
    pos_recovered: bool             # the position part alone (free heading, drop_yaw)
    rmse_post_m: float
    crashed: bool
    reversals: int
    stages: list = field(default_factory=list)
    box: list = field(default_factory=list)
    trace: dict | None = None

    def row(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("case", "trace")}
        d.update(motor=self.case.motor + 1, scenario=self.case.scenario, seed=self.case.seed,
                 strategy=self.case.strategy, latency_ms=round(self.case.latency_s * 1e3, 3))
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


class Setup:
    """Parameters and cores, built once and reset per run (the NMPC build is the slow part)."""

    def __init__(self, sets: list[str] = (), recovery: RecoveryParams | None = None):
        from safemav.allocation.params import AllocationNodeParams
        from safemav.fault.core import FaultParams
        from safemav.nmpc.core import Nmpc
        from safemav.nmpc.params import NmpcNodeParams
        from safemav.sim.schema import SimConfig

        files = [str(ROOT / f) for f in FILES]
        # no wall-clock deadline in the pure harness: a solve that overran on a busy machine would
        # take the core's fallback and make a run depend on the load (give nmpc.deadline_ms to test it)
        if not any(s.startswith("nmpc.deadline_ms=") for s in sets):
            sets = list(sets) + ["nmpc.deadline_ms=1000"]
        self.sim = P.load(SimConfig, files[:1], "sim", [s for s in sets if s.startswith("sim.")])
        self.npar = P.load(NmpcNodeParams, files, "nmpc", [s for s in sets if s.startswith("nmpc.")])
        self.apar = P.load(AllocationNodeParams, files, "allocation",
                           [s for s in sets if s.startswith("allocation.")])
        self.fpar = P.load(FaultParams, files, "fault", [s for s in sets if s.startswith("fault.")])
        if recovery is None:
            # the NMPC half from the NMPC node's parameters, the allocation half from the allocation node's
            recovery = getattr(self.npar, "recovery", None) or P.build(RecoveryParams, {})
            ar = getattr(self.apar, "recovery", None)
            if ar is not None:
                recovery = dataclasses.replace(recovery, alloc_weights_post=ar.alloc_weights_post,
                                               t_hyst_post_s=ar.t_hyst_post_s)
        self.recovery = recovery
        self.nmpc = Nmpc(self.npar)
        self._alloc_cache: dict = {}
        self._ekf = None

    def allocator(self, strategy: str):
        from safemav.allocation.core import Allocator
        p = dataclasses.replace(self.apar, failure_strategy=strategy)
        if strategy not in self._alloc_cache:
            self._alloc_cache[strategy] = Allocator(p)
        a = self._alloc_cache[strategy]
        a.params = p
        for i in range(6):
            a.set_failed(i, False)
        a.reset()
        return a

    def ekf(self):
        from safemav.fault.core import HealthEkf
        if self._ekf is None:
            self._ekf = HealthEkf(self.fpar)
        for i in range(6):
            self._ekf.set_failed(i, False)
        self._ekf.reset()
        return self._ekf


def _square_trajectory(t0: float):
    from safemav.mission.trajectory import waypoint_trajectory
    traj, arrivals = waypoint_trajectory(t0, HOVER_R, 0.0, SQUARE_WP, 1.0, 1.5, math.radians(45.0), 2.0)
    return traj, arrivals


def run(setup: Setup, case: Case, recovery: RecoveryParams | None = None, trace: bool = False) -> Result:
    from safemav.nmpc.core import NmpcReference
    from safemav.sim.core import Plant

    rp = recovery or setup.recovery
    rp = dataclasses.replace(rp, strategy=case.strategy)
    sim = setup.sim
    plant_params = sim.plant
    if not case.imu_noise:
        plant_params = dataclasses.replace(plant_params, imu=dataclasses.replace(plant_params.imu, enabled=False))
    plant = Plant(sim.vehicle, plant_params, seed=case.seed)
    omega_h = float(sim.vehicle.propulsion.omega_from_thrust(np.array([sim.vehicle.hover_thrust_n / 6]))[0])
    plant.set_state(r_WB=HOVER_R, omega=np.full(6, omega_h), on_ground=False)
    if any(case.m_ext_B):
        plant.set_external_wrench(M_B=case.m_ext_B)
    npar = setup.npar
    nm = setup.nmpc
    nm.reset()
    nm.set_input_bounds(npar.u_min, npar.u_max)
    nm.set_weights(npar.weights)
    al = setup.allocator(case.strategy)
    ekf = setup.ekf()
    pol = RecoveryPolicy(rp, npar.vehicle, npar.weights, (npar.u_min, npar.u_max), al.params.weights,
                         al.params.vehicle.propulsion.t_hyst_s)

    square = case.scenario == "square"
    if square:
        traj, arrivals = _square_trajectory(1.0)
        seg = traj.segments[0]
        t_fail = case.t_fail if case.t_fail is not None else seg.t0 + 0.5 * seg.t_pos
        duration = case.duration_s if case.duration_s is not None else arrivals[1] + 1.5
    else:
        traj = None
        t_fail = case.t_fail if case.t_fail is not None else 2.0
        duration = case.duration_s if case.duration_s is not None else 8.0
    N = npar.horizon_steps
    tg = np.concatenate([[0.0], np.cumsum(npar.time_steps())])
    hover_ref = NmpcReference.hover(HOVER_R, 0.0, npar)
    m = npar.vehicle.mass_kg

    K = int(round(tg[-1] / npar.dt_s)) + 1        # the horizon sampled every dt_s, then put on the NMPC's grid

    def reference(t):
        if traj is None:
            return hover_ref, HOVER_R, 0.0
        Pk, Vk, Ak, Yk, Wk = traj.sample_horizon(t, K, npar.dt_s)
        if N + 1 == K and np.allclose(tg, npar.dt_s * np.arange(K)):     # uniform grid: the samples as they are
            Q = np.array([quat.from_yaw(y) for y in Yk])
            Wb = np.zeros((N + 1, 3)); Wb[:, 2] = Wk
            uff = np.zeros((N, 4))
            uff[:, 3] = m * np.linalg.norm(Ak[:N] + np.array([0.0, 0.0, 9.81]), axis=1)
            return NmpcReference(Pk, Q, Vk, Wb, uff), Pk[0], Yk[0]
        ts = t + npar.dt_s * np.arange(K)
        Q = np.array([quat.from_yaw(y) for y in Yk])
        Wb = np.zeros((K, 3)); Wb[:, 2] = Wk
        uff = np.zeros((K, 4))
        uff[:, 3] = m * np.linalg.norm(Ak + np.array([0.0, 0.0, 9.81]), axis=1)
        ref = NmpcReference.from_samples(t, ts, Pk, npar, q=Q, v=Vk, w=Wb, u_ff=uff)
        return ref, Pk[0], Yk[0]

    n_ctrl = int(round(duration * 100))
    lag_steps = int(round(case.latency_s / 0.001))
    u_last = np.array([0.0, 0.0, 0.0, npar.vehicle.hover_thrust_n])
    queue: list = []                # (plant step index at which the command takes effect, command)
    cmd_active = None
    t_det = math.nan
    det_motor = -1
    pending_nmpc = None
    f = np.zeros(6)
    last_sign = np.ones(6)
    reversals = 0
    log_t, log_r, log_ref, log_yawerr, log_f, log_u, log_q, log_w = [], [], [], [], [], [], [], []
    ekf_dt = 0.0025
    fail_injected = False
    for k in range(n_ctrl):
        t = k * 0.01
        st = plant.state
        x = np.concatenate([st.r_WB, st.q_WB, st.v_WB, st.w_B])
        ref, r_ref, yaw_ref = reference(t)
        if pending_nmpc is not None:
            apply_nmpc(nm, pending_nmpc)
            pending_nmpc = None
        ch = pol.update(t, st.w_B, st.q_WB)
        if ch is not None:
            apply_nmpc(nm, ch[0])
            apply_allocation(al, ch[1])
        if case.delay_comp_s > 0:       # as the NMPC node: start from the state the command will act on
            from safemav.nmpc.model import predict
            x = predict(x, u_last, case.delay_comp_s, npar.vehicle.mass_kg, np.asarray(npar.vehicle.inertia_kgm2))
        sol = nm.solve(x, ref)
        u_last = np.clip(sol.u0, nm.u_min, nm.u_max)
        res = al.allocate(sol.u0, t)
        f = res.f
        s = np.where(np.abs(f) > 1e-3, np.sign(f), last_sign)
        reversals += int(np.sum(s != last_sign))
        last_sign = s
        V = plant.battery().voltage_v
        queue.append((k * 10 + lag_steps, sim.vehicle.propulsion.command_from_thrust(f, V)))
        for j in range(10):
            tj = t + j * 0.001
            if not fail_injected and tj >= t_fail - 1e-9:
                plant.inject_fault(case.motor, 0.0)
                fail_injected = True
            while queue and queue[0][0] <= k * 10 + j:
                cmd_active = queue.pop(0)[1]
            if cmd_active is None:      # before the first command arrives: the first one (trim)
                cmd_active = queue[0][1]
            plant.step(0.001, cmd_active)
            if j in (1, 4, 6, 9) and math.isnan(t_det):       # ~400 Hz (2.5 ms mean)
                tt = t + (j + 1) * 0.001
                if case.known_failure:
                    if fail_injected and tt >= t_fail + case.detect_delay_s:
                        newly = [case.motor]
                    else:
                        newly = []
                else:
                    if case.imu_noise:
                        imu = plant.imu()
                        bg, ba = plant.imu_biases
                        gyro, acc_z = imu.gyro_B - bg, imu.acc_B[2] - ba[2]
                    else:
                        s2 = plant.state
                        gyro, acc_z = s2.w_B, s2.specific_force_B[2]
                    est = ekf.step(ekf_dt, deliverable(f, sim.vehicle.propulsion, V), gyro, acc_z)
                    newly = est.newly_failed
                if newly:
                    det_motor = int(newly[0])
                    t_det = tt
                    al.set_failed(det_motor, True)
                    ch = pol.on_failure(det_motor, tt)
                    if ch is not None:
                        apply_allocation(al, ch[1])
                        pending_nmpc = ch[0]
        st2 = plant.state
        log_t.append(t + 0.01)
        log_r.append(st2.r_WB.copy())
        log_ref.append(np.asarray(r_ref, dtype=float).copy())
        log_yawerr.append(abs((quat.yaw(st2.q_WB) - yaw_ref + math.pi) % (2 * math.pi) - math.pi))
        log_f.append(f.copy())
        log_u.append(sol.u0.copy())
        log_q.append(st2.q_WB.copy())
        log_w.append(st2.w_B.copy())
        if st2.crashed or (st2.on_ground and t > t_fail):
            break
    T = np.array(log_t)
    R = np.array(log_r)
    REF = np.array(log_ref)
    YE = np.degrees(np.array(log_yawerr))
    err = np.linalg.norm(R - REF, axis=1)
    post = T > t_fail
    g = sim.plant.ground
    hit_ground = bool(post.any() and np.min(R[post, 2]) < g.z_m + g.gear_height_m + 0.05)
    crashed = bool(plant.state.crashed or plant.state.on_ground or hit_ground) or len(T) < n_ctrl
    alt_loss = float(np.max(REF[post, 2] - R[post, 2])) if post.any() else math.nan
    ok = (err < 0.2) & (YE < 15.0)
    # recovered: inside the bounds from some time after the failure to the end (last 1 s at least)
    rec_t = math.nan
    recovered = False
    if not crashed and post.any() and ok[-1]:
        bad = np.flatnonzero(~ok & post)
        i0 = bad[-1] + 1 if len(bad) else np.flatnonzero(post)[0]
        if T[-1] - T[i0] >= 1.0 - 1e-9:
            recovered = True
            rec_t = float(T[i0] - t_fail)
    okp = err < 0.2
    pos_recovered = bool(not crashed and post.any() and okp[-1]
                         and (lambda b: T[-1] - T[(b[-1] + 1) if len(b) else np.flatnonzero(post)[0]] >= 1.0 - 1e-9)(
                             np.flatnonzero(~okp & post)))
    res = Result(
        case=case, detected=not math.isnan(t_det), detect_delay_s=float(t_det - t_fail),
        wrong_motor=bool(det_motor >= 0 and det_motor != case.motor), alt_loss_m=alt_loss,
        max_pos_err_m=float(err[post].max()) if post.any() else math.nan,
        max_yaw_err_deg=float(YE[post].max()) if post.any() else math.nan,
        final_pos_err_m=float(err[-1]), final_yaw_err_deg=float(YE[-1]), recovered=recovered,
        recovery_time_s=rec_t, pos_recovered=pos_recovered, rmse_post_m=float(np.sqrt(np.mean(err[post] ** 2))) if post.any() else math.nan,
        crashed=crashed, reversals=reversals, stages=[(round(a - t_fail, 3), b) for a, b in pol.events],
        box=[list(map(float, pol.box[0])), list(map(float, pol.box[1]))])
    if trace:
        res.trace = {"t": T, "r": R, "ref": REF, "yaw_err_deg": YE, "f": np.array(log_f), "u": np.array(log_u), "q": np.array(log_q), "w": np.array(log_w),
                     "t_fail": t_fail, "t_det": t_det}
    return res
