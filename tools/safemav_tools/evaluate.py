"""Scenario metrics, plots and the summary table, computed from the supervisor's series.

Series (numpy arrays, one row per message, column 0 = stamp in s):
  gt      t, r_WB(3), q_WB(4), v_WB(3)        ground truth (evaluation only)
  ref     t, r(3), q(4)                        first point of /reference
  health  t, L(6), L_lo(6), L_hi(6), failed(6)
  nmpc    t, solve_ms, fallback, deadline_missed, iterations, misses_total, fallbacks_total
  alloc   (same columns as nmpc)
  motors  t, thrust(6), reversed(6), failed(6)
  pred    t_published, t_predicted, r(3), yaw      the NMPC's predicted paths, one row per pose
  mission [(t, state, reason)], events [(t, node, level, message)]
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from safemav.common import quat


def _interp_rows(t_query, t, values):
    if len(t) == 0:
        return np.full((len(t_query), values.shape[1] if values.ndim > 1 else 1), np.nan)
    idx = np.searchsorted(t, t_query, side="right") - 1
    idx = np.clip(idx, 0, len(t) - 1)
    return values[idx]


def tracking(series, t0: float = -np.inf, t1: float = np.inf) -> dict:
    gt, ref = series["gt"], series["ref"]
    if len(gt) < 2 or len(ref) < 1:
        return {}
    m = (gt[:, 0] >= t0) & (gt[:, 0] <= t1) & (gt[:, 0] >= ref[0, 0])
    if m.sum() < 2:
        return {}
    r = gt[m, 1:4]
    rr = _interp_rows(gt[m, 0], ref[:, 0], ref[:, 1:4])
    e = r - rr
    n = np.linalg.norm(e, axis=1)
    yaw_err = np.array([abs(quat.wrap_pi(quat.yaw(a) - quat.yaw(b))) for a, b in
                        zip(gt[m, 4:8], _interp_rows(gt[m, 0], ref[:, 0], ref[:, 4:8]))])
    return {"position_rmse_m": float(np.sqrt(np.mean(n ** 2))), "position_max_err_m": float(n.max()),
            "rmse_xyz_m": [float(x) for x in np.sqrt(np.mean(e ** 2, axis=0))],
            "yaw_rmse_deg": float(np.degrees(np.sqrt(np.mean(yaw_err ** 2))))}


def solver(series, key: str) -> dict:
    s = series.get(key)
    if s is None or len(s) == 0:
        return {}
    ms = s[:, 1]
    return {f"{key}_solve_median_ms": float(np.median(ms)), f"{key}_solve_p99_ms": float(np.percentile(ms, 99)),
            f"{key}_solve_max_ms": float(ms.max()), f"{key}_ticks": int(len(s)),
            f"{key}_deadline_misses": int(s[:, 3].sum()), f"{key}_fallbacks": int(s[:, 2].sum())}


def fault(series, sc: dict) -> dict:
    f = sc.get("fault")
    if not f:
        return {}
    motor = int(f["motor"]) - 1
    t_f = float(f["at_s"])
    h, gt, ref = series["health"], series["gt"], series["ref"]
    out = {"failed_motor": motor + 1, "failure_time_s": t_f}
    if len(h):
        failed = h[:, 19:25] > 0.5
        hit = np.nonzero(failed[:, motor] & (h[:, 0] >= t_f))[0]
        out["detection_delay_s"] = float(h[hit[0], 0] - t_f) if len(hit) else None
        others = [i for i in range(6) if i != motor]
        fp_before = failed[h[:, 0] < t_f].any(axis=0)
        out["false_positives"] = int(fp_before.sum() + failed[:, others].any(axis=0).sum() - fp_before[others].sum())
    if len(gt) and len(ref):
        before = gt[(gt[:, 0] < t_f) & (gt[:, 0] > t_f - 1.0)]
        after = gt[(gt[:, 0] >= t_f) & (gt[:, 0] <= t_f + 3.0)]
        if len(before) and len(after):
            out["altitude_loss_m"] = float(max(0.0, before[:, 3].mean() - after[:, 3].min()))
        # recovered: back within 0.2 m of the reference and yaw within 15 deg, and stays there ≥ 1 s, before
        # the reference descends for the landing (a vehicle that fell and lay on the ground would otherwise
        # "recover" when the landing reference came down to it) and without touching the ground
        post = gt[gt[:, 0] >= t_f]
        rr = _interp_rows(post[:, 0], ref[:, 0], ref[:, 1:8])
        z_f = float(_interp_rows(np.array([t_f]), ref[:, 0], ref[:, 3:4])[0, 0])
        low = np.nonzero(rr[:, 2] < 0.8 * z_f)[0]
        if len(low):
            post, rr = post[:low[0]], rr[:low[0]]
        out["ground_contact_after_failure"] = bool(len(post) and post[:, 3].min() < 0.15 and z_f > 0.5)
        ok = (np.linalg.norm(post[:, 1:4] - rr[:, :3], axis=1) < 0.2) & \
             (np.array([abs(quat.wrap_pi(quat.yaw(a) - quat.yaw(b))) for a, b in zip(post[:, 4:8], rr[:, 3:7])]) < math.radians(15))
        rec_t = None
        win = 100  # 1 s at 100 Hz
        for i in range(0, max(0, len(ok) - win)):
            if ok[i:i + win].all():
                rec_t = float(post[i, 0] - t_f)
                break
        out["recovered"] = rec_t is not None and not out["ground_contact_after_failure"]
        if not out["recovered"]:
            rec_t = None
        out["recovery_time_s"] = rec_t
        tr = tracking(series, t0=t_f + (rec_t or 3.0))
        if tr:
            out["post_failure_position_rmse_m"] = tr["position_rmse_m"]
    return out


def graph_fault(series, sc: dict) -> dict:
    """A process of the graph killed in flight (``kill: {process, at_s}``, issue 19 item 5): what the
    flight controller did without it and what the recording kept. From the simulator's side only (ground
    truth and the flight controller's events on /diagnostics): the killed process may be the one that
    reported everything else.

    - ``failsafe_delay_s``: the kill to the flight controller landing: the MAVLink node's AUTO.LAND request
      when its controllers went silent (``mavlink.land_on_stale``), or PX4's own offboard-loss failsafe
      (COM_OF_LOSS_T after the last setpoint) when the link itself died;
    - ``disarmed_after_kill``, ``landed``: the failsafe landing ended on the ground, disarmed;
    - ``drift_m`` / ``climb_m``: how far the vehicle moved sideways / upwards from where it was at the kill
      (a vehicle flying on on stale commands drifts or climbs away);
    - ``recording_gap_s``: the kill to the newest /odometry sample in the recording (what a killed recorder
      loses: its unfinished chunk)."""
    k = sc.get("kill")
    if not k:
        return {}
    t_k = float(k["at_s"])
    out: dict = {"killed_process": str(k["process"]), "kill_time_s": t_k}
    ev = [(t, msg) for t, name, _, msg in series.get("events", []) if t >= t_k - 1e-6 and name.startswith("sim")]
    fs = next((t for t, msg in ev if msg.startswith("flight controller:") and "LAND" in msg), None)
    out["failsafe_delay_s"] = None if fs is None else float(fs - t_k)
    out["disarmed_after_kill"] = any("disarmed" in msg for _, msg in ev)
    gt = series["gt"]
    if len(gt):
        at = gt[np.searchsorted(gt[:, 0], t_k).clip(0, len(gt) - 1)]
        post = gt[gt[:, 0] >= t_k]
        out["altitude_at_kill_m"] = float(at[3])
        out["drift_m"] = float(np.max(np.linalg.norm(post[:, 1:3] - at[1:3], axis=1))) if len(post) else None
        out["climb_m"] = float(max(0.0, post[:, 3].max() - at[3])) if len(post) else None
        out.update(landed(series))
    od = series.get("odom", np.zeros((0, 1)))
    out["recording_gap_s"] = float(max(0.0, t_k - od[:, 0].max())) if len(od) and od.shape[1] > 1 else None
    return out


def landed(series) -> dict:
    gt = series["gt"]
    if not len(gt):
        return {}
    last = gt[-1]
    return {"final_altitude_m": float(last[3]), "final_speed_mps": float(np.linalg.norm(last[8:11])),
            "landed": bool(last[3] < 0.15 and np.linalg.norm(last[8:11]) < 0.2)}


def step(series, sc: dict) -> dict:
    st = sc.get("step")
    if not st:
        return {}
    goal = np.array(st["goal"][:3])
    goal_yaw = float(st["goal"][3])
    gt, ref = series["gt"], series["ref"]
    if "at_s" in st:
        t_s = float(st["at_s"])
    else:                                   # the first reference that names the goal
        hit = np.nonzero(np.linalg.norm(ref[:, 1:4] - goal, axis=1) < 1e-6)[0] if len(ref) else []
        if not len(hit):
            return {"settle_time_s": None}
        t_s = float(ref[hit[0], 0])
    m_out = {"step_time_s": t_s}
    post = gt[gt[:, 0] >= t_s]
    if len(post) < 10:
        return {}
    pe = np.linalg.norm(post[:, 1:4] - goal, axis=1)
    ye = np.array([abs(quat.wrap_pi(quat.yaw(q) - goal_yaw)) for q in post[:, 4:8]])
    inside = (pe < 0.10) & (ye < math.radians(10))
    settle = None
    for i in range(len(inside)):
        if inside[i:].all():
            settle = float(post[i, 0] - t_s)
            break
    v = post[:, 8:11]
    dt = np.diff(post[:, 0])
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.maximum(dt, 1e-6)
    start = gt[gt[:, 0] < t_s][-1, 1:4] if (gt[:, 0] < t_s).any() else post[0, 1:4]
    d = goal - start
    proj = (post[:, 1:4] - start) @ d / max(np.dot(d, d), 1e-9)
    m_out.update({"settle_time_s": settle, "max_accel_mps2": float(np.percentile(acc, 99.5)) if len(acc) else None,
                  "overshoot_m": float(max(0.0, (proj.max() - 1.0) * np.linalg.norm(d)))})
    return m_out


# ---------------------------------------------------------------- AABM: per-axis tracking (thesis 3.7.2)

def moving_window(ref, speed_min_mps: float = 1e-3) -> tuple[float, float] | None:
    """(t0, t1) of the last interval in which the reference moves (faster than ``speed_min_mps``):
    the print path after its transfer and settling hover."""
    # a reference published twice at one stamp (a timer catching up on a clock that jumped: the
    # EventsExecutor fires every missed period) says nothing about speed: keep the first of each stamp
    ref = ref[np.concatenate([[True], np.diff(ref[:, 0]) > 1e-6])] if len(ref) else ref
    if len(ref) < 3:
        return None
    dt = np.diff(ref[:, 0])
    sp = np.linalg.norm(np.diff(ref[:, 1:4], axis=0), axis=1) / dt
    moving = sp > speed_min_mps
    if not moving.any():
        return None
    i1 = int(np.nonzero(moving)[0][-1])
    i0 = i1
    while i0 > 0 and moving[i0 - 1]:
        i0 -= 1
    return float(ref[i0, 0]), float(ref[i1 + 1, 0])


def axis_errors(series, sc: dict) -> tuple[np.ndarray, tuple[float, float]] | None:
    """Per-axis errors truth - reference (n, 3) over the print window and the window. The reference
    (its first point, 20 Hz) is interpolated linearly to the truth stamps: holding it would add up
    to v / 20 Hz = 2.5 mm of error at 5 cm/s."""
    gt, ref = series["gt"], series["ref"]
    if len(gt) < 2 or len(ref) < 3:
        return None
    cfg = sc.get("aabm") or {}
    win = moving_window(ref, float(cfg.get("speed_min_mps", 1e-3)))
    if "t0_s" in cfg or "t1_s" in cfg:
        w0, w1 = win if win else (ref[0, 0], ref[-1, 0])
        win = (float(cfg.get("t0_s", w0)), float(cfg.get("t1_s", w1)))
    if win is None:
        return None
    m = (gt[:, 0] >= win[0]) & (gt[:, 0] <= win[1])
    if m.sum() < 2:
        return None
    rr = np.stack([np.interp(gt[m, 0], ref[:, 0], ref[:, 1 + i]) for i in range(3)], axis=1)
    return gt[m, 1:4] - rr, win


def aabm(series, sc: dict) -> dict:
    """Thesis 3.7.2 / Fig 3.20: per-axis max |error|, RMSE and percentiles over the print window."""
    got = axis_errors(series, sc)
    if got is None:
        return {"aabm_max_axis_err_m": None}
    e, (t0, t1) = got
    a = np.abs(e)
    return {"aabm_window_s": [t0, t1], "aabm_samples": int(len(e)),
            "aabm_max_abs_err_xyz_m": [float(x) for x in a.max(axis=0)],
            "aabm_rmse_xyz_m": [float(x) for x in np.sqrt(np.mean(e ** 2, axis=0))],
            "aabm_mean_err_xyz_m": [float(x) for x in e.mean(axis=0)],
            "aabm_p95_abs_err_xyz_m": [float(x) for x in np.percentile(a, 95, axis=0)],
            "aabm_max_axis_err_m": float(a.max()),
            "aabm_within_thesis_1p5cm": bool(a.max() <= 0.015),
            "aabm_within_goal_0p5cm": bool(a.max() <= 0.005)}


def plot_axis_box(series, sc: dict, out: Path) -> list[Path]:
    """Box plot of the per-axis errors over the print window (thesis Fig 3.20) and the path (Fig 3.19)."""
    got = axis_errors(series, sc)
    if got is None:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    e, (t0, t1) = got
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.boxplot([100 * e[:, i] for i in range(3)], whis=(0, 100))
    ax.set_xticks([1, 2, 3], ["x", "y", "z"])
    ax.axhline(1.5, color="r", lw=0.8, ls="--", label="thesis bound ±1.5 cm")
    ax.axhline(-1.5, color="r", lw=0.8, ls="--")
    ax.axhline(0.5, color="g", lw=0.8, ls=":", label="goal ±0.5 cm")
    ax.axhline(-0.5, color="g", lw=0.8, ls=":")
    ax.set_ylabel("position error [cm]")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{sc.get('_name', '')}: per-axis error, {t1 - t0:.0f} s (whiskers: min/max)", fontsize=9)
    fig.tight_layout()
    p1 = out / "axis_box.png"
    fig.savefig(p1, dpi=90)
    plt.close(fig)
    gt, ref = series["gt"], series["ref"]
    m = (gt[:, 0] >= t0) & (gt[:, 0] <= t1)
    mr = (ref[:, 0] >= t0) & (ref[:, 0] <= t1)
    fig = plt.figure(figsize=(6, 5))
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(ref[mr, 1], ref[mr, 2], ref[mr, 3], "--", lw=0.8, label="reference")
    ax3.plot(gt[m, 1], gt[m, 2], gt[m, 3], lw=0.6, label="truth")
    ax3.set_xlabel("x [m]"); ax3.set_ylabel("y [m]"); ax3.set_zlabel("z [m]")
    ax3.legend(fontsize=8)
    fig.tight_layout()
    p2 = out / "path_3d.png"
    fig.savefig(p2, dpi=90)
    plt.close(fig)
    return [p1, p2]


# ---------------------------------------------------------------- landing on a moving target (thesis 3.6)

LANDING_STATES = ["Idle", "Arming", "TakeOff", "Waypoint", "Follow", "LandP1", "LandP2", "Landed"]


def _world_v(rows_q, rows_v):
    """Velocities given in the child frame (nav_msgs/Odometry twist) rotated to W."""
    return np.array([quat.to_matrix(q) @ v for q, v in zip(rows_q, rows_v)]) if len(rows_q) else np.zeros((0, 3))


def landing_frames(series) -> dict | None:
    """MAV truth and the ground vehicle's true pose on the MAV's stamps (W), or None."""
    gt, tg = series.get("gt", np.zeros((0, 1))), series.get("target_gt", np.zeros((0, 1)))
    if len(gt) < 10 or len(tg) < 10 or tg.shape[1] < 11:
        return None
    t = gt[:, 0]
    j = np.clip(np.searchsorted(tg[:, 0], t), 0, len(tg) - 1)
    same = np.abs(tg[j, 0] - t) < 0.02
    t, gt, j = t[same], gt[same], j[same]
    r_B, v_B = gt[:, 1:4], _world_v(gt[:, 4:8], gt[:, 8:11])
    r_T, q_T = tg[j, 1:4], tg[j, 4:8]
    v_T = _world_v(q_T, tg[j, 8:11])
    yaw_T = np.array([quat.yaw(q) for q in q_T])
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (gt[:, 4] ** 2 + gt[:, 5] ** 2), -1, 1)))
    d = r_B[:, :2] - r_T[:, :2]
    c, s_ = np.cos(yaw_T), np.sin(yaw_T)
    d_T = np.stack([c * d[:, 0] + s_ * d[:, 1], -s_ * d[:, 0] + c * d[:, 1]], axis=1)
    return {"t": t, "r_B": r_B, "v_B": v_B, "r_T": r_T, "v_T": v_T, "yaw_T": yaw_T, "tilt_deg": tilt,
            "e_xy": np.linalg.norm(d, axis=1), "d_T": d_T, "dz": r_B[:, 2] - r_T[:, 2]}


def landing(series, sc: dict) -> dict:
    """Success, e_xy at touchdown (MAV CoM vs pattern centre), touchdown speed and tilt, time from the
    first detection (thesis 3.6.4, Table 3.1).  Touchdown: the first sample from which the MAV stays at
    its resting height above the deck to the end of the run; success: then at rest on the deck
    (relative speed < 0.1 m/s, inside the deck square) after a touchdown within the speed and tilt
    limits, and the mission reached Landed."""
    cfg = {"deck_size_m": 1.5, "max_touchdown_speed_mps": 3.0, "max_tilt_deg": 15.0, **(sc.get("landing") or {})}
    out: dict = {"landing_success": False, "landing_e_xy_m": None}
    states = [s for _, s, _ in series.get("mission", [])]
    out["landing_mission_reached_landed"] = "Landed" in states
    est = series.get("target_est", np.zeros((0, 1)))
    t_det = None
    if len(est) and est.shape[1] >= 8:
        v = np.nonzero(est[:, 7] > 0.5)[0]
        t_det = float(est[v[0], 0]) if len(v) else None
    out["landing_first_detection_s"] = t_det
    for t, st, _ in series.get("mission", []):
        if st == "Follow":
            out["landing_first_follow_s"] = float(t)
            break
    out["landing_target_losses"] = sum(1 for a, b in zip(states, states[1:]) if a in ("Follow", "LandP1") and b == "Waypoint")
    F = landing_frames(series)
    if F is None:
        out["landing_failure"] = "no ground truth of the MAV or the target"
        return out
    t, dz, half = F["t"], F["dz"], 0.5 * cfg["deck_size_m"]
    on_deck = (np.abs(F["d_T"]) <= half).all(axis=1)
    tail = t >= t[-1] - 0.5
    dz_rest = float(np.median(dz[tail]))
    v_rel = np.linalg.norm(F["v_B"] - F["v_T"], axis=1)
    at_rest_end = bool(on_deck[tail].all() and (v_rel[tail] < 0.1).all() and 0.0 < dz_rest < 1.0)
    out["landing_at_rest_on_deck"] = at_rest_end
    out["landing_final_height_above_ground_m"] = float(F["r_B"][-1, 2])
    if not at_rest_end:
        out["landing_failure"] = ("on the ground beside the vehicle" if F["r_B"][-1, 2] < 0.6 else
                                  "not at rest on the deck at the end")
        if len(est) and est.shape[1] >= 8 and est[:, 7].any():
            out.update(_estimate_errors(series))
        return out
    resting = np.abs(dz - dz_rest) < 0.02
    i = len(t) - 1
    while i > 0 and resting[i - 1]:
        i -= 1
    k = max(0, i - 1)               # the last sample before contact
    t_td = float(t[i])
    out.update({"landing_touchdown_s": t_td, "landing_e_xy_m": float(F["e_xy"][i]),
                "landing_touchdown_offset_T_m": [float(x) for x in F["d_T"][i]],
                "landing_touchdown_speed_mps": float(v_rel[k]),
                "landing_touchdown_vz_rel_mps": float(F["v_B"][k, 2] - F["v_T"][k, 2]),
                "landing_touchdown_vxy_rel_mps": float(np.linalg.norm(F["v_B"][k, :2] - F["v_T"][k, :2])),
                "landing_touchdown_tilt_deg": float(F["tilt_deg"][k]),
                "landing_target_speed_mps": float(np.linalg.norm(F["v_T"][i, :2])),
                "landing_time_from_first_detection_s": (t_td - t_det) if t_det is not None else None})
    out.update(_estimate_errors(series))
    # disarmed on the deck: the flight controller reports disarmed after having been armed
    fcu = series.get("fcu", [])
    armed_t = [r[0] for r in fcu if r[2]]
    dis = [r[0] for r in fcu if not r[2] and armed_t and r[0] > armed_t[0]]
    out["landing_disarmed_s"] = float(dis[0]) if dis else None
    ok = (out["landing_mission_reached_landed"] and out["landing_touchdown_speed_mps"] <= cfg["max_touchdown_speed_mps"]
          and out["landing_touchdown_tilt_deg"] <= cfg["max_tilt_deg"] and dis != [])
    out["landing_success"] = bool(ok)
    if not ok:
        out["landing_failure"] = ("touchdown outside the speed/tilt limits, the mission did not reach Landed or"
                                  " the flight controller did not disarm")
    out["landing_within_thesis_45p8cm"] = bool(ok and out["landing_e_xy_m"] <= 0.458)
    out["landing_within_goal_15cm"] = bool(ok and out["landing_e_xy_m"] <= 0.15)
    return out


def _estimate_errors(series) -> dict:
    """Tracker estimate (valid frames) vs the true pattern centre at the image stamp."""
    est, tg = series["target_est"], series.get("target_gt", np.zeros((0, 1)))
    v = est[est[:, 7] > 0.5]
    if not len(v) or len(tg) < 2:
        return {}
    rt = np.stack([np.interp(v[:, 0], tg[:, 0], tg[:, 1 + a]) for a in range(3)], axis=1)
    e = np.linalg.norm(v[:, 1:4] - rt, axis=1)
    return {"target_est_err_median_m": float(np.median(e)), "target_est_err_p95_m": float(np.percentile(e, 95)),
            "target_est_frames_valid": int(len(v)), "target_est_frames": int(len(est))}


def plot_landing(series, sc: dict, out: Path) -> list[Path]:
    """Fig 3.11-3.14 style: trajectories of MAV and target (top view and 3D), distance / height above
    the deck / speeds / state machine state over time, the tracker's estimate error."""
    F = landing_frames(series)
    if F is None:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m = landing(series, sc)
    t0 = m.get("landing_first_detection_s") or F["t"][0]
    w = F["t"] >= t0 - 3.0
    paths = []
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(F["r_T"][w, 0], F["r_T"][w, 1], label="target (truth)")
    ax.plot(F["r_B"][w, 0], F["r_B"][w, 1], "--", label="MAV (truth)")
    est = series.get("target_est", np.zeros((0, 1)))
    if len(est) and est.shape[1] >= 8:
        ev = est[(est[:, 7] > 0.5) & (est[:, 0] >= t0 - 3.0)]
        ax.plot(ev[:, 1], ev[:, 2], ".", ms=2, label="target estimate")
    if m.get("landing_touchdown_s") is not None:
        i = int(np.searchsorted(F["t"], m["landing_touchdown_s"]))
        ax.plot(*F["r_B"][i, :2], "kx", ms=10, label=f"touchdown, e_xy {100 * m['landing_e_xy_m']:.1f} cm")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    ax.set_title(f"{sc.get('_name', '')}: MAV and target from 3 s before the first detection", fontsize=9)
    fig.tight_layout()
    p = out / "landing_xy.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    fig = plt.figure(figsize=(7, 6))
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(F["r_T"][w, 0], F["r_T"][w, 1], F["r_T"][w, 2], label="target")
    ax3.plot(F["r_B"][w, 0], F["r_B"][w, 1], F["r_B"][w, 2], "--", label="MAV")
    ax3.set_xlabel("x [m]"); ax3.set_ylabel("y [m]"); ax3.set_zlabel("z [m]")
    ax3.legend(fontsize=8)
    fig.tight_layout()
    p = out / "landing_3d.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    fig, axs = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    axs[0].plot(F["t"], F["e_xy"])
    axs[0].set_ylabel("horizontal dist. [m]")
    axs[0].set_yscale("log")
    axs[1].plot(F["t"], F["dz"])
    axs[1].set_ylabel("z_B - z_T [m]")
    axs[2].plot(F["t"], np.linalg.norm(F["v_B"][:, :2], axis=1), label="MAV")
    axs[2].plot(F["t"], np.linalg.norm(F["v_T"][:, :2], axis=1), label="target")
    axs[2].set_ylabel("speed [m/s]")
    axs[2].legend(fontsize=8)
    if len(est) and est.shape[1] >= 9:
        axs[3].plot(est[:, 0], est[:, 8], ".", ms=2)
    axs[3].set_ylabel("tracked keypoints")
    ms = series.get("mission", [])
    if ms:
        ts = [x[0] for x in ms] + [F["t"][-1]]
        idx = [LANDING_STATES.index(x[1]) if x[1] in LANDING_STATES else -1 for x in ms]
        axs[4].step(ts, idx + [idx[-1]], where="post")
    axs[4].set_yticks(range(len(LANDING_STATES)), LANDING_STATES, fontsize=8)
    axs[4].set_ylabel("state (Fig 3.10)")
    axs[4].set_xlabel("t [s]")
    for a in axs:
        if m.get("landing_first_detection_s") is not None:
            a.axvline(m["landing_first_detection_s"], color="g", lw=0.7, ls=":")
        if m.get("landing_touchdown_s") is not None:
            a.axvline(m["landing_touchdown_s"], color="k", lw=0.7, ls="--")
    axs[0].set_xlim(max(F["t"][0], t0 - 5.0), F["t"][-1])
    fig.suptitle(f"{sc.get('_name', '')}: distance, height above the deck, speeds, tracker, state machine", fontsize=10)
    fig.tight_layout()
    p = out / "landing_time.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    return paths


