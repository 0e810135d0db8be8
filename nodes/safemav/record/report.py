"""Flight report from a recording (``safemav report FILE [--out DIR]``): thesis-style PNGs + metrics JSON.

Figures (each skipped, with the reason, when its topics are absent):

* ``position.png`` — x, y, z of ``/odometry`` (else ``/ground_truth/odometry``) against the
  ``/reference`` (first trajectory point) with the ``/nmpc/predicted_path`` horizons;
* ``attitude.png`` — roll, pitch, yaw against the reference orientation;
* ``motor_health.png`` — L(h) with its ±3σ band per motor, the 0.5 failure threshold (Fig 4.10 style);
* ``motor_commands.png`` — thrust per motor, reversed-direction intervals shaded;
* ``tracking_error.png`` — box plots of the position error per axis, its norm and the yaw error;
* ``metrics.json`` — RMSE / max errors, topic rates, solver timing, fault-detection times.

The computations (:func:`tracking_errors`, :func:`metrics`) are plain numpy on :func:`load_series` output.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from safemav.common import quat

from .series import load_series

TOPICS = ("/odometry", "/ground_truth/odometry", "/reference", "/nmpc/predicted_path", "/motor_health",
          "/motor_commands", "/nmpc/stats", "/allocation/stats", "/mpc/stats", "/mission/state")


euler_zyx = quat.to_euler_rows          # (N,4) xyzw → (N,3) roll, pitch, yaw [rad] (ZYX)
wrap = quat.wrap_pi_rows


def hold_previous(t_ref: np.ndarray, values: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values of a piecewise-constant reference at times ``t`` (last reference at or before t).

    Returns (values at t, mask of t covered by the reference)."""
    t_ref = np.asarray(t_ref, dtype=float)
    order = np.argsort(t_ref, kind="stable")
    t_ref, values = t_ref[order], np.asarray(values)[order]
    idx = np.searchsorted(t_ref, t, side="right") - 1
    ok = idx >= 0
    return values[np.clip(idx, 0, None)], ok


