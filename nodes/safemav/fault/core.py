"""Motor-health EKF (thesis 4.7, eq 4.10-4.12, Table 4.1).

The effective thrust of motor i is L(h_i) f_i with L(h) = 1.05 / (1 + exp(-h)); an EKF at
400 Hz estimates x = [w_B (3), f (6), h (6), d_B (3)] (18 states: the thesis's 15 plus a slow
external torque) from the commanded thrusts f_ref (allocation output), the bias-corrected gyro
and the body-z specific force (T ~ m a_z).  Motor i is declared failed when
L(h_i + 3 sigma_i) < 0.5 (sigma_i from P) for ``confirm_steps`` consecutive steps; from then on
the reduced model f_i^r = f_i = 0 (states pinned, covariance rows/columns zeroed -- the model
reduction of Simon 2010) keeps estimating the other motors.  At most ``max_failures`` are
declared (the strategies of 4.6 handle one).

Noise densities are continuous: Q_w = sigma_w^2 dt; eq 4.11b is read as
df/dt = (f_r - f)/tau_f + w_f with density sigma_f (with w_f inside the bracket as printed,
Table 4.1 would give a stationary thrust std of 6.6 N and h would be unobservable).
Defaults that differ from Table 4.1 (sigma_w 1.0 vs 3.16, sigma_f 4.0 vs 0.94, sigma_h 1.0 vs
0.31, tau_h 5 vs 0.3 s) were chosen with ``safemav.fault.testsim``: with the Table 4.1 values
the prior on h is so stiff (L is flat near h_bar and pulled back within 0.3 s) that a missing
motor is spread over its neighbours instead of being identified; THESIS_TABLE_4_1 restores them.

Robustness additions (the thesis lists false-alarm robustness as future work):
  * direction-aware model: each motor's moment coefficient follows the sign of its thrust
    (k_M^+ / k_M^-), and while a motor reverses (its reference changed sign less than
    ``reversal_hold_s`` ago) the thrust model uses the slower ``tau_f_reversal`` and a large
    ``sigma_f_reversal``: a reversal transient is explained by the thrust state, not by h;
  * the yaw axis, whose model is the least reliable (k_M, J_z, rotor reaction torques), gets
    its own, larger angular-acceleration noise ``sigma_w_yaw``;
  * Huber-type innovation gating: a measurement whose normalised innovation exceeds
    ``gate_sigma`` has its R inflated (bounded influence: IMU spikes, vibration bursts) but is
    not discarded, so a persistent failure signature still gets through;
  * the failure must hold for ``confirm_steps`` consecutive steps, counted only while the motor
    is commanded at least ``detect_min_thrust_n`` (near zero thrust L is ill-conditioned);
  * slow external-torque states d_B (Gauss-Markov, tau_d = 30 s) absorb CoM offsets and slowly
    varying model errors, so they do not bias the health states;
  * a common-mode scale s of the collective thrust (issue 19): a vehicle heavier than its model (a
    payload, a bigger battery) or propellers weaker than k_T (air density, wear) make all six motors
    look weak alike in m a_z. With h alone the filter, and above all the isolation's no-failure model
    (h at h_bar), read 10-20 % of missing collective thrust as "one motor of six stopped": false
    declarations at take-off at +20 % mass and -10 % thrust in the robustness campaign, and in the
    test simulation at +20 % mass. s is first measured over ``scale_first_look_s`` in the air (the
    ratio of the integrals of m a_z and sum f_ref; the filter waits meanwhile: with s still 1, the
    thrust ramp of a heavy take-off spread a 20 % deficit over the h and tripped the isolation 1-2.5 s
    later), then follows LPF(m a_z) / LPF(sum f_ref) over ``scale_tau_s``, learnt in
    the air only (the caller's ``learn_scale``: on the ground the contact carries the weight) and
    only while the filter sees nothing wrong (no motor below ``scale_freeze_L``, no deficit count, no
    failure, no innovation over ``scale_freeze_nis`` in the last ``scale_holdoff_s``); the EKF and the
    isolation get m a_z / s, s being the ratio's part beyond ``scale_deadband`` (5 %: the filter
    without s held its figures that far). It is outside the EKF on purpose: as a state,
    the uniform-deficit direction is shared by s and the six h, and the split (set by their process
    noises) either left a mass error in the h for seconds or let s take part of a real failure's
    deficit (measured, in the test simulation: a failure at +20 % mass declared on the wrong motor, a
    held failure never declared). Frozen while anything looks wrong, a failure's evidence stays whole;
  * h is clamped to [h_min, h_max] (h_max just above h_bar) so that an update cannot push an
    estimate into the flat top of the logistic where it would stay stuck;
  * the thrust states start at the first reference (no start-up transient in h).

Isolation (not in the thesis).  Near h_bar the logistic is flat, so the motor whose h happens to
sit lowest when a failure starts is the most sensitive one, and the EKF can pour the missing
moment into the wrong motor (e.g. the two neighbours of the failed one: together they give the
same roll/pitch moment).  Detection is the EKF's job, identification is not left to that
accident: when the EKF declares a motor (or the summed health deficit says one is missing but
is spread over several), the last ``isolate_max_window_s`` of inputs are replayed from the
snapshot taken then through the no-failure model and six reduced models "motor j stopped, the
others healthy" (h frozen, tighter roll/pitch process noise; yaw not scored), and the best "healthy until tau, motor j
stopped from tau" among the EKF's choice, its two neighbours and the opposite motor (its
possible confusions) is declared if it beats the no-failure model by ``isolate_min_gain`` and the
EKF's choice by ``isolate_min_margin`` (``HealthEkf._isolate``); otherwise nothing is declared and the filter restarts healthy from the
no-failure replay (a false alarm avoided).  The chosen model's replayed state becomes the filter's.
``last_isolation`` keeps the scores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safemav.common import vehicle as veh
from safemav.common.params import param, section
from safemav.common.vehicle import N_MOTORS, Vehicle

from . import ekf as K


# Table 4.1 values where our defaults differ (FaultParams(**THESIS_TABLE_4_1) puts them back).
# Measured in the test simulation (12 runs, seeds 20-25, hover + aggressive): a plain Table 4.1
# filter (these values, and no d_B, gating, reversal hold or confirmation) detects 7 of 12
# switched-off motors within 0.2 s, misses 3 within 0.5 s and declares wrong motors in 2 runs;
# our defaults detect 11 within 0.2 s and the 12th at 0.5 s, with no wrong declaration.
THESIS_TABLE_4_1 = {"sigma_w": 3.16, "sigma_w_yaw": 3.16, "sigma_f": 0.94, "sigma_h": 0.31, "tau_h": 0.3}


def thrust_caps(prop, voltage_v: float) -> tuple[float, float]:
    """(most positive, most negative) thrust a full command gives at this battery voltage (eq 2.9 at V);
    (inf, -inf) without a valid reading."""
    if not (voltage_v > 0 and math.isfinite(voltage_v)):
        return math.inf, -math.inf
    return float(prop.thrust_from_command(1.0, voltage_v)), float(prop.thrust_from_command(-1.0, voltage_v))


def deliverable(f_ref, prop, voltage_v: float, caps: tuple[float, float] | None = None) -> np.ndarray:
    """The thrusts the motors can deliver for f_ref at this battery voltage: |f| capped at what a full
    command gives (eq 2.9 at V).  A sagging battery caps them below the allocation's f_max (the MAVLink
    node clips the command at 1): without the cap the filter would read the missing thrust as a weak
    motor (the fault soak's false alarm after 16 min of aggressive flight: 7.5 N asked, 5.1 N possible).
    ``caps``: precomputed ``thrust_caps(prop, voltage_v)`` (a 400 Hz caller computes them per battery reading)."""
    hi, lo = caps if caps is not None else thrust_caps(prop, voltage_v)
    return np.clip(np.asarray(f_ref, dtype=float), lo, hi)


@dataclass(frozen=True)
class FaultParams:
    vehicle: Vehicle = section(Vehicle)
    # Table 4.1
    sigma_w: float = param(1.0, gt=0, unit="rad/(s sqrt(Hz))", assumed=True,
                           doc="roll/pitch angular rate model noise density (Table 4.1: 3.16; see module doc)")
    sigma_f: float = param(4.0, gt=0, unit="N/sqrt(Hz)", assumed=True,
                           doc="thrust model noise density on df/dt (Table 4.1: 0.94; see module doc)")
    tau_f: float = param(0.01, gt=0, hi=1.0, unit="s", doc="thrust model time constant (spin-up; and spin-down "
                                                            "unless tau_f_down is set)")
    tau_f_down: float = param(0.0, lo=0, hi=1.0, unit="s", assumed=True,
                              doc="spin-down time constant (|f_ref| below the thrust state): ESCs without active "
                                  "braking are slower down than up; 0 = tau_f")
    sigma_h: float = param(1.0, gt=0, unit="1/sqrt(Hz)", assumed=True,
                           doc="health model noise density (Table 4.1: 0.31; see module doc)")
    tau_h: float = param(5.0, gt=0, hi=100.0, unit="s", assumed=True,
                         doc="health model time constant (Table 4.1: 0.3; see module doc)")
    h_bar: float = param(2.99, doc="health attraction point, L(h_bar) ~ 1")
    sigma_gyro: float = param(0.01, gt=0, unit="rad/s", doc="angular rate measurement noise")
    sigma_T: float = param(0.1, gt=0, unit="N", doc="collective thrust measurement noise")
    # detection rule (thesis 4.7)
    L_max: float = param(1.05, gt=1.0, hi=2.0, doc="scale of the logistic L(h) = L_max/(1+e^-h)")
    fail_threshold: float = param(0.5, gt=0, lt=1.0, doc="failed when L(h + n sigma) < this")
    n_sigma: float = param(3.0, lo=0, hi=10, doc="sigmas added to h in the failure test")
    confirm_steps: int = param(10, lo=1, hi=400, assumed=True, doc="consecutive steps the test must hold")
    max_failures: int = param(1, lo=0, hi=6, assumed=True,
                              doc="failures declared at most (the strategies of 4.6 handle one)")
    detect_min_thrust_n: float = param(1.0, lo=0, hi=10.0, assumed=True, unit="N",
                                       doc="the test only counts while |f_ref| >= this: near zero thrust "
                                           "the ratio L is ill-conditioned and a stopped motor cannot be told apart")
    # robustness (not in the thesis)
    sigma_w_yaw: float = param(3.0, gt=0, assumed=True, unit="rad/(s sqrt(Hz))",
                               doc="yaw angular rate model noise density (k_M, J_z, rotor torques)")
    tau_f_reversal: float = param(0.05, gt=0, hi=1.0, assumed=True, unit="s",
                                  doc="thrust time constant while a motor reverses")
    sigma_f_reversal: float = param(20.0, gt=0, assumed=True, unit="N/sqrt(Hz)",
                                    doc="thrust model noise density while a motor reverses")
    reversal_hold_s: float = param(0.25, lo=0, hi=2.0, assumed=True, unit="s",
                                   doc="how long after a reference sign change a motor counts as reversing")
    stop_thrust_n: float = param(0.1, lo=0, hi=5.0, assumed=True, unit="N",
                                 doc="|f_ref| below this counts as a commanded stop: from then until "
                                     "reversal_hold_s after the command rises again the thrust model uses "
                                     "tau_f_stop / sigma_f_stop (slow spin-down, slow restart; 0 = off)")
    tau_f_stop: float = param(0.01, gt=0, hi=1.0, assumed=True, unit="s",
                              doc="thrust time constant around a commanded stop (a property of the motors: "
                                  "their spin-down / restart, slower than tau_f on many ESCs)")
    sigma_f_stop: float = param(4.0, gt=0, assumed=True, unit="N/sqrt(Hz)",
                                doc="thrust model noise density around a commanded stop")
    zero_thrust_n: float = param(0.05, gt=0, hi=1.0, assumed=True, unit="N",
                                 doc="|f_ref| below this does not define a direction")
    gate_sigma: float = param(4.0, gt=1.0, assumed=True, doc="Huber gate on normalised innovations")
    tau_d: float = param(30.0, gt=0, hi=1000.0, assumed=True, unit="s",
                         doc="time constant of the external-torque (gust, model error) states")
    sigma_d_xy: float = param(0.03, gt=0, assumed=True, unit="N m/sqrt(Hz)",
                              doc="noise density of the roll/pitch external torque")
    sigma_d_z: float = param(0.01, gt=0, assumed=True, unit="N m/sqrt(Hz)",
                             doc="noise density of the yaw external torque")
    iterations: int = param(1, lo=1, hi=10, assumed=True,
                            doc="Gauss-Newton iterations of the measurement update (1 = plain EKF)")
    thrust_scale: bool = param(True, doc="learn the common-mode scale s of the collective thrust (mass or "
                                         "k_T error, see module doc); False: s = 1 (the filter before issue 19)")
    scale_tau_s: float = param(3.0, gt=0, hi=100, unit="s", assumed=True,
                               doc="time constant of the two low-passes whose ratio is s: long against a "
                                   "failure's first 0.1 s, short against a flight. Measured in the test "
                                   "simulation (48 switched-off motors, median delay; aggressive healthy "
                                   "flight at 0.8/1.15/1.2 x mass, seeds 0-3), before the first look and the "
                                   "dead band: off 82 ms and 2 false declarations; 1 s 88 ms, 2 s 86 ms, "
                                   "3 s 84.5 ms, none; with both (the defaults) 82 ms, none")
    scale_freeze_L: float = param(0.5, gt=0, lt=1.0, assumed=True,
                                  doc="s is held while any commanded motor's L(h) is below this (a failure drops "
                                      "its L below 0.5 within tens of ms; a uniform deficit spreads 10-20 % over "
                                      "all six). Holding on a spread of the L instead (0.1) kept s from learning "
                                      "in aggressive flight, where the L spread that much anyway")
    scale_freeze_nis: float = param(3.0, gt=0, assumed=True,
                                    doc="s is held for scale_holdoff_s after a normalised innovation above this")
    scale_first_look_s: float = param(0.25, lo=0, hi=5.0, unit="s", assumed=True,
                                      doc="the first this long of learn_scale (just after lift-off) only measure "
                                          "s, as the ratio of the integrals; the filter starts after it. 0: none")
    scale_holdoff_s: float = param(0.2, lo=0, hi=5.0, unit="s", assumed=True,
                                   doc="how long s is held after a large innovation")
    scale_deadband: float = param(0.05, lo=0, hi=0.5, assumed=True,
                                  doc="s takes only the part of the measured ratio beyond this: the filter without "
                                      "s held its figures to +10 % mass and -5 % thrust (robustness campaign), and "
                                      "a corrected operating point delayed some hover detections by 20-30 ms in the "
                                      "test simulation (the h sit at their clamp)")
    scale_min: float = param(0.6, gt=0, lt=1.0, assumed=True, doc="clamp of s (beyond: not a model error)")
    scale_max: float = param(1.4, gt=1.0, hi=3.0, assumed=True, doc="clamp of s")
    # isolation (not in the thesis): which motor, once the EKF says "a motor"
    isolate: bool = param(True, doc="re-decide a declared failure between the single-motor hypotheses "
                                    "over the window since the onset (see module doc)")
    isolate_deficit: float = param(1.2, gt=0, hi=6.0, assumed=True,
                                   doc="also isolate when sum(1 - L(h_i)) over the commanded motors stays "
                                       "at least this for confirm_steps (a missing motor spread over several)")
    isolate_min_gain: float = param(150.0, lo=0, assumed=True,
                                    doc="score gain of the best stopped-motor model over the no-failure "
                                        "model needed to declare; otherwise the filter is reset to healthy")
    isolate_sigma_w: float = param(0.3, gt=0, assumed=True, unit="rad/(s sqrt(Hz))",
                                   doc="roll/pitch rate noise of the replay models (yaw scaled as sigma_w_yaw)")
    isolate_sigma_f: float = param(1.0, gt=0, assumed=True, unit="N/sqrt(Hz)",
                                   doc="thrust noise of the replay models")
    isolate_min_gain_ekf: float = param(0.0, lo=0, assumed=True,
                                        doc="the same veto for a declaration by the EKF's own test (0 = none: "
                                            "the EKF's declaration stands unless another motor is clearly better)")
    isolate_tau_f: float = param(0.0, lo=0, hi=1.0, assumed=True, unit="s",
                                 doc="spin-up time constant of the replay models (0 = tau_f).  The filter's "
                                     "tau_f is a detection tuning; the models compared in the isolation should "
                                     "spin up like the motors do, or a hard healthy spin-up (f_ref to its "
                                     "limit) looks like a weak motor to the no-failure model too")
    isolate_tau_f_down: float = param(0.0, lo=0, hi=1.0, assumed=True, unit="s",
                                      doc="spin-down time constant of the replay models (0 = tau_f_down)")
    isolate_min_post_s: float = param(0.02, gt=0, hi=0.2, assumed=True, unit="s",
                                      doc="a change point needs at least this much data after it")
    isolate_refine: int = param(3, lo=0, hi=6, assumed=True,
                                doc="best candidates re-replayed from the no-failure state at their change point")
    isolate_yaw_weight: float = param(0.0, lo=0, hi=1.0, assumed=True,
                                      doc="weight of the yaw-rate innovations in the comparison (roll/pitch "
                                          "direction and thrust tell the motor; yaw carries the least reliable "
                                          "model: rotor reaction torques on spin-down)")
    isolate_min_margin: float = param(300.0, lo=0, assumed=True,
                                      doc="score margin needed to overrule the EKF's own choice; without one "
                                          "(deficit trigger), over the second best, else it is repeated "
                                          "isolate_retry_s later")
    isolate_retry_s: float = param(0.02, gt=0, hi=1.0, assumed=True, unit="s",
                                   doc="wait before repeating an undecided isolation")
    isolate_min_history_s: float = param(0.1, lo=0, hi=1.0, assumed=True, unit="s",
                                         doc="no declaration (of any kind) before this much data since the last reset")
    isolate_cooldown_s: float = param(0.25, lo=0, hi=5.0, assumed=True, unit="s",
                                      doc="after the no-failure model won, no declaration (of any kind) for this long")
    isolate_max_window_s: float = param(0.25, gt=0, hi=1.0, assumed=True, unit="s",
                                        doc="longest window replayed (also the ring-buffer length)")
    h_min: float = param(-6.0, assumed=True)
    h_max: float = param(3.0, assumed=True,
                         doc="just above h_bar (L <= 1): an update cannot push h into the flat top")
    # initialisation and input checks
    sigma_w0: float = param(0.5, gt=0, assumed=True, unit="rad/s")
    sigma_f0: float = param(1.0, gt=0, assumed=True, unit="N")
    dt_min_s: float = param(1e-4, gt=0, assumed=True, unit="s")
    dt_max_s: float = param(0.05, gt=0, assumed=True, unit="s", doc="longer steps are rejected")

    def validate(self):
        if not self.h_min < self.h_bar < self.h_max:
            raise ValueError("need h_min < h_bar < h_max")
        if self.dt_min_s >= self.dt_max_s:
            raise ValueError("need dt_min_s < dt_max_s")


def logistic(h, L_max: float = 1.05):
    return L_max / (1.0 + np.exp(-np.asarray(h, dtype=float)))


@dataclass(slots=True)
class HealthEstimate:
    L: np.ndarray            # (6,) L(h), ~1 healthy, ~0 stopped
    L_lo: np.ndarray         # (6,) L(h - n sigma)
    L_hi: np.ndarray         # (6,) L(h + n sigma); failure when < fail_threshold
    failed: np.ndarray       # (6,) bool, latched
    newly_failed: list       # motor indices (0-based) declared failed in this step
    h: np.ndarray            # (6,) health states
    sigma_h: np.ndarray      # (6,) their standard deviations
    f: np.ndarray            # (6,) estimated thrust states, N
    w_B: np.ndarray          # (3,) estimated body rate, rad/s
    nis: np.ndarray          # (4,) normalised innovations (gyro x, y, z, thrust)
    rejected: bool = False   # this step's input was invalid; state unchanged
    n_rejected: int = 0
    n_gated: int = 0         # total innovations whose influence was limited
    isolation: dict | None = None  # set on the step a failure is declared (see HealthEkf._isolate)
    thrust_scale: float = 1.0      # s: collective thrust measured / commanded (module doc)


class HealthEkf:
    """Stateful health EKF.  ``step`` never raises on bad input (rejects and counts)."""

    def __init__(self, params: FaultParams | None = None):
        self.params = p = params or FaultParams()
        v = p.vehicle
        prop = v.propulsion
        Ap = veh.allocation_matrix(v.arm_length_m, prop, np.zeros(N_MOTORS, bool))
        An = veh.allocation_matrix(v.arm_length_m, prop, np.ones(N_MOTORS, bool))
        self._Apos = np.ascontiguousarray(Ap[:3])
        self._Aneg = np.ascontiguousarray(An[:3])
        J = v.inertia_kgm2
        par = np.zeros(K.NPAR)
        par[K.K_LMAX], par[K.K_HBAR], par[K.K_TAUH] = p.L_max, p.h_bar, p.tau_h
        par[K.K_SW], par[K.K_SWZ], par[K.K_SH] = p.sigma_w, p.sigma_w_yaw, p.sigma_h
        par[K.K_RG], par[K.K_RT] = p.sigma_gyro ** 2, p.sigma_T ** 2
        par[K.K_MASS] = v.mass_kg
        par[K.K_JX], par[K.K_JY], par[K.K_JZ] = J
        par[K.K_GATE], par[K.K_HMIN], par[K.K_HMAX] = p.gate_sigma, p.h_min, p.h_max
        par[K.K_TAUD], par[K.K_SDXY], par[K.K_SDZ] = p.tau_d, p.sigma_d_xy, p.sigma_d_z
        par[K.K_NIT] = p.iterations
        self._par = par
        cst = np.zeros(K.NC)
        cst[K.C_FLO] = prop.f_min_neg if prop.bidirectional else prop.f_min_pos
        cst[K.C_FHI] = prop.f_max_pos
        cst[K.C_ZERO], cst[K.C_HOLD] = p.zero_thrust_n, p.reversal_hold_s
        cst[K.C_TAUF], cst[K.C_TAUR], cst[K.C_SIGF], cst[K.C_SIGR] = p.tau_f, p.tau_f_reversal, p.sigma_f, p.sigma_f_reversal
        cst[K.C_MASS], cst[K.C_NSIG], cst[K.C_THR] = v.mass_kg, p.n_sigma, p.fail_threshold
        cst[K.C_MINF], cst[K.C_LMAX] = p.detect_min_thrust_n, p.L_max
        cst[K.C_STOP], cst[K.C_TAUS], cst[K.C_SIGS] = p.stop_thrust_n, p.tau_f_stop, p.sigma_f_stop
        cst[K.C_TAUFD] = p.tau_f_down
        self._cst = cst
        self._cst_frozen = cst.copy()
        self._cst_frozen[K.C_SIGF] = p.isolate_sigma_f
        if p.isolate_tau_f > 0:
            self._cst_frozen[K.C_TAUF] = p.isolate_tau_f
        if p.isolate_tau_f_down > 0:
            self._cst_frozen[K.C_TAUFD] = p.isolate_tau_f_down
        self._f_lo = prop.f_min_neg if prop.bidirectional else prop.f_min_pos
        self._f_hi = prop.f_max_pos
        self.n_rejected = 0
        self.n_gated = 0
        self.n_held = 0                    # steps on which a declaration was held (hold=True)
        self.n_resets = 0
        self._y = np.zeros(4)
        nbuf = int(math.ceil(p.isolate_max_window_s / 0.0025)) + 8   # 400 Hz nominal
        self._ring_x = np.zeros((nbuf, K.NX))
        self._ring_P = np.zeros((nbuf, K.NX, K.NX))
        self._ring_sign = np.zeros((nbuf, N_MOTORS))
        self._ring_rev = np.zeros((nbuf, N_MOTORS))
        self._ring_in = np.zeros((nbuf, 2 + N_MOTORS + 3))   # dt, acc_z, f_ref, gyro
        self._par_frozen = par.copy()          # the replay models: no health noise, tighter dynamics
        self._par_frozen[K.K_SH] = 0.0
        self._par_frozen[K.K_SW] = p.isolate_sigma_w
        self._par_frozen[K.K_SWZ] = p.sigma_w_yaw        # yaw: not trusted (rotor reaction torques), not scored
        self._iso_w = np.array([1.0, 1.0, p.isolate_yaw_weight, 1.0])
        self.last_isolation: dict | None = None
        self._save_x = np.zeros((nbuf, K.NX))
        self._save_P = np.zeros((nbuf, K.NX, K.NX))
        self._nosave_x = np.zeros((0, K.NX))
        self._nosave_P = np.zeros((0, K.NX, K.NX))
        self.reset()
        # JIT warm-up / cache load here, not in the first 400 Hz tick nor in the first isolation (on a
        # cold cache the replay kernel compiles for seconds: it must not do so while a motor is failing)
        f_hover = np.full(N_MOTORS, v.hover_thrust_n / N_MOTORS)
        self.step(0.0025, f_hover, np.zeros(3), 9.81, learn_scale=False)
        if p.isolate:
            for _ in range(int(p.isolate_min_history_s / 0.0025) + 2):
                self.step(0.0025, f_hover, np.zeros(3), 9.81, learn_scale=False)
            self._isolate(0)
            self.last_isolation = None
        self.n_rejected = 0
        self.reset()

    # ------------------------------------------------------------------ state handling
    def reset(self, w_B=None) -> None:
        """Back to the prior (failures are forgotten too)."""
        p = self.params
        self.x = np.zeros(K.NX)
        if w_B is not None:
            self.x[:3] = np.asarray(w_B, dtype=float)
        self.x[K.IH:K.IH + N_MOTORS] = p.h_bar
        sh0 = p.sigma_h * math.sqrt(p.tau_h / 2.0)  # stationary std of eq 4.11c
        sd0 = np.array([p.sigma_d_xy, p.sigma_d_xy, p.sigma_d_z]) * math.sqrt(p.tau_d / 2.0)
        self.P = np.diag(np.r_[np.full(3, p.sigma_w0 ** 2), np.full(6, p.sigma_f0 ** 2), np.full(6, sh0 ** 2),
                               sd0 ** 2])
        self._failed = np.zeros(N_MOTORS, dtype=np.bool_)
        hover = p.vehicle.hover_thrust_n
        self._s_num, self._s_den, self.s = hover, hover, 1.0   # LPF(m a_z), LPF(sum f_ref) N; s from their ratio
        self.s_measured = 1.0                                  # the ratio itself (s is its part beyond the dead band)
        self._s_hold = 0.0                                     # s is held for this long (s)
        self._s_t = 0.0                                        # seconds of the first-look window so far
        self._s_sum = [0.0, 0.0]                               # its integrals of m a_z and sum f_ref, N s
        self._count = np.zeros(N_MOTORS, dtype=np.int64)
        self._last_sign = np.zeros(N_MOTORS)
        self._rev_timer = np.zeros(N_MOTORS)
        self._last: HealthEstimate | None = None
        self._fresh = True
        self._dcount = 0         # consecutive steps with the health deficit above isolate_deficit
        self._t = 0.0            # seconds of data since reset
        self._t_quiet = 0.0      # no isolation before this (cooldown after a rejected one)
        self.n_isolation_rejected = 0   # isolations the no-failure model won (false alarms avoided)
        self._n = 0              # steps pushed into the ring since reset

    @property
    def failed(self) -> np.ndarray:
        return self._failed.copy()

    def set_failed(self, i: int, failed: bool = True) -> None:
        """Declare motor i failed from outside (e.g. operator); pins it in the reduced model."""
        i = int(i)
        if not 0 <= i < N_MOTORS:
            raise IndexError(f"motor index {i} not in 0..{N_MOTORS - 1}")
        self._failed[i] = bool(failed)
        if failed:
            self.x[K.IF + i] = 0.0
        else:
            p = self.params
            self.x[K.IH + i] = p.h_bar
            self.P[K.IF + i, K.IF + i] = p.sigma_f0 ** 2
            self.P[K.IH + i, K.IH + i] = p.sigma_h ** 2 * p.tau_h / 2.0
            self._count[i] = 0

    # ------------------------------------------------------------------ the tick
    def _reject(self) -> HealthEstimate:
        self.n_rejected += 1
        if self._last is None:
            est = self._estimate([])
        else:
            est = self._last
        from dataclasses import replace
        return replace(est, rejected=True, newly_failed=[], n_rejected=self.n_rejected)

    def step(self, dt, f_ref, gyro_B, acc_z, hold: bool = False, learn_scale: bool = True) -> HealthEstimate:
        """One EKF step.

        dt: s since the last step; f_ref (6,): signed reference thrusts N (allocation output);
        gyro_B (3,): bias-corrected body rate rad/s; acc_z: body-z specific force m/s^2.
        hold: filter as usual but declare (and isolate) nothing on this step; the evidence stays and is
        decided on the first step without it (the node holds while its inputs are known to be late).
        learn_scale: the thrust scale s may learn on this step (in the air; the node holds it on the ground).
        """
        p = self.params
        try:
            dt = float(dt)
            acc = float(acc_z)
            fr = np.ascontiguousarray(f_ref, dtype=float)
            gy = np.ascontiguousarray(gyro_B, dtype=float)
            ok = (fr.shape == (N_MOTORS,) and gy.shape == (3,) and math.isfinite(dt) and math.isfinite(acc)
                  and p.dt_min_s <= dt <= p.dt_max_s and np.isfinite(fr).all() and np.isfinite(gy).all())
        except (TypeError, ValueError):
            ok = False
        if not ok:
            return self._reject()
        if p.thrust_scale and learn_scale and self._s_t < p.scale_first_look_s:
            return self._first_look(dt, fr, acc)
        if p.thrust_scale:
            acc = self._scale(dt, fr, acc, learn_scale)
        if self._fresh:                       # first step after reset: thrusts start at the reference
            self.x[K.IF:K.IH] = np.where(self._failed, 0.0, np.clip(fr, self._f_lo, self._f_hi))
            self.P[K.IF:K.IH, K.IF:K.IH] = np.diag(np.full(N_MOTORS, p.sigma_f * p.sigma_f * p.tau_f / 2.0))
            self._fresh = False
        L, L_lo, L_hi, sig = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
        if p.isolate:
            k = self._n % len(self._ring_x)
            self._ring_x[k] = self.x
            self._ring_P[k] = self.P
            self._ring_sign[k] = self._last_sign
            self._ring_rev[k] = self._rev_timer
            row = self._ring_in[k]
            row[0], row[1] = dt, acc
            row[2:8] = fr
            row[8:11] = gy
        ok, ng = K.full_step(self.x, self.P, dt, fr, gy, acc, self._par, self._Apos, self._Aneg, self._failed,
                             self._last_sign, self._rev_timer, self._count, self._cst, self._y, L, L_lo, L_hi, sig)
        if not ok:                            # numerically broken step: the kernel kept the old state
            self.n_resets += 1
            return self._reject()
        self.n_gated += ng
        new = []
        iso = None
        if p.isolate:
            self._n += 1
        room = p.max_failures - int(self._failed.sum())
        self._t += dt
        if p.isolate and self._t < max(p.isolate_min_history_s, self._t_quiet):
            room = 0                         # too little history, or cooling down after a rejection
        if hold:                             # the caller knows its inputs are late (see FaultNode): filter, decide later
            room = 0
            self.n_held += 1
        if p.isolate:
            active = ~self._failed & (np.abs(fr) >= p.detect_min_thrust_n)
            deficit = float(np.sum(np.maximum(1.0 - L[active], 0.0)))
            self._dcount = self._dcount + 1 if deficit >= p.isolate_deficit else 0
        if room > 0 and (self._count.max() >= p.confirm_steps or (p.isolate and self._dcount >= p.confirm_steps)):
            new = [int(i) for i in np.flatnonzero(self._count >= p.confirm_steps)]
            if len(new) > room:              # keep the most certain ones
                new = sorted(new, key=lambda i: L_hi[i])[:max(room, 0)]
            if p.isolate and len(new) <= 1:
                suggested = new[0] if new else int(np.argmin(np.where(self._failed, np.inf, L)))
                iso = self._isolate(suggested, bool(new))
                new = [] if iso["motor"] < 0 else [iso["motor"]]
                if iso["motor"] == -2:      # undecided: keep the filter as it is, look again shortly
                    self._t_quiet = self._t + p.isolate_retry_s
                    iso.pop("_state")
                    iso = None
            for i in new:
                self.set_failed(i)
            if iso is not None:
                self._adopt(iso.pop("_state"))
                self._count[:] = 0
                self._dcount = 0
                if not new:
                    self.n_isolation_rejected += 1
                    self._t_quiet = self._t + p.isolate_cooldown_s
                h = self.x[K.IH:K.IH + N_MOTORS]
                s2 = np.sqrt(np.maximum(np.diag(self.P)[K.IH:K.IH + N_MOTORS], 0.0))
                L, L_lo, L_hi, sig = (logistic(h, p.L_max), logistic(h - p.n_sigma * s2, p.L_max),
                                      logistic(h + p.n_sigma * s2, p.L_max), s2)
        est = HealthEstimate(L, L_lo, L_hi, self._failed.copy(), new, self.x[K.IH:K.IH + N_MOTORS].copy(), sig,
                             self.x[K.IF:K.IH].copy(), self.x[:3].copy(), self._y.copy(), False,
                             self.n_rejected, self.n_gated, iso, self.s)
        self._last = est
        return est

    def _applied(self, ratio: float) -> float:
        """The scale the filter applies for a measured ratio: only its part beyond scale_deadband, clamped."""
        p = self.params
        self.s_measured = ratio
        e = ratio - 1.0
        e = math.copysign(max(abs(e) - p.scale_deadband, 0.0), e)
        return min(max(1.0 + e, p.scale_min), p.scale_max)

    def _first_look(self, dt: float, fr: np.ndarray, acc: float) -> HealthEstimate:
        """Measure s over the first scale_first_look_s of learning; the filter does not step meanwhile."""
        p = self.params
        self._s_t += dt
        self._s_sum[0] += p.vehicle.mass_kg * acc * dt
        self._s_sum[1] += float(np.sum(np.clip(fr, self._f_lo, self._f_hi))) * dt
        if self._s_t >= p.scale_first_look_s and self._s_sum[1] > 0.3 * p.vehicle.hover_thrust_n * self._s_t:
            self.s = self._applied(self._s_sum[0] / self._s_sum[1])
            self._s_num, self._s_den = self._s_sum[0] / self._s_t, self._s_sum[1] / self._s_t
        from dataclasses import replace
        return replace(self.current(), thrust_scale=self.s)

    def _scale(self, dt: float, fr: np.ndarray, acc: float, learn: bool) -> float:
        """Learn s (module doc) from this step's m a_z and sum f_ref if allowed; acc_z / s."""
        p = self.params
        last = self._last
        quiet = last is not None and not self._failed.any() and self._count.max() == 0 and self._dcount == 0
        if quiet and last is not None:
            L = last.L[np.abs(fr) >= p.detect_min_thrust_n]
            # a uniform deficit lowers all six alike; a failing motor drops alone, within tens of ms
            quiet = L.size == 0 or float(L.min()) >= p.scale_freeze_L
            # a failure's first sign is a jump of the innovations, before any L has moved: hold s a while
            if float(np.max(np.abs(last.nis))) > p.scale_freeze_nis:
                self._s_hold = p.scale_holdoff_s
        self._s_hold = max(0.0, self._s_hold - dt)
        quiet = quiet and self._s_hold <= 0.0
        total = float(np.sum(np.clip(fr, self._f_lo, self._f_hi)))
        if learn and quiet and total > 0.3 * p.vehicle.hover_thrust_n:
            a = min(1.0, dt / p.scale_tau_s)
            self._s_num += a * (p.vehicle.mass_kg * acc - self._s_num)
            self._s_den += a * (total - self._s_den)
            self.s = self._applied(self._s_num / self._s_den)
        return acc / self.s

    # ------------------------------------------------------------------ isolation
    def _isolate(self, suggested: int, suggested_by_ekf: bool = True) -> dict:
        """Which motor stopped, and when: a change-point (GLR-type) test over the buffered window.

        From the filter's snapshot at the start of the window (the last ``isolate_max_window_s``),
        with every healthy motor's h at h_bar and frozen, the no-failure model H0 and each "motor j
        stopped" model Hj are replayed to now with tighter process noise, keeping the per-step
        Huber scores s of the normalised innovations.  "Healthy until tau, motor j stopped from
        tau" scores S0[:tau] + Sj[tau:] (the replays forget their start within a few steps); the
        best (j, tau) is declared if it beats H0 alone by ``isolate_min_gain``, and that model's
        replayed state becomes the filter's."""
        p = self.params
        nbuf = len(self._ring_x)
        n_max = min(self._n, nbuf)
        idx = np.array([(self._n - n_max + q) % nbuf for q in range(n_max)], dtype=np.int64)
        dts = self._ring_in[idx, 0]
        keep = np.cumsum(dts[::-1])[::-1] <= p.isolate_max_window_s + 1e-9
        idx, dts = idx[keep], dts[keep]
        n = len(idx)
        k0 = int(idx[0])
        min_post = max(1, int(round(p.isolate_min_post_s / 0.0025)))
        scores, states, onsets = {}, {}, {}
        s_all = {}
        for j in [-1] + [j for j in range(N_MOTORS) if not self._failed[j]]:   # -1: no (further) failure
            x = self._ring_x[k0].copy()
            P = self._ring_P[k0].copy()
            last_sign = self._ring_sign[k0].copy()
            rev = self._ring_rev[k0].copy()
            failed = self._failed.copy()
            if j >= 0:
                failed[j] = True
                x[K.IF + j] = 0.0
            self._freeze_h(x, P, failed)
            sj = np.empty(n)
            sx, sP = (self._save_x, self._save_P) if j < 0 else (self._nosave_x, self._nosave_P)
            K.replay(x, P, last_sign, rev, failed, self._ring_in, idx, self._par_frozen, self._Apos, self._Aneg,
                     self._cst_frozen, p.gate_sigma, self._iso_w, sj, sx, sP)
            s_all[j] = sj
            states[j] = (x, P, last_sign, rev)
        s0 = s_all[-1]
        h0_signs = [(self._ring_sign[k].copy(), self._ring_rev[k].copy()) for k in idx]
        prefix0 = np.concatenate([[0.0], np.cumsum(s0)])          # prefix0[t] = sum s0[:t]
        scores[-1] = float(prefix0[-1])
        onsets[-1] = n
        for j, sj in s_all.items():
            if j < 0:
                continue
            suffix = np.concatenate([np.cumsum(sj[::-1])[::-1], [0.0]])   # suffix[t] = sum sj[t:]
            T = prefix0[:n - min_post + 1] + suffix[:n - min_post + 1]
            t = int(np.argmin(T)) if len(T) else 0
            scores[j], onsets[j] = float(T[t]) if len(T) else float(suffix[0]), t
        # refine the best few: replay "motor j stopped" from the H0 state just before its change point
        margin = max(1, int(round(0.005 / 0.0025)))
        for j in sorted((m for m in scores if m >= 0), key=lambda m: scores[m])[:p.isolate_refine]:
            t0 = max(onsets[j] - margin, 0)
            x = self._save_x[t0].copy()
            P = self._save_P[t0].copy()
            last_sign, rev = (a.copy() for a in h0_signs[t0])
            failed = self._failed.copy()
            failed[j] = True
            x[K.IF + j] = 0.0
            sj = np.empty(n - t0)
            K.replay(x, P, last_sign, rev, failed, self._ring_in, idx[t0:], self._par_frozen, self._Apos, self._Aneg,
                     self._cst_frozen, p.gate_sigma, self._iso_w, sj, self._nosave_x, self._nosave_P)
            refined = float(prefix0[t0] + np.sum(sj))
            if refined < scores[j]:
                scores[j], onsets[j], states[j] = refined, t0, (x, P, last_sign, rev)
        # the EKF's confusions are its choice's neighbours (together they make the same roll/pitch
        # moment) and the opposite motor; the test may move the choice there, never elsewhere
        near = {suggested, (suggested + 1) % N_MOTORS, (suggested - 1) % N_MOTORS, (suggested + 3) % N_MOTORS}
        motors = [m for m in scores if m >= 0 and m in near]
        j = min(motors, key=lambda m: scores[m])
        gain = scores[-1] - scores[j]
        ranked = sorted(scores[m] for m in motors)
        if gain < (p.isolate_min_gain if not suggested_by_ekf else p.isolate_min_gain_ekf):
            j = -1                        # a stopped motor explains the data no better than none
        elif suggested_by_ekf and j != suggested and scores[suggested] - scores[j] < p.isolate_min_margin:
            j = suggested                 # the EKF's own choice stands unless clearly beaten
        elif not suggested_by_ekf and len(ranked) > 1 and ranked[1] - ranked[0] < p.isolate_min_margin:
            j = -2                        # a motor is missing, but which one is not clear yet: wait
        iso = {"motor": int(j), "suggested": int(suggested), "window_s": float(np.sum(dts)),
               "onset_ago_s": float(np.sum(dts[onsets[j]:])) if j >= 0 else 0.0,
               "scores": {int(k) + 1: round(v, 1) for k, v in scores.items()},   # key 0: no failure
               "gain": float(gain), "margin": float(ranked[1] - ranked[0]) if len(ranked) > 1 else math.inf,
               "_state": states.get(j)}
        self.last_isolation = {k: v for k, v in iso.items() if k != "_state"}
        return iso

    def _freeze_h(self, x, P, failed) -> None:
        """Healthy motors at h_bar with no health uncertainty (and no health noise: _par_frozen)."""
        x[K.IH:K.IH + N_MOTORS][~failed] = self.params.h_bar
        P[K.IH:K.IH + N_MOTORS, :] = 0.0
        P[:, K.IH:K.IH + N_MOTORS] = 0.0

    def _adopt(self, state) -> None:
        """Take the winning hypothesis' replayed state; healthy motors get their prior h variance back."""
        p = self.params
        x, P, last_sign, rev = state
        sh0 = p.sigma_h * math.sqrt(p.tau_h / 2.0)
        self.x[:] = x
        self.P[:, :] = P
        for i in range(N_MOTORS):
            if not self._failed[i]:
                self.P[K.IH + i, K.IH + i] = sh0 ** 2
        self._last_sign[:] = last_sign
        self._rev_timer[:] = rev

    def current(self) -> HealthEstimate:
        """The estimate as it stands, without a step (what a caller publishes while it holds the filter)."""
        if self._last is None:
            return self._estimate([])
        from dataclasses import replace
        return replace(self._last, newly_failed=[], isolation=None, rejected=False)

    def _estimate(self, new, h=None, sig=None) -> HealthEstimate:
        p = self.params
        if h is None:
            h = self.x[K.IH:K.IH + N_MOTORS]
            sig = np.sqrt(np.maximum(np.diag(self.P)[K.IH:K.IH + N_MOTORS], 0.0))
        h = h.copy()
        return HealthEstimate(
            L=logistic(h, p.L_max), L_lo=logistic(h - p.n_sigma * sig, p.L_max),
            L_hi=logistic(h + p.n_sigma * sig, p.L_max), failed=self._failed.copy(), newly_failed=list(new),
            h=h, sigma_h=sig.copy(), f=self.x[K.IF:K.IH].copy(), w_B=self.x[:3].copy(), nis=self._y.copy(),
            rejected=False, n_rejected=self.n_rejected, n_gated=self.n_gated, thrust_scale=self.s)