def evaluate(kind: str, series: dict, sc: dict, wall_s: float) -> dict:
    gt = series["gt"]
    estimated = False
    if len(gt) == 0 and len(series.get("odom", ())) > 1 and series["odom"].shape[1] >= 8:
        # a real flight has no ground truth: evaluate on the estimate (said so in the metrics)
        od = series["odom"]
        gt = np.concatenate([od[:, :8], np.zeros((len(od), 3))], axis=1)
        series = dict(series, gt=gt)
        estimated = True
    sim_t = float(gt[-1, 0] - gt[0, 0]) if len(gt) > 1 else 0.0
    m = {"simulated_s": sim_t, "wall_s": float(wall_s), "real_time_factor": sim_t / wall_s if wall_s > 0 else 0.0}
    if estimated:
        m["evaluated_on"] = "state estimate (no ground truth)"
    settle = float(sc.get("evaluate_after_s", 0.0))
    t_takeoff = next((t for t, st, _ in series.get("mission", []) if st == "TakeOff"), None)
    m["took_off"] = bool(len(gt) and gt[:, 3].max() > 0.3)
    if t_takeoff is not None:
        settle = max(settle, t_takeoff)     # sitting on the ground before the start is not tracking
    if m["took_off"] or estimated:
        m.update(tracking(series, t0=settle))
    m.update(solver(series, "nmpc"))
    m.update(solver(series, "alloc"))
    m.update(solver(series, "mpc"))
    m.update(fault(series, sc))
    m.update(step(series, sc))
    if sc.get("end_state") == "Landed":
        m.update(landed(series))
    m.update(graph_fault(series, sc))
    if kind == "hover":
        tr = tracking(series, t0=settle)
        m["hover_rmse_m"] = tr.get("position_rmse_m")
    if kind == "aabm":
        m.update(aabm(series, sc))
    if kind == "writing":
        from . import eval_writing
        m.update(eval_writing.metrics(series, sc))
    if kind == "landing":
        for k in ("landed", "final_altitude_m", "final_speed_mps"):   # the ground-landing check does not apply
            m.pop(k, None)
        m.update(landing(series, sc))
    m["mission_states"] = [s for _, s, _ in series["mission"]]
    m["events"] = [f"{t:.2f}s {n}: {msg}" for t, n, lvl, msg in series["events"]][:50]
    m["passed"] = _passed(kind, m, sc)
    return m


