"""Evaluation of an aerial-writing run (thesis 5.9, Fig 5.5–5.11), from the supervisor's series.

Series used (column 0 = stamp, s):
  surface     t, r_WT(3), q_WT(4)                     contact frame T (latched, from the writing node)
  f_ref       t, f_c^r, contact flag, sequence state  writing node, one row per control tick
  ee_ref      t, r_WE^r(3)      mav_ref  t, r_WB^r(3) writing node (eq 5.12)
  ee_gt       t, r_WE(3)        true pen tip (simulator)
  contact_gt  t, F_W(3), f_c    true contact force (simulator)
  arm_force   t, f_meas         force sensor
  gt          t, r_WB(3), q_WB(4), v_WB(3)

Metrics (all during the contact segments, the reference's contact flag): end effector error per
axis of T (x along the text, y up the text, z out of the surface) — max |e|, p95 |e|, RMSE in mm;
MAV error per T axis; contact force error (true and measured force against f_c^r); contact lost
(reference in contact, pen off the surface).  Visual error: the pen trace (true tip while the
pen touches the wall) rasterised at ``raster_mm``, registered to the planned path by 2-D ICP
(rigid: rotation + translation, as a photo of the board is registered to the plan), then the
distance of every trace pixel to its nearest planned point — mean, p95, max in mm; ``coverage``:
the fraction of the planned path within 2 mm of the registered trace (strokes not written).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from safemav.common import quat

SUMMARY_KEYS = ["writing_text", "contact_s", "ee_max_abs_mm", "ee_p95_abs_mm", "mav_max_abs_mm",
                "force_max_abs_err_n", "force_rmse_n", "contact_lost_fraction", "visual_mean_mm", "visual_p95_mm",
                "visual_max_mm", "visual_coverage"]


def _at(t_query, t, values, tol: float = 0.006):
    """Nearest sample of (t, values) at t_query; NaN rows where none is within tol."""
    out = np.full((len(t_query), values.shape[1]), np.nan)
    if len(t) == 0:
        return out
    i = np.clip(np.searchsorted(t, t_query), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(t_query), dtype=int)
    if len(t) > 1:
        i = np.where(np.abs(t[i - 1] - t_query) < np.abs(t[i] - t_query), i - 1, i)
    ok = np.abs(t[i] - t_query) <= tol
    out[ok] = values[i[ok]]
    return out


# ------------------------------------------------------------------ visual error (raster + 2-D ICP)

def rasterise(points_xy: np.ndarray, segments_break: np.ndarray, px_m: float) -> np.ndarray:
    """Pixel centres (M, 2) touched by the polyline(s) through points (a new polyline starts
    wherever segments_break is True): a 1-pixel pen, lines drawn between consecutive samples."""
    if len(points_xy) == 0:
        return np.zeros((0, 2))
    cells = set()
    for k in range(len(points_xy)):
        a = points_xy[k]
        b = points_xy[k - 1] if k > 0 and not segments_break[k] else a
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / (0.5 * px_m))))
        for s in np.linspace(0.0, 1.0, n + 1):
            p = a + s * (b - a)
            cells.add((int(math.floor(p[0] / px_m)), int(math.floor(p[1] / px_m))))
    c = np.array(sorted(cells), dtype=float)
    return (c + 0.5) * px_m


def icp_2d(src: np.ndarray, dst: np.ndarray, iters: int = 50, tol: float = 1e-9):
    """Rigid 2-D ICP of src onto dst (point-to-point): (R (2,2), t (2,), src registered)."""
    from scipy.spatial import cKDTree
    tree = cKDTree(dst)
    R, t = np.eye(2), np.zeros(2)
    cur = src.copy()
    prev = np.inf
    for _ in range(iters):
        d, j = tree.query(cur)
        m = dst[j]
        mc, ms = m.mean(axis=0), cur.mean(axis=0)
        H = (cur - ms).T @ (m - mc)
        U, _, Vt = np.linalg.svd(H)
        D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        Ri = Vt.T @ D @ U.T
        ti = mc - Ri @ ms
        cur = cur @ Ri.T + ti
        R, t = Ri @ R, Ri @ t + ti
        err = float(np.mean(d ** 2))
        if abs(prev - err) < tol:
            break
        prev = err
    return R, t, cur


def visual_error(plan_xy: np.ndarray, plan_break: np.ndarray, trace_xy: np.ndarray, trace_break: np.ndarray,
                 px_m: float = 0.001) -> dict:
    from scipy.spatial import cKDTree
    if len(plan_xy) < 2 or len(trace_xy) < 2:
        return {}
    plan = rasterise(plan_xy, plan_break, px_m / 2)          # dense planned path (half-pixel)
    trace = rasterise(trace_xy, trace_break, px_m)
    R, t, reg = icp_2d(trace, plan)
    d, _ = cKDTree(plan).query(reg)
    cover, _ = cKDTree(reg).query(plan)
    d_raw, _ = cKDTree(plan).query(trace)
    return {"visual_mean_mm": float(1e3 * d.mean()), "visual_p95_mm": float(1e3 * np.percentile(d, 95)),
            "visual_max_mm": float(1e3 * d.max()), "visual_coverage": float(np.mean(cover <= 0.002)),
            "visual_unregistered_mean_mm": float(1e3 * d_raw.mean()),
            "icp_shift_mm": [float(1e3 * x) for x in t], "icp_rotation_deg": float(math.degrees(math.atan2(R[1, 0], R[0, 0]))),
            "trace_pixels": int(len(trace)), "_plan": plan, "_trace": trace, "_registered": reg}


# ------------------------------------------------------------------ metrics

def _frame(series):
    s = series.get("surface")
    if s is None or len(s) == 0:
        return None
    return quat.to_matrix_rows(s[-1, 4:8], normalise=True), s[-1, 1:4]


def _contact_window(series):
    fr = series.get("f_ref")
    if fr is None or len(fr) == 0:
        return None
    return fr[:, 0], fr[:, 1], fr[:, 2] > 0.5, fr[:, 3]


def analyse(series, sc: dict) -> dict:
    """Everything the metrics and the plots need (arrays kept; metrics() drops them)."""
    fr = _frame(series)
    cw = _contact_window(series)
    out: dict = {"writing_text": _text(sc, series)}
    if fr is None or cw is None:
        out["writing_error"] = "no writing data (surface / force reference missing)"
        return out
    C_WT, r_WT = fr
    t, f_ref, contact, state = cw
    ee_ref = _at(t, series["ee_ref"][:, 0], series["ee_ref"][:, 1:4]) if len(series.get("ee_ref", [])) else None
    ee_gt = _at(t, series["ee_gt"][:, 0], series["ee_gt"][:, 1:4]) if len(series.get("ee_gt", [])) else None
    mav_ref = _at(t, series["mav_ref"][:, 0], series["mav_ref"][:, 1:4]) if len(series.get("mav_ref", [])) else None
    gt = series.get("gt")
    mav = _at(t, gt[:, 0], gt[:, 1:4]) if gt is not None and len(gt) else None
    fc = series.get("contact_gt")
    f_true = _at(t, fc[:, 0], fc[:, 4:5])[:, 0] if fc is not None and len(fc) else np.full(len(t), np.nan)
    fm = series.get("arm_force")
    f_meas = _at(t, fm[:, 0], fm[:, 1:2])[:, 0] if fm is not None and len(fm) else np.full(len(t), np.nan)
    A = {"t": t, "contact": contact, "state": state, "f_ref": f_ref, "f_true": f_true, "f_meas": f_meas,
         "C_WT": C_WT, "r_WT": r_WT}
    if ee_ref is not None and ee_gt is not None:
        A["e_E_T"] = (ee_gt - ee_ref) @ C_WT
        A["r_TE"] = (ee_gt - r_WT) @ C_WT
        A["r_TE_ref"] = (ee_ref - r_WT) @ C_WT
    if mav_ref is not None and mav is not None:
        A["e_B_T"] = (mav - mav_ref) @ C_WT
    out["_A"] = A
    c = contact & np.isfinite(f_true)
    out["contact_s"] = float(c.sum() * np.median(np.diff(t))) if len(t) > 1 else 0.0
    out["contact_ticks"] = int(c.sum())
    if not c.any():
        out["writing_error"] = "the reference never asked for contact"
        return out
    for key, name, nd in (("e_E_T", "ee", 2), ("e_B_T", "mav", 1)):
        if key in A:
            e = A[key][c]
            e = e[np.all(np.isfinite(e), axis=1)]
            if len(e):
                out[f"{name}_max_abs_mm"] = (1e3 * np.abs(e).max(axis=0)).round(nd).tolist()
                out[f"{name}_p95_abs_mm"] = (1e3 * np.percentile(np.abs(e), 95, axis=0)).round(nd).tolist()
                out[f"{name}_rmse_mm"] = (1e3 * np.sqrt(np.mean(e ** 2, axis=0))).round(nd).tolist()
    ef = f_true[c] - f_ref[c]
    out["force_ref_mean_n"] = float(f_ref[c].mean())
    out["force_mean_n"] = float(f_true[c].mean())
    out["force_max_abs_err_n"] = float(np.abs(ef).max())
    out["force_rmse_n"] = float(np.sqrt(np.mean(ef ** 2)))
    if np.isfinite(f_meas[c]).any():
        em = f_meas[c] - f_ref[c]
        out["force_sensor_rmse_n"] = float(np.sqrt(np.nanmean(em ** 2)))
    out["contact_lost_fraction"] = float(np.mean(f_true[c] <= 0.0))
    # pen trace vs plan
    if "r_TE" in A:
        pen = np.isfinite(f_true) & (f_true > 0.0) & np.all(np.isfinite(A["r_TE"]), axis=1)
        plan = contact & np.all(np.isfinite(A["r_TE_ref"]), axis=1)
        tb = np.concatenate([[True], ~pen[:-1]])[pen]
        pb = np.concatenate([[True], ~plan[:-1]])[plan]
        ve = visual_error(A["r_TE_ref"][plan, :2], pb, A["r_TE"][pen, :2], tb, px_m=float(sc.get("raster_mm", 1.0)) * 1e-3)
        out.update(ve)
        # pen on the wall where the plan has it off (spurious marks)
        out["pen_down_outside_contact_s"] = float((pen & ~contact).sum() * np.median(np.diff(t)))
    return out


def _text(sc: dict, series=None) -> str:
    """The text written (from the writing node's start event)."""
    import re
    for ev in (series or {}).get("events", []):
        m = re.search(r"writing text=(['\"])(.*?)\1 height_m=", ev[3])
        if m:
            return m.group(2)
    return sc.get("writing_text", "")


def metrics(series, sc: dict) -> dict:
    return {k: v for k, v in analyse(series, sc).items() if not k.startswith("_")}


# ------------------------------------------------------------------ plots (Fig 5.5–5.11 style)

def plots(series, sc: dict, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    an = analyse(series, sc)
    A = an.get("_A")
    if A is None:
        return []
    paths = []
    if "_plan" in an:
        fig, ax = plt.subplots(figsize=(10, 4.5))
        ax.plot(1e2 * an["_plan"][:, 0], 1e2 * an["_plan"][:, 1], ",", color="0.6", label="planned path")
        ax.plot(1e2 * an["_trace"][:, 0], 1e2 * an["_trace"][:, 1], ".", ms=1.0, color="tab:red", alpha=0.5,
                label="pen trace (raw)")
        ax.plot(1e2 * an["_registered"][:, 0], 1e2 * an["_registered"][:, 1], ".", ms=1.0, color="tab:blue",
                label="pen trace, ICP-registered")
        ax.set_aspect("equal")
        ax.set_xlabel("x_T [cm]")
        ax.set_ylabel("y_T [cm]")
        ax.legend(fontsize=8, markerscale=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.set_title(f"'{an['writing_text']}': written text vs plan — visual error mean {an['visual_mean_mm']:.2f} mm, "
                     f"p95 {an['visual_p95_mm']:.2f} mm (Fig 5.5/5.8 style)", fontsize=9)
        fig.tight_layout()
        p = out / "writing_text.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    t = A["t"]
    c = A["contact"]
    w = A["state"] == 3          # sequence state "write" (safemav.arm.sequence.STATES index)
    if w.any():
        sel = (t >= t[w][0] - 1.0) & (t <= t[w][-1] + 1.0)
        fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
        for key, ax, lab in (("e_E_T", axs[0], "end effector"), ("e_B_T", axs[1], "MAV")):
            if key in A:
                for i, ax_name in enumerate("xyz"):
                    ax.plot(t[sel], 1e3 * A[key][sel, i], lw=0.8, label=f"{ax_name}_T")
            ax.set_ylabel(f"{lab} error [mm]")
            ax.legend(fontsize=8, loc="upper right", ncol=3)
        axs[0].axhline(10, color="k", ls=":", lw=0.6)
        axs[0].axhline(-10, color="k", ls=":", lw=0.6)
        axs[2].plot(t[sel], A["f_ref"][sel], "k--", lw=0.8, label="f_c^r")
        axs[2].plot(t[sel], A["f_true"][sel], lw=0.8, label="f_c (true)")
        axs[2].plot(t[sel], A["f_meas"][sel], lw=0.5, alpha=0.6, label="force sensor")
        axs[2].set_ylabel("contact force [N]")
        axs[2].legend(fontsize=8, loc="upper right", ncol=3)
        if "r_TE" in A:
            axs[3].plot(t[sel], 1e3 * A["r_TE_ref"][sel, 2], "k--", lw=0.8, label="z_TE^r")
            axs[3].plot(t[sel], 1e3 * A["r_TE"][sel, 2], lw=0.8, label="z_TE")
            axs[3].set_ylabel("pen normal to wall [mm]")
            axs[3].legend(fontsize=8, loc="upper right")
        for ax in axs:
            ymin, ymax = ax.get_ylim()
            ax.fill_between(t[sel], ymin, ymax, where=c[sel], color="0.85", alpha=0.5, lw=0)
            ax.set_ylim(ymin, ymax)
        axs[-1].set_xlabel("t [s]  (grey: contact segments)")
        fig.suptitle(f"'{an['writing_text']}': errors in the contact frame T (Fig 5.6/5.7/5.9-5.11 style)")
        fig.tight_layout()
        p = out / "writing_errors.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


__all__ = ["metrics", "plots", "analyse", "visual_error", "icp_2d", "rasterise", "SUMMARY_KEYS"]