def clean_stamps(t: np.ndarray, t_log: np.ndarray, tol_s: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Header-stamp outliers: a stamp further than ``tol_s`` from the topic's typical
    stamp-minus-receive-time offset (e.g. a wall-clock stamp among simulated-time ones).
    Returns (stamps with outliers replaced by receive time + offset, outlier mask)."""
    t = np.asarray(t, dtype=float)
    t_log = np.asarray(t_log, dtype=float)
    if not t.size:
        return t, np.zeros(0, dtype=bool)
    off = float(np.median(t - t_log))
    bad = np.abs(t - t_log - off) > tol_s
    return np.where(bad, t_log + off, t), bad


def robust_limits(*arrays, q: float = 0.5, pad: float = 0.15):
    """y-limits from the q..100-q percentiles (finite values) of the arrays, padded; None if empty."""
    x = np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays if a is not None and np.size(a)])
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    lo, hi = np.percentile(x, [q, 100 - q])
    span = max(hi - lo, 1e-3)
    return lo - pad * span, hi + pad * span


def state_source(series: dict) -> str | None:
    for topic in ("/odometry", "/ground_truth/odometry"):
        if topic in series and "position" in series[topic] and len(series[topic]["t"]):
            return topic
    return None


def tracking_errors(series: dict) -> dict | None:
    """Position error (N,3), its norm and the yaw error of the state against the held reference."""
    src = state_source(series)
    ref = series.get("/reference")
    if src is None or ref is None or "position" not in ref or not len(ref["t"]):
        return None
    s = series[src]
    r_pos, ok = hold_previous(ref["t"], ref["position"], s["t"])
    r_q, _ = hold_previous(ref["t"], ref["orientation"], s["t"])
    ok &= np.all(np.isfinite(r_pos), axis=1)
    if not ok.any():
        return None
    e = s["position"][ok] - r_pos[ok]
    yaw_e = wrap(euler_zyx(s["orientation"][ok])[:, 2] - euler_zyx(r_q[ok])[:, 2])
    return {"source": src, "t": s["t"][ok], "e_pos": e, "e_norm": np.linalg.norm(e, axis=1), "e_yaw": yaw_e}


def _stats_block(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    if not x.size:
        return {}
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x)),
            "mean": float(np.mean(x))}


def metrics(series: dict) -> dict:
    """Numbers of the report (JSON-able)."""
    out: dict = {"topics": {}}
    for topic, d in sorted(series.items()):
        t = d["t_log"]
        n = len(t)
        dur = float(t[-1] - t[0]) if n > 1 else 0.0
        out["topics"][topic] = {"messages": n, "rate_hz": (n - 1) / dur if dur > 0 else 0.0}
    all_t = [d["t_log"] for d in series.values() if len(d["t_log"])]
    if all_t:
        out["duration_s"] = float(max(x[-1] for x in all_t) - min(x[0] for x in all_t))
    te = tracking_errors(series)
    if te is not None:
        e = te["e_pos"]
        out["tracking"] = {
            "state_topic": te["source"], "samples": int(len(e)),
            "rmse_m": [float(v) for v in np.sqrt(np.mean(e ** 2, axis=0))],
            "rmse_norm_m": float(np.sqrt(np.mean(te["e_norm"] ** 2))),
            "max_norm_m": float(np.max(te["e_norm"])),
            "mean_norm_m": float(np.mean(te["e_norm"])),
            "rmse_yaw_deg": float(np.degrees(np.sqrt(np.mean(te["e_yaw"] ** 2)))),
            "max_yaw_deg": float(np.degrees(np.max(np.abs(te["e_yaw"])))),
        }
    for topic in ("/nmpc/stats", "/mpc/stats", "/allocation/stats"):
        d = series.get(topic)
        if d is not None and "solve_time_ms" in d and len(d["t"]):
            out[topic] = {"solve_time_ms": _stats_block(d["solve_time_ms"]),
                          "deadline_missed": int(np.sum(d["deadline_missed"])),
                          "fallbacks": int(np.sum(d["fallback"])), "ticks": int(len(d["t"]))}
    mh = series.get("/motor_health")
    if mh is not None and "failed" in mh and len(mh["t"]):
        first = {}
        for i in range(mh["failed"].shape[1]):
            idx = np.flatnonzero(mh["failed"][:, i])
            if idx.size:
                first[f"motor_{i + 1}"] = float(mh["t"][idx[0]])
        out["motor_health"] = {"failures_declared_at_s": first,
                               "min_health": [float(v) for v in np.min(mh["health"], axis=0)]}
    ms = series.get("/mission/state")
    if ms is not None and "state" in ms and len(ms["t"]):
        seq = [str(ms["state"][0])]
        for s in ms["state"][1:]:
            if s != seq[-1]:
                seq.append(str(s))
        out["mission_states"] = seq
    return out


# ------------------------------------------------------------------------------ figures

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _t0(series: dict) -> float:
    ts = [d["t"][0] for d in series.values() if len(d["t"])]
    return float(min(ts)) if ts else 0.0


def fig_position(series, out: Path, t0: float):
    src = state_source(series)
    if src is None:
        return None, "no /odometry or /ground_truth/odometry"
    plt = _plt()
    s = series[src]
    ref = series.get("/reference")
    path = series.get("/nmpc/predicted_path")
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, "xyz")):
        if path is not None and "paths" in path:
            step = max(1, len(path["t"]) // 40)
            for k in range(0, len(path["t"]), step):
                p, pt = path["paths"][k], path["path_t"][k]
                if len(p) < 2 or np.any(np.abs(pt - path["t"][k]) > 60.0):
                    continue
                tt = pt if np.all(np.diff(pt) > 0) else path["t"][k] + 0.1 * np.arange(len(p))
                ax.plot(tt - t0, p[:, i], color="tab:green", lw=0.6, alpha=0.5,
                        label="NMPC prediction" if k == 0 else None)
        if ref is not None and "position" in ref:
            ax.step(ref["t"] - t0, ref["position"][:, i], where="post", color="k", ls="--", lw=1.0,
                    label="reference")
        ax.plot(s["t"] - t0, s["position"][:, i], color="tab:blue", lw=1.2, label=src)
        lim = robust_limits(s["position"][:, i], ref["position"][:, i] if ref is not None and "position" in ref else None)
        if lim is not None:
            ax.set_ylim(*lim)  # a few diverged samples must not flatten the plot
        ax.set_ylabel(f"{lab} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Position vs reference")
    fig.tight_layout()
    f = out / "position.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return f, ""


def fig_attitude(series, out: Path, t0: float):
    src = state_source(series)
    if src is None:
        return None, "no /odometry or /ground_truth/odometry"
    plt = _plt()
    s = series[src]
    ref = series.get("/reference")
    e = np.degrees(euler_zyx(s["orientation"]))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    er = np.degrees(euler_zyx(ref["orientation"])) if ref is not None and "orientation" in ref else None
    for i, (ax, lab) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
        if er is not None:
            ax.step(ref["t"] - t0, er[:, i], where="post", color="k", ls="--", lw=1.0, label="reference")
        ax.plot(s["t"] - t0, e[:, i], color="tab:blue", lw=1.2, label=src)
        ax.set_ylabel(f"{lab} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Attitude vs reference")
    fig.tight_layout()
    f = out / "attitude.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return f, ""


def fig_health(series, out: Path, t0: float):
    d = series.get("/motor_health")
    if d is None or "health" not in d or not len(d["t"]):
        return None, "no /motor_health"
    plt = _plt()
    t = d["t"] - t0
    fig, axes = plt.subplots(3, 2, figsize=(9, 7), sharex=True, sharey=True)
    for i, ax in enumerate(axes.T.ravel()):
        ax.fill_between(t, d["health_lower"][:, i], d["health_upper"][:, i], color="tab:blue", alpha=0.25,
                        lw=0, label="L(h ± 3σ)")
        ax.plot(t, d["health"][:, i], color="tab:blue", lw=1.0, label="L(h)")
        ax.axhline(0.5, color="tab:red", ls=":", lw=1.0, label="threshold 0.5")
        idx = np.flatnonzero(d["failed"][:, i])
        if idx.size:
            ax.axvline(t[idx[0]], color="tab:red", lw=1.0, label="failure declared")
        ax.set_title(f"motor {i + 1}", fontsize=9)
        ax.set_ylim(-0.05, 1.15)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower left", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Motor health L(h) ± 3σ")
    fig.tight_layout()
    f = out / "motor_health.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return f, ""


def fig_commands(series, out: Path, t0: float):
    d = series.get("/motor_commands")
    if d is None or "thrust_n" not in d or not len(d["t"]):
        return None, "no /motor_commands"
    plt = _plt()
    t = d["t"] - t0
    fig, axes = plt.subplots(3, 2, figsize=(9, 7), sharex=True, sharey=True)
    for i, ax in enumerate(axes.T.ravel()):
        ax.plot(t, d["thrust_n"][:, i], color="tab:orange", lw=1.0)
        rev = d["reversed"][:, i]
        if rev.any():
            ax.fill_between(t, 0, 1, where=rev, transform=ax.get_xaxis_transform(), color="tab:purple",
                            alpha=0.15, lw=0, label="reversed")
            ax.legend(loc="best", fontsize=7)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"motor {i + 1}", fontsize=9)
        ax.set_ylabel("f [N]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Motor thrust commands")
    fig.tight_layout()
    f = out / "motor_commands.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return f, ""


def fig_errors(series, out: Path, t0: float):
    te = tracking_errors(series)
    if te is None:
        return None, "needs /reference and /odometry (or /ground_truth/odometry)"
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [4, 1]})
    data = [te["e_pos"][:, 0], te["e_pos"][:, 1], te["e_pos"][:, 2], te["e_norm"]]
    ax1.boxplot(data, tick_labels=["e_x", "e_y", "e_z", "|e|"], showfliers=True, flierprops={"markersize": 2})
    ax1.set_ylabel("position error [m]")
    ax1.grid(alpha=0.3)
    ax2.boxplot([np.degrees(te["e_yaw"])], tick_labels=["e_yaw"], flierprops={"markersize": 2})
    ax2.set_ylabel("[deg]")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"Tracking error ({te['source']} vs /reference)")
    fig.tight_layout()
    f = out / "tracking_error.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return f, ""


FIGURES = (("position", fig_position), ("attitude", fig_attitude), ("motor_health", fig_health),
           ("motor_commands", fig_commands), ("tracking_error", fig_errors))


def default_out(path: str | Path) -> Path:
    """Where ``safemav report FILE`` writes without ``--out``: ``<file stem>_report/`` next to FILE."""
    path = Path(path)
    return path.with_name(path.stem + "_report")


def report(path: str | Path, out: str | Path | None = None) -> dict:
    """Write the figures and ``metrics.json`` into ``out`` (default ``<file stem>_report/``)."""
    path = Path(path)
    out = Path(out) if out is not None else default_out(path)
    out.mkdir(parents=True, exist_ok=True)
    series = load_series(path, list(TOPICS))
    outliers = {}
    for topic, d in list(series.items()):
        _, bad = clean_stamps(d["t"], d["t_log"])
        if bad.any():  # samples stamped on another clock are left out of figures and metrics
            outliers[topic] = int(bad.sum())
            n = len(bad)
            series[topic] = d = {k: (v[~bad] if len(v) == n else v) for k, v in d.items()}
        order = np.argsort(d["t"], kind="stable")  # plots and hold-previous want stamp order
        n = len(order)
        if np.any(np.diff(d["t"]) < 0):
            series[topic] = {k: (v[order] if len(v) == n else v) for k, v in d.items()}
    t0 = _t0(series)
    written, skipped = [], {}
    for name, fn in FIGURES:
        f, why = fn(series, out, t0)
        if f is None:
            skipped[name] = why
        else:
            written.append(str(f))
    m = metrics(series)
    m["stamp_outliers"] = outliers
    m["figures"] = written
    m["skipped_figures"] = skipped
    m["source"] = str(path)
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    return m


def main(argv: list[str] | None = None) -> int:
    import argparse
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="safemav report", description="thesis-style figures and metrics of a recording")
    ap.add_argument("file")
    ap.add_argument("--out", default=None, help="output directory (default: <stem>_report next to FILE)")
    a = ap.parse_args(argv)
    try:
        m = report(a.file, a.out)
    except (OSError, ValueError) as e:
        print(f"safemav report: {e}", file=sys.stderr)
        return 2
    for f in m["figures"]:
        print(f"wrote {f}")
    for name, why in m["skipped_figures"].items():
        print(f"skipped {name}: {why}")
    for topic, n in m["stamp_outliers"].items():
        print(f"warning: {topic}: {n} samples left out: header stamp far from the others (another clock?)")
    tr = m.get("tracking")
    if tr:
        print(f"tracking ({tr['state_topic']}): RMSE {tr['rmse_norm_m']:.3f} m, max {tr['max_norm_m']:.3f} m, "
              f"yaw RMSE {tr['rmse_yaw_deg']:.2f} deg")
    print(f"metrics: {(Path(a.out) if a.out is not None else default_out(a.file)) / 'metrics.json'}")
    return 0