def _passed(kind, m, sc) -> bool:
    """A scenario's ``require:``: ``key: true|false`` (the metric equals it), ``key: number`` (the
    metric is at most that), ``key: [a, b, ...]`` (a per-axis metric, each element at most its
    bound); a metric the run did not produce fails. The failed rules are listed in
    ``m["require_failed"]``."""
    req = sc.get("require", {}) or {}
    failed = []
    if not (m.get("took_off", True) or not sc.get("flies", True)):
        failed.append("took_off")
    for key, rule in req.items():
        v = m.get(key)
        if v is None:
            good = False
        elif isinstance(rule, bool):
            good = bool(v) == rule
        elif isinstance(rule, (int, float)):
            good = v is not None and not isinstance(v, (list, tuple)) and float(v) <= float(rule)
        elif isinstance(rule, (list, tuple)):
            vv = list(v) if isinstance(v, (list, tuple, np.ndarray)) else [v]
            good = len(vv) == len(rule) and all(float(a) <= float(b) for a, b in zip(vv, rule))
        else:
            raise ValueError(f"require.{key}: {rule!r} is not a bool, a number or a list of numbers")
        if not good:
            failed.append(f"{key} = {v!r} (required {rule!r})")
    m["require_failed"] = failed
    return not failed


# ---------------------------------------------------------------- plots and summary

