"""Failure reconfiguration policy (thesis 4.6-4.8.2): what the NMPC and the allocation get once a
motor is declared failed.

Why a policy is needed (measured in :mod:`safemav.recovery.harness`): with motor i failed the only
hover equilibrium has the opposite motor at f = 0, so yaw regulation needs that motor to change
direction around zero, and a reversal from speed is slow (thesis 4.5.3).  An NMPC that keeps the
healthy input box and gains asks for moments the five motors cannot give; the allocation then
reverses the opposite motor at full thrust while the motor still spins the other way, and the
vehicle diverges.

The policy is staged (both stages are thesis strategies of 4.6, applied in sequence):

1. ``stabilise`` (from the detection, ``stabilise_min_s`` .. ``stabilise_max_s``): no reversal, yaw
   dropped in the allocation (strategy (i) "drop the yaw control") and in the NMPC (zero yaw
   orientation gain), reduced input box.  Roll, pitch, thrust and position are recovered with
   positive thrusts only, which the motors execute at their normal speed.
2. ``recover`` (once the body rates are below ``rate_ok_radps`` and the tilt below ``tilt_ok_rad``):
   the configured strategy (thesis default: reverse the opposite motor) with a long direction
   hysteresis, allocation weights that keep the yaw moment cheap to give up, and a low NMPC yaw gain,
   so the yaw error is taken back slowly and the opposite motor reverses seldom.

Everything here is pure (numpy); the nodes and the harness call it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from safemav.common import vehicle as veh
from safemav.common.params import param
from safemav.common.vehicle import G, N_MOTORS, Vehicle

STRATEGIES = ("reverse_opposite", "drop_yaw", "all_bidirectional")


@dataclass(frozen=True)
class RecoveryParams:
    """Post-failure reconfiguration (the healthy settings stay those of the NMPC/allocation files)."""
    enabled: bool = param(True, doc="apply the policy on the first declared failure")
    strategy: str = param("reverse_opposite", choices=STRATEGIES,
                          doc="final strategy (thesis 4.8.2: reverse the motor opposite the failed one)")
    # ---------------------------------------------------------------- stage 1: stabilise
    stabilise_min_s: float = param(0.2, lo=0, hi=5, unit="s", assumed=True,
                                   doc="stage 1 (no reversal, yaw dropped) lasts at least this")
    stabilise_max_s: float = param(1.5, lo=0, hi=10, unit="s", assumed=True,
                                   doc="stage 1 ends after this even if the rates are not yet small")
    rate_ok_radps: float = param(1.0, gt=0, hi=10, unit="rad/s", assumed=True,
                                 doc="roll/pitch rate below which stage 2 may start")
    tilt_ok_rad: float = param(0.3, gt=0, hi=1.5, unit="rad", assumed=True,
                               doc="tilt below which stage 2 may start")
    # ---------------------------------------------------------------- NMPC
    box: str = param("hover_cut", choices=["admissible", "hover_cut", "healthy"],
                     doc="NMPC input box after the failure: 'admissible' = every corner in the projection "
                         "of the admissible set (eq 4.9, motor failed) for the thrust range box_thrust_n; "
                         "'hover_cut' = roll/pitch half width admissible at T = m g, thrust range of the "
                         "healthy box; 'healthy' = unchanged")
    box_mz_nm: float = param(0.15, gt=0, hi=1.0, unit="N m", assumed=True,
                             doc="yaw-moment half width of the reduced box")
    box_thrust_n: tuple[float, ...] = param([13.0, 25.0], length=2, gt=0, unit="N", assumed=True,
                                            doc="collective-thrust range of the reduced box")
    box_margin: float = param(0.9, gt=0, hi=1.0, assumed=True,
                              doc="roll/pitch half width = this x the largest one whose corners are admissible")
    stabilise_thrust_min_mg: float = param(0.87, lo=0, hi=0.95, assumed=True,
                                           doc="collective-thrust floor of the NMPC box in stage 1, x m g: the "
                                               "NMPC may not trade altitude for attitude while the vehicle is "
                                               "still rotating (0.87 m g cut the altitude loss with a 0.17 s "
                                               "detection from 0.49 to 0.40 m)")
    q_q_stabilise: tuple[float, ...] = param([5.0, 5.0, 0.0], length=3, lo=0, assumed=True,
                                             doc="NMPC orientation gain in stage 1 (yaw dropped)")
    q_q_recover: tuple[float, ...] = param([5.0, 5.0, 3.0], length=3, lo=0, assumed=True,
                                           doc="NMPC orientation gain in stage 2 (low yaw gain)")
    q_w_post: tuple[float, ...] = param([0.5, 0.5, 0.5], length=3, lo=0, assumed=True,
                                        doc="NMPC body-rate gain after the failure (damping)")
    pos_gain_scale: tuple[float, ...] = param([1.0, 1.0, 1.0], length=3, gt=0, hi=20, assumed=True,
                                              doc="NMPC position gains (q_r, qN_r) x this (per axis) after the failure")
    box_cap_healthy: bool = param(False, doc="true: the reduced box is never wider than the healthy one; false: only its yaw-moment and thrust limits are capped (the roll/pitch authority of the five motors is larger than the healthy 4-D box, which is limited by its corners)")
    vel_gain_scale: float = param(1.0, gt=0, hi=10, assumed=True,
                                  doc="NMPC velocity gains (q_v, qN_v) x this after the failure")
    r_u_post: tuple[float, ...] = param([2.0, 2.0, 2.0, 0.02], length=4, lo=0, assumed=True,
                                        doc="NMPC input weights after the failure (roll/pitch and yaw 2x the healthy ones; a higher yaw weight left a yaw offset under a yaw-moment mismatch)")
    # ---------------------------------------------------------------- allocation
    alloc_weights_post: tuple[float, ...] = param([10.0, 10.0, 0.3, 1.0], length=4, gt=0, assumed=True,
                                                  doc="allocation W after the failure (yaw given up first)")
    t_hyst_post_s: float = param(0.5, lo=0, hi=5, unit="s", assumed=True,
                                 doc="direction hysteresis of the reversible motor after the failure "
                                     "(Table 4.2: 0.1 s healthy)")

    def validate(self):
        if self.stabilise_min_s > self.stabilise_max_s:
            raise ValueError("need stabilise_min_s <= stabilise_max_s")
        if not self.box_thrust_n[0] < self.box_thrust_n[1]:
            raise ValueError("box_thrust_n must be [min, max] with min < max")


# ---------------------------------------------------------------------- reduced input box
def reduced_box(vehicle: Vehicle, failed, strategy: str, mz_nm: float, thrust_n, margin: float):
    """4-D NMPC box after a failure: [-a,-a,-mz,Tmin]..[a,a,mz,Tmax].

    With a motor failed, M_z is coupled to M_x, M_y (thesis 4.6) and any box whose M_z range is
    independent of the roll/pitch range is tiny.  The allocation gives up the yaw moment first
    (its weight is the smallest), so the roll/pitch/thrust part of the box is taken from the
    projection of the admissible set V (eq 4.9, failed motors at zero, the strategy's reversible
    motors) onto (M_x, M_y, T): a = margin x the largest half width for which every corner
    (+-a, +-a, Tmin|Tmax) is producible with some M_z (an LP per allowed direction pattern).  The
    thrust range is shrunk towards m g until a > 0 exists.  The yaw half width ``mz_nm`` is what the
    NMPC may ask for; the allocation honours it where the coupling allows.
    Returns (u_min, u_max, info) or None."""
    from scipy.optimize import linprog

    failed_idx = [int(i) for i in np.flatnonzero(np.asarray(failed, dtype=bool))]
    prop = vehicle.propulsion
    rev = reversible_motors(failed_idx, strategy)
    pats = []
    for p in range(1 << N_MOTORS):
        d = np.array([(p >> i) & 1 for i in range(N_MOTORS)], dtype=bool)
        if np.any(d & ~rev):
            continue
        A = veh.allocation_matrix(vehicle.arm_length_m, prop, d)[[0, 1, 3]]
        lo, hi = prop.bounds(d)
        lo[failed_idx] = hi[failed_idx] = 0.0
        pats.append((A, list(zip(lo, hi))))

    def ray(d2, tt):
        """Largest a with (a d2, tt) producible (max over the allowed patterns; each is convex)."""
        best = -1.0
        for A, b in pats:
            Aeq = np.hstack([A, -np.array([[d2[0]], [d2[1]], [0.0]])])
            r = linprog(np.r_[np.zeros(N_MOTORS), -1.0], A_eq=Aeq, b_eq=[0.0, 0.0, tt], bounds=b + [(0.0, 10.0)],
                        method="highs")
            if r.status == 0:
                best = max(best, float(r.x[-1]))
        return best

    mg = vehicle.hover_thrust_n
    t_lo, t_hi = float(thrust_n[0]), float(thrust_n[1])
    for _ in range(40):
        a_max = min(ray((sx, sy), tt) for sx in (-1, 1) for sy in (-1, 1) for tt in (t_lo, t_hi))
        if a_max > 1e-3:
            break
        t_lo = mg - 0.9 * (mg - t_lo)
        t_hi = mg + 0.9 * (t_hi - mg)
    else:
        return None
    a = margin * a_max
    return [-a, -a, -mz_nm, t_lo], [a, a, mz_nm, t_hi], {"a_max": a_max, "thrust": [t_lo, t_hi]}


def reversible_motors(failed: list[int], strategy: str) -> np.ndarray:
    rev = np.zeros(N_MOTORS, dtype=bool)
    if strategy == "reverse_opposite":
        for i in failed:
            rev[veh.opposite_motor(i)] = True
    elif strategy == "all_bidirectional":
        rev[:] = True
    rev[failed] = False
    return rev


# ---------------------------------------------------------------------- the state machine
@dataclass(frozen=True)
class NmpcConfig:
    """What the NMPC core gets (apply with Nmpc.set_input_bounds / set_weights)."""
    u_min: tuple
    u_max: tuple
    weights: object            # safemav.nmpc.params.NmpcWeights


@dataclass(frozen=True)
class AllocationConfig:
    """What the allocation core gets (apply with :func:`apply_allocation`)."""
    strategy: str              # the allocator's failure_strategy for this stage
    weights: tuple
    t_hyst_s: float


class RecoveryPolicy:
    """Decides the stage and the configurations.  Call :meth:`on_failure` once per declared
    failure and :meth:`update` at every control tick; each returns the new configurations when the
    stage changes (else None)."""

    def __init__(self, params: RecoveryParams, vehicle: Vehicle, nmpc_weights, nmpc_box,
                 alloc_weights, t_hyst_s: float):
        self.p = params
        self.vehicle = vehicle
        self.healthy_weights = nmpc_weights
        self.healthy_box = (tuple(nmpc_box[0]), tuple(nmpc_box[1]))
        self.healthy_alloc = AllocationConfig("reverse_opposite", tuple(alloc_weights), float(t_hyst_s))
        self.failed = np.zeros(N_MOTORS, dtype=bool)
        self.stage = "healthy"
        self.t_failure = math.nan
        self.t_stage = math.nan
        self.box = self.healthy_box
        self.boxes: dict = {}
        self.box_info: dict = {}
        self.events: list[tuple[float, str]] = []
        # boxes for every single failure, computed now (~0.05 s each) and not in a control tick
        self._box_cache: dict = {}
        if params.enabled and params.box != "healthy":
            for i in range(N_MOTORS):
                f = np.zeros(N_MOTORS, dtype=bool)
                f[i] = True
                self._boxes_for(f)

    def on_failure(self, i: int, t: float):
        """Motor i (0-based) declared failed at t.  Returns (NmpcConfig, AllocationConfig) or None."""
        i = int(i)
        if not self.p.enabled or self.failed[i]:
            return None
        self.failed[i] = True
        self.boxes, self.box_info = self._boxes_for(self.failed)
        if math.isnan(self.t_failure):
            self.t_failure = t
        first_stage = "stabilise" if self.p.stabilise_max_s > 0 else "recover"
        return self._enter(first_stage, t)

    def _boxes_for(self, failed: np.ndarray):
        key = tuple(bool(x) for x in failed)
        if key in self._box_cache:
            return self._box_cache[key]
        boxes, info = {}, {}
        if self.p.box != "healthy":
            mg = self.vehicle.hover_thrust_n
            tr = self.p.box_thrust_n if self.p.box == "admissible" else (mg - 1e-3, mg + 1e-3)
            for stage, strat in (("stabilise", "drop_yaw"), ("recover", self.p.strategy)):
                r = reduced_box(self.vehicle, failed, strat, self.p.box_mz_nm, tr, self.p.box_margin)
                if r is not None:
                    lo, hi = list(r[0]), list(r[1])
                    if self.p.box == "hover_cut":
                        lo[3], hi[3] = self.healthy_box[0][3], self.healthy_box[1][3]
                    # never wider than the healthy box (its limits may have other reasons)
                    if self.p.box_cap_healthy:
                        lo = [max(a, b) for a, b in zip(lo, self.healthy_box[0])]
                        hi = [min(a, b) for a, b in zip(hi, self.healthy_box[1])]
                    else:   # yaw moment and thrust never wider than healthy; roll/pitch from V
                        lo[2:] = [max(a, b) for a, b in zip(lo[2:], self.healthy_box[0][2:])]
                        hi[2:] = [min(a, b) for a, b in zip(hi[2:], self.healthy_box[1][2:])]
                    if stage == "stabilise":
                        lo[3] = max(lo[3], self.p.stabilise_thrust_min_mg * mg)
                    boxes[stage] = (tuple(lo), tuple(hi))
                    info[stage] = r[2]
        self._box_cache[key] = (boxes, info)
        return boxes, info

    def update(self, t: float, w_B, q_WB):
        """Stage transition check (state: body rate, attitude quaternion xyzw)."""
        if self.stage != "stabilise":
            return None
        age = t - self.t_stage
        if age < self.p.stabilise_min_s:
            return None
        w = np.asarray(w_B, dtype=float)
        q = np.asarray(q_WB, dtype=float)
        # tilt = angle between body z and world z
        cz = 1.0 - 2.0 * (q[0] * q[0] + q[1] * q[1])
        tilt = math.acos(max(-1.0, min(1.0, cz)))
        calm = math.hypot(w[0], w[1]) < self.p.rate_ok_radps and tilt < self.p.tilt_ok_rad
        if calm or age >= self.p.stabilise_max_s:
            return self._enter("recover", t)
        return None

    def _enter(self, stage: str, t: float):
        self.stage = stage
        self.t_stage = t
        self.events.append((t, stage))
        return self.nmpc_config(), self.allocation_config()

    def nmpc_config(self) -> NmpcConfig | None:
        w = self.healthy_weights
        if w is None:                      # a user that only applies the allocation half
            return None
        if self.stage == "healthy":
            return NmpcConfig(self.healthy_box[0], self.healthy_box[1], w)
        qq = self.p.q_q_stabilise if self.stage == "stabilise" else self.p.q_q_recover
        w = dataclasses.replace(w, q_q=tuple(qq), qN_q=tuple(qq), q_w=tuple(self.p.q_w_post),
                                qN_w=tuple(self.p.q_w_post), r_u=tuple(self.p.r_u_post),
                                q_r=tuple(np.asarray(self.p.pos_gain_scale) * np.asarray(w.q_r)),
                                qN_r=tuple(np.asarray(self.p.pos_gain_scale) * np.asarray(w.qN_r)),
                                q_v=tuple(self.p.vel_gain_scale * np.asarray(w.q_v)),
                                qN_v=tuple(self.p.vel_gain_scale * np.asarray(w.qN_v)))
        self.box = self.boxes.get(self.stage, self.healthy_box)
        return NmpcConfig(self.box[0], self.box[1], w)

    def allocation_config(self) -> AllocationConfig:
        if self.stage == "healthy":
            return self.healthy_alloc
        strat = "drop_yaw" if self.stage == "stabilise" else self.p.strategy
        return AllocationConfig(strat, tuple(self.p.alloc_weights_post), float(self.p.t_hyst_post_s))


# ---------------------------------------------------------------------- applying it to the cores
def apply_nmpc(nmpc, cfg: NmpcConfig) -> None:
    """Reduced box and weights through the core's run-time setters (no rebuild)."""
    nmpc.set_input_bounds(cfg.u_min, cfg.u_max)
    nmpc.set_weights(cfg.weights)


def apply_allocation(alloc, cfg: AllocationConfig) -> None:
    """Allocation core reconfiguration.

    The allocation core has no run-time setter for its weights, strategy or t_hyst: until it gets one
    (recommended: ``Allocator.reconfigure(weights=, failure_strategy=, t_hyst_s=)``) we replace its
    frozen parameter object and let ``set_failed`` rebuild the pattern QPs (direction state and
    hysteresis timers are kept)."""
    p = alloc.params
    prop = dataclasses.replace(p.vehicle.propulsion, t_hyst_s=cfg.t_hyst_s)
    # drop_yaw (no reversal) keeps the configured yaw weight: the allocation still makes the yaw
    # moment it can with positive thrusts instead of letting the heading spin up
    alloc.params = dataclasses.replace(p, weights=tuple(cfg.weights), failure_strategy=cfg.strategy,
                                       drop_yaw_weight=float(cfg.weights[2]),
                                       vehicle=dataclasses.replace(p.vehicle, propulsion=prop))
    failed = alloc.failed
    for i in np.flatnonzero(failed):
        alloc.set_failed(int(i), True)
    if not failed.any():
        alloc.set_failed(0, False)   # rebuild only


__all__ = ["RecoveryParams", "RecoveryPolicy", "NmpcConfig", "AllocationConfig", "reduced_box",
           "apply_nmpc", "apply_allocation", "STRATEGIES", "G"]