def plot(series, sc, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    gt, ref = series["gt"], series["ref"]
    if len(gt):
        fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
        for i, lab in enumerate("xyz"):
            axs[i].plot(gt[:, 0], gt[:, 1 + i], label=f"{lab} (truth)")
            if len(ref):
                axs[i].step(ref[:, 0], ref[:, 1 + i], "--", where="post", label=f"{lab} ref")
            axs[i].set_ylabel(f"{lab} [m]")
            axs[i].legend(loc="upper right", fontsize=8)
        yaw = np.degrees([quat.yaw(q) for q in gt[:, 4:8]])
        axs[3].plot(gt[:, 0], yaw, label="yaw")
        if len(ref):
            axs[3].step(ref[:, 0], np.degrees([quat.yaw(q) for q in ref[:, 4:8]]), "--", where="post", label="yaw ref")
        axs[3].set_ylabel("yaw [deg]")
        axs[3].set_xlabel("t [s]")
        axs[3].legend(loc="upper right", fontsize=8)
        if sc.get("fault"):
            for a in axs:
                a.axvline(float(sc["fault"]["at_s"]), color="r", lw=0.8)
        fig.suptitle(f"{sc['_name']}: position and yaw vs reference")
        fig.tight_layout()
        p = out / "position.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    h = series["health"]
    if len(h):
        fig, axs = plt.subplots(6, 1, figsize=(9, 9), sharex=True)
        for i in range(6):
            axs[i].fill_between(h[:, 0], h[:, 7 + i], h[:, 13 + i], alpha=0.3)
            axs[i].plot(h[:, 0], h[:, 1 + i])
            axs[i].axhline(0.5, color="k", lw=0.5, ls=":")
            axs[i].set_ylim(-0.1, 1.2)
            axs[i].set_ylabel(f"L(h{i + 1})")
        axs[-1].set_xlabel("t [s]")
        fig.suptitle("motor health L(h) ± 3σ (Fig 4.15 style)")
        fig.tight_layout()
        p = out / "motor_health.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    mo = series["motors"]
    if len(mo):
        fig, ax = plt.subplots(figsize=(9, 4))
        for i in range(6):
            ax.plot(mo[:, 0], mo[:, 1 + i], label=f"f{i + 1}")
        ax.set_ylabel("thrust [N]")
        ax.set_xlabel("t [s]")
        ax.legend(ncol=6, fontsize=8)
        fig.tight_layout()
        p = out / "motor_commands.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    if "axis_box" in (sc.get("plots") or []):
        paths += plot_axis_box(series, sc, out)
    if sc.get("evaluate") == "writing":
        from . import eval_writing
        paths += eval_writing.plots(series, sc, out)
    if "landing" in (sc.get("plots") or []):
        paths += plot_landing(series, sc, out)
    if "predictions" in (sc.get("plots") or []):
        paths += plot_predictions(series, sc, out)
    return paths


def prediction_paths(pred: np.ndarray, t0: float, t1: float, every_s: float) -> list[np.ndarray]:
    """The predicted paths published in [t0, t1], at most one per ``every_s``: a list of
    (n, 5) arrays (t_predicted, r(3), yaw), each in the order the NMPC sent it."""
    if len(pred) == 0:
        return []
    out, last = [], -np.inf
    stamps, first = np.unique(pred[:, 0], return_index=True)
    bounds = list(first[1:]) + [len(pred)]
    for ts, i0, i1 in zip(stamps, first, bounds):
        if ts < t0 or ts > t1 or ts - last < every_s - 1e-9:
            continue
        out.append(pred[i0:i1, 1:6])
        last = ts
    return out


def plot_predictions(series, sc: dict, out: Path, before_s: float = 1.0, after_s: float = 4.0,
                     every_s: float = 0.2) -> list[Path]:
    """Position and yaw with the NMPC's predicted trajectories around the step (thesis Fig 4.12-4.13):
    truth, reference and, every ``every_s``, the horizon the NMPC planned at that instant."""
    gt, ref, pred = series["gt"], series["ref"], series.get("pred", np.zeros((0, 1)))
    if len(gt) < 2 or len(pred) == 0:
        return []
    m = step(series, sc) if sc.get("step") else {}
    t_s = m.get("step_time_s")
    t0, t1 = (t_s - before_s, t_s + after_s) if t_s is not None else (gt[0, 0], gt[-1, 0])
    paths = prediction_paths(pred, t0, t1, every_s)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    g = gt[(gt[:, 0] >= t0) & (gt[:, 0] <= t1 + 1.0)]
    r = ref[(ref[:, 0] >= t0) & (ref[:, 0] <= t1 + 1.0)] if len(ref) else ref
    cmap = plt.get_cmap("viridis")
    yaw_gt = np.unwrap([quat.yaw(q) for q in g[:, 4:8]])

    def near_truth(t, yaw):     # the branch of each yaw closest to the truth's (both may go either way round)
        y_gt = np.interp(t, g[:, 0], yaw_gt)
        return yaw + 2 * np.pi * np.round((y_gt - yaw) / (2 * np.pi))
    for i, lab in enumerate(["x [m]", "y [m]", "z [m]", "yaw [deg]"]):
        a = axs[i]
        for k, pth in enumerate(paths):
            if i == 3:
                yp = np.unwrap(pth[:, 4])
                v = np.degrees(yp + (near_truth(pth[:1, 0], yp[:1]) - yp[0]))
            else:
                v = pth[:, 1 + i]
            a.plot(pth[:, 0], v, lw=0.7, alpha=0.8, color=cmap(k / max(1, len(paths) - 1)),
                   label="NMPC predictions" if k == 0 else None)
        a.plot(g[:, 0], np.degrees(yaw_gt) if i == 3 else g[:, 1 + i], "k", lw=1.6, label="truth")
        if len(r):
            rv = (np.degrees(near_truth(r[:, 0], np.array([quat.yaw(q) for q in r[:, 4:8]]))) if i == 3
                  else r[:, 1 + i])
            a.step(r[:, 0], rv, "r--", where="post", lw=1.0, label="reference")
        if t_s is not None:
            a.axvline(t_s, color="grey", lw=0.6, ls=":")
        a.set_ylabel(lab)
    axs[0].legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("t [s]")
    axs[-1].set_xlim(t0, t1 + 1.0)
    fig.suptitle(f"{sc.get('_name', '')}: position, yaw and the NMPC's predictions every {every_s:g} s "
                 f"({len(paths)} horizons; Fig 4.12-4.13 style)", fontsize=10)
    fig.tight_layout()
    p = out / "predictions.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return [p]


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


SUMMARY_KEYS = ["simulated_s", "real_time_factor", "startup_s", "took_off", "hover_rmse_m", "position_rmse_m",
                "position_max_err_m",
                "settle_time_s", "max_accel_mps2", "overshoot_m", "detection_delay_s", "altitude_loss_m",
                "recovered", "recovery_time_s", "false_positives", "post_failure_position_rmse_m", "landed",
                "nmpc_solve_median_ms", "nmpc_solve_p99_ms", "nmpc_deadline_misses", "nmpc_fallbacks",
                "alloc_solve_median_ms", "alloc_solve_p99_ms", "aabm_max_abs_err_xyz_m", "aabm_rmse_xyz_m",
                "aabm_max_axis_err_m", "mpc_solve_median_ms", "mpc_solve_p99_ms", "mpc_fallbacks",
                "landing_success", "landing_e_xy_m", "landing_touchdown_speed_mps", "landing_touchdown_tilt_deg",
                "landing_target_speed_mps", "landing_time_from_first_detection_s", "landing_target_losses",
                "target_est_err_median_m", "landing_failure"]


SUMMARY_KEYS += ["writing_text", "contact_s", "ee_max_abs_mm", "ee_p95_abs_mm", "mav_max_abs_mm", "force_max_abs_err_n",
                 "force_rmse_n", "contact_lost_fraction", "visual_mean_mm", "visual_p95_mm", "visual_coverage"]


def print_summary(doc: dict, plots, mcap, out: Path) -> None:
    m = doc["metrics"]
    rows = [(k, _fmt(m[k])) for k in SUMMARY_KEYS if k in m]
    w = max([len(k) for k, _ in rows] + [10])
    print(f"\n{doc['scenario']} (seed {doc['seed']}): {'completed' if doc['completed'] else 'NOT completed'}"
          f"{'' if m.get('passed', True) else ' — requirements NOT met'}")
    print(f"  {'metric':<{w}}  value")
    print(f"  {'-' * w}  {'-' * 12}")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    if m.get("failure"):
        print(f"  failure: {m['failure']}")
    if doc.get("bridge"):
        b = doc["bridge"]
        print(f"  bridge:  Zenoh {b['endpoint']} (vehicle {b['vehicle_id']}): {b['connect']}")
    print(f"  metrics: {out / 'metrics.json'}")
    for p in plots:
        print(f"  plot:    {p}")
    if mcap:
        rec = Path(mcap).with_name(Path(mcap).stem + ".recovered.mcap")
        if rec.is_file():          # a killed recorder's file (kill scenarios): readers take the recovered copy
            print(f"  MCAP:    {mcap} (truncated where its recorder was killed; readable copy: {rec.name})")
        else:
            print(f"  MCAP:    {mcap}")
        print(f"           open it with: safemav report {mcap} --out {out / 'report'}   (or Foxglove Studio)")
