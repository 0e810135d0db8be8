"""Grey-box identification of the linear MPC model (thesis 3.4.2): c_x, c_y, c_z of eq 3.3 and
the attitude coefficients of eq 3.4 (second order) and eq 3.26 (first order, AABM).

Method: equation-error least squares for an initial guess, then output-error (simulation
error) refinement with ``scipy.optimize.least_squares`` on exact zero-order-hold simulations.
Velocities are simulated over short windows restarted at the measured velocity (multiple
shooting), so slow drift in the drag fit does not accumulate.  The record is split in time:
the first ``train_frac`` fits, the rest validates (NRMSE fit % and VAF % on held-out data).

Signals (arrays of equal length n, uniformly sampled):
  t [s]; theta_cmd, phi_cmd, theta, phi [rad] (ZYX pitch/roll);
  v_N (n, 3) velocity in frame N  -- or v_W (n, 3) plus yaw (n,) [rad];
  az_cmd [m/s^2] commanded vertical acceleration T^r of eq 3.5 (optional, for c_z);
  voltage [V] and thrust_cmd [0..1] normalised PX4 thrust (optional): the hover-thrust line
  c_hover(V) = a + b V of Fig 3.4 is fitted on the near-hover samples (|v_z| and |a_z| small). It is
  the link's thrust command model (``mavlink.thrust``, mode linear_hover): the MPC commands newtons.

CLI: ``python -m safemav.mpc.identify flight.npz [-o mpc_model.yaml] [--node mpc] [--link mavlink]``
(.npz with those keys, a .csv with a header naming the columns: t, theta_cmd, phi_cmd,
theta, phi, vx, vy, vz, az_cmd, or an MCAP recording / bag directory of a linear-MPC flight:
/odometry and /attitude_setpoint resampled on a uniform grid by :func:`signals_from_mcap`).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares
from numba import njit

from safemav.common.vehicle import G


# ---------------------------------------------------------------------- quality metrics
def nrmse_fit(y, yhat) -> float:
    """100 (1 - ||y - yhat|| / ||y - mean y||) (MATLAB 'compare' fit %)."""
    y, yhat = np.asarray(y, float), np.asarray(yhat, float)
    den = np.linalg.norm(y - y.mean())
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den)) if den > 0 else float("nan")


def vaf(y, yhat) -> float:
    y, yhat = np.asarray(y, float), np.asarray(yhat, float)
    v = np.var(y)
    return float(100.0 * (1.0 - np.var(y - yhat) / v)) if v > 0 else float("nan")


# ---------------------------------------------------------------------- simulators (ZOH)
def _zoh(A, B, dt):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def simulate_attitude(coeffs, cmd, dt, x0, order=2):
    """Angle response of eq 3.4 (order 2: coeffs = b_aa, b_ad, b_r) or 3.26 (order 1: b_a, b_r)."""
    cmd = np.asarray(cmd, float)
    if order == 2:
        b0, b1, br = coeffs
        A = np.array([[0.0, 1.0], [-b0, -b1]])
        B = np.array([[0.0], [br]])
    else:
        b0, br = coeffs
        A = np.array([[-b0]])
        B = np.array([[br]])
    Ad, Bd = _zoh(A, B, dt)
    return _sim_lti(Ad, Bd[:, 0].copy(), cmd, np.array(x0, float).reshape(-1))


@njit(cache=True)
def _sim_lti(Ad, bd, u, x0):
    n = x0.shape[0]
    x = x0.copy()
    xn = np.empty(n)
    y = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        y[k] = x[0]
        for i in range(n):
            acc = bd[i] * u[k]
            for j in range(n):
                acc += Ad[i, j] * x[j]
            xn[i] = acc
        x[:] = xn
    return y


@njit(cache=True)
def _sim_first(ad, bd, drive, v0, bias):
    v = np.empty(drive.shape[0])
    x = v0
    for k in range(drive.shape[0]):
        v[k] = x
        x = ad * x + bd * (drive[k] + bias)
    return v


def simulate_velocity(c, drive, dt, v0, bias=0.0):
    """v' = -c v + drive + bias (eq 3.3 per axis), ZOH on the drive."""
    drive = np.asarray(drive, float)
    if c > 1e-9:
        ad = math.exp(-c * dt)
        bd = (1 - ad) / c
    else:
        ad, bd = 1.0, dt
    return _sim_first(ad, bd, np.ascontiguousarray(drive), float(v0), float(bias))


def _windows(n, w):
    return [(s, min(s + w, n)) for s in range(0, n - 1, w)]


def simulate_velocity_windows(c, drive, v_meas, dt, window, bias=0.0):
    out = np.empty(len(drive))
    for a, b in _windows(len(drive), window):
        out[a:b] = simulate_velocity(c, drive[a:b], dt, v_meas[a], bias)
    return out


# ---------------------------------------------------------------------- fits
@dataclass
class Fit:
    name: str
    coeffs: dict
    fit_train: float
    fit_val: float
    vaf_val: float
    extra: dict = field(default_factory=dict)


def fit_attitude(cmd, meas, dt, order=2, train_frac=0.7, name="theta") -> Fit:
    cmd, meas = np.asarray(cmd, float), np.asarray(meas, float)
    n = len(cmd)
    ntr = int(n * train_frac)
    d1 = np.gradient(meas, dt)
    # equation-error initial guess
    if order == 2:
        d2 = np.gradient(d1, dt)
        Phi = np.stack([-meas, -d1, cmd], axis=1)[:ntr]
        theta0, *_ = np.linalg.lstsq(Phi, d2[:ntr], rcond=None)
    else:
        Phi = np.stack([-meas, cmd], axis=1)[:ntr]
        theta0, *_ = np.linalg.lstsq(Phi, d1[:ntr], rcond=None)
    theta0 = np.maximum(theta0, 1e-2)

    def x0_of(a):
        return [meas[a], d1[a]] if order == 2 else [meas[a]]

    def res(th, a, b):
        return simulate_attitude(th, cmd[a:b], dt, x0_of(a), order) - meas[a:b]

    sol = least_squares(lambda th: res(th, 0, ntr), theta0, bounds=(1e-3, 1e5), x_scale="jac")
    th = sol.x
    y_tr = simulate_attitude(th, cmd[:ntr], dt, x0_of(0), order)
    y_va = simulate_attitude(th, cmd[ntr:], dt, x0_of(ntr), order)
    keys = ("b_aa", "b_ad", "b_r") if order == 2 else ("b_a", "b_r")
    return Fit(name, dict(zip(keys, map(float, th))), nrmse_fit(meas[:ntr], y_tr),
               nrmse_fit(meas[ntr:], y_va), vaf(meas[ntr:], y_va))


def fit_drag(drive, v, dt, train_frac=0.7, window_s=2.0, with_bias=False, name="x") -> Fit:
    drive, v = np.asarray(drive, float), np.asarray(v, float)
    n = len(v)
    ntr = int(n * train_frac)
    w = max(2, int(round(window_s / dt)))
    a = np.gradient(v, dt)
    cols = [-v] + ([np.ones(n)] if with_bias else [])
    Phi = np.stack(cols, axis=1)[:ntr]
    th0, *_ = np.linalg.lstsq(Phi, (a - drive)[:ntr], rcond=None)
    th0[0] = max(th0[0], 1e-3)

    def sim(th, lo, hi):
        return simulate_velocity_windows(th[0], drive[lo:hi], v[lo:hi], dt, w,
                                         th[1] if with_bias else 0.0)

    lb = [0.0] + ([-20.0] if with_bias else [])
    ub = [10.0] + ([20.0] if with_bias else [])
    th0 = np.clip(th0, np.array(lb) + 1e-9, np.array(ub) - 1e-9)
    sol = least_squares(lambda th: sim(th, 0, ntr) - v[:ntr], th0, bounds=(lb, ub))
    th = sol.x
    y_tr = sim(th, 0, ntr)
    y_va = sim(th, ntr, n)
    extra = {"bias": float(th[1])} if with_bias else {}
    return Fit(name, {"c": float(th[0])}, nrmse_fit(v[:ntr], y_tr), nrmse_fit(v[ntr:], y_va),
               vaf(v[ntr:], y_va), extra)


@dataclass
class Identification:
    dt: float
    fits: dict

    def params(self) -> dict:
        """Flat MpcParams keys -> values."""
        f = self.fits
        out = {}
        if "theta2" in f:
            c = f["theta2"].coeffs
            out.update({"coeffs.b_theta_theta": c["b_aa"], "coeffs.b_theta_dtheta": c["b_ad"],
                        "coeffs.b_theta_r": c["b_r"]})
        if "phi2" in f:
            c = f["phi2"].coeffs
            out.update({"coeffs.b_phi_phi": c["b_aa"], "coeffs.b_phi_dphi": c["b_ad"],
                        "coeffs.b_phi_r": c["b_r"]})
        if "theta1" in f:
            c = f["theta1"].coeffs
            out.update({"coeffs.b1_theta_theta": c["b_a"], "coeffs.b1_theta_r": c["b_r"]})
        if "phi1" in f:
            c = f["phi1"].coeffs
            out.update({"coeffs.b1_phi_phi": c["b_a"], "coeffs.b1_phi_r": c["b_r"]})
        for ax in "xyz":
            if ax in f:
                out[f"coeffs.c_{ax}"] = f[ax].coeffs["c"]
        return out

    def link_params(self) -> dict:
        """Flat keys of the link's thrust command model (``mavlink.thrust.*``, ``px4_dds.thrust.*``): the
        identified hover line of Fig 3.4, which the link uses to turn the MPC's newtons into PX4 commands."""
        if "hover" not in self.fits:
            return {}
        c = self.fits["hover"].coeffs
        return {"thrust.mode": "linear_hover", "thrust.hover_a": c["hover_a"], "thrust.hover_b": c["hover_b"]}

    def report(self) -> str:
        lines = [f"{'signal':8s} {'coefficients':52s} fit_train% fit_val% VAF_val%"]
        for k, ft in self.fits.items():
            cs = ", ".join(f"{a}={b:.4g}" for a, b in {**ft.coeffs, **ft.extra}.items())[:52]
            lines.append(f"{k:8s} {cs:52s} {ft.fit_train:9.1f} {ft.fit_val:8.1f} {ft.vaf_val:8.1f}")
        return "\n".join(lines)


def identify(sig: dict, train_frac: float = 0.7) -> Identification:
    t = np.asarray(sig["t"], float)
    dts = np.diff(t)
    if len(t) < 50 or np.any(dts <= 0) or np.ptp(dts) > 1e-3 * np.mean(dts) + 1e-9:
        raise ValueError("t must be uniformly sampled and increasing with >= 50 samples")
    dt = float(np.mean(dts))
    th_c, ph_c = np.asarray(sig["theta_cmd"], float), np.asarray(sig["phi_cmd"], float)
    th, ph = np.asarray(sig["theta"], float), np.asarray(sig["phi"], float)
    if "v_N" in sig:
        vN = np.asarray(sig["v_N"], float)
    else:
        vW = np.asarray(sig["v_W"], float)
        yaw = np.asarray(sig["yaw"], float)
        c, s = np.cos(yaw), np.sin(yaw)
        vN = np.stack([c * vW[:, 0] + s * vW[:, 1], -s * vW[:, 0] + c * vW[:, 1], vW[:, 2]], axis=1)
    fits = {
        "theta2": fit_attitude(th_c, th, dt, 2, train_frac, "theta2"),
        "phi2": fit_attitude(ph_c, ph, dt, 2, train_frac, "phi2"),
        "theta1": fit_attitude(th_c, th, dt, 1, train_frac, "theta1"),
        "phi1": fit_attitude(ph_c, ph, dt, 1, train_frac, "phi1"),
        "x": fit_drag(G * th, vN[:, 0], dt, train_frac, name="x"),
        "y": fit_drag(-G * ph, vN[:, 1], dt, train_frac, name="y"),
    }
    if "az_cmd" in sig:
        fits["z"] = fit_drag(np.asarray(sig["az_cmd"], float), vN[:, 2], dt, train_frac,
                             with_bias=True, name="z")
    if "voltage" in sig and "thrust_cmd" in sig:
        fits["hover"] = fit_hover(np.asarray(sig["voltage"], float),
                                  np.asarray(sig["thrust_cmd"], float), vN[:, 2], dt, train_frac)
    return Identification(dt, fits)


def fit_hover(voltage, thrust_cmd, vz, dt, train_frac=0.7, vz_max=0.1, az_max=0.3) -> Fit:
    """Fig 3.4: normalised hover command vs battery voltage, a line fitted on hover samples."""
    az = np.gradient(vz, dt)
    hov = (np.abs(vz) < vz_max) & (np.abs(az) < az_max)
    n = len(voltage)
    ntr = int(n * train_frac)
    tr = hov & (np.arange(n) < ntr)
    va = hov & (np.arange(n) >= ntr)
    if tr.sum() < 10 or va.sum() < 10:
        raise ValueError("too few hover samples (|v_z| < 0.1 m/s, |a_z| < 0.3 m/s^2) for Fig 3.4")
    A = np.stack([np.ones(tr.sum()), voltage[tr]], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, thrust_cmd[tr], rcond=None)
    pred = lambda m: a + b * voltage[m]
    return Fit("hover", {"hover_a": float(a), "hover_b": float(b)},
               nrmse_fit(thrust_cmd[tr], pred(tr)), nrmse_fit(thrust_cmd[va], pred(va)),
               vaf(thrust_cmd[va], pred(va)), {"n_hover": int(hov.sum())})


def to_yaml(ident: Identification, node: str = "mpc", link: str = "mavlink") -> str:
    lines = ["# Linear MPC model identified from a recorded flight (thesis 3.4.2).",
             f"# dt = {ident.dt:.4f} s; held-out validation fit (NRMSE %) / VAF %:"]
    for k, ft in ident.fits.items():
        lines.append(f"#   {k}: fit {ft.fit_val:.1f} %, VAF {ft.vaf_val:.1f} %"
                     + (f", vertical bias {ft.extra['bias']:+.3f} m/s^2" if "bias" in ft.extra else ""))
    for name, flat in ((node, ident.params()), (link, ident.link_params())):
        if not flat:
            continue
        lines += [f"{name}:", "  ros__parameters:"]
        groups: dict = {}
        for k, v in flat.items():
            sec, key = k.split(".", 1)
            groups.setdefault(sec, []).append((key, v))
        for sec, items in groups.items():
            lines.append(f"    {sec}:")
            lines += [f"      {key}: {v if isinstance(v, str) else f'{v:.6g}'}" for key, v in items]
    return "\n".join(lines) + "\n"


def load_signals(path: str | Path) -> dict:
    path = Path(path)
    if path.suffix == ".mcap" or path.is_dir():
        return signals_from_mcap(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    if path.suffix == ".csv":
        data = np.genfromtxt(path, delimiter=",", names=True)
        sig = {k: np.asarray(data[k], float) for k in data.dtype.names}
        if "vx" in sig:
            sig["v_N"] = np.stack([sig.pop("vx"), sig.pop("vy"), sig.pop("vz")], axis=1)
        return sig
    raise ValueError(f"{path}: expected a .npz, .csv or .mcap file (or a bag directory)")


def signals_from_mcap(path: str | Path, dt: float = 0.01, mass_kg: float | None = None,
                      odometry: str = "/odometry", setpoint: str = "/attitude_setpoint") -> dict:
    """Identification signals from a recording (``safemav.record.series.load_series``): the state
    from ``odometry`` (linear interpolation), the commands from ``setpoint`` (held, as the attitude
    controller holds them) on a uniform grid of ``dt`` over the span where both exist.  theta/phi are
    the ZYX pitch/roll (yaw-free: frame N); az_cmd = T cos(phi_c) cos(theta_c) / m - g inverts the
    tilt-compensated thrust of the MPC (mass: ``mass_kg`` or the default vehicle's)."""
    from safemav.common import quat
    from safemav.common.vehicle import Vehicle
    from safemav.record.series import load_series
    s = load_series(path, [odometry, setpoint])
    if odometry not in s or setpoint not in s:
        raise ValueError(f"{path}: needs {odometry} and {setpoint} (found {sorted(s)})")
    od, sp = s[odometry], s[setpoint]
    to, ts = np.asarray(od["t"], float), np.asarray(sp["t"], float)
    io, isp = np.argsort(to, kind="stable"), np.argsort(ts, kind="stable")
    to, ts = to[io], ts[isp]
    if len(to) < 2 or len(ts) < 2:
        raise ValueError(f"{path}: too few {odometry} / {setpoint} messages")
    t0, t1 = max(to[0], ts[0]), min(to[-1], ts[-1])
    t = np.arange(t0, t1, dt)
    if len(t) < 50:
        raise ValueError(f"{path}: {odometry} and {setpoint} overlap for {max(t1 - t0, 0.0):.2f} s only")
    q = np.asarray(od["orientation"], float)[io]
    vB = np.asarray(od["velocity"], float)[io]
    vW = np.array([quat.rotate(qq, vv) for qq, vv in zip(q, vB)])
    eul = np.array([quat.to_euler(qq) for qq in q])           # roll, pitch, yaw
    yaw = np.unwrap(eul[:, 2])

    def lin(x):
        return np.interp(t, to, x)
    k = np.clip(np.searchsorted(ts, t + 1e-6, side="right") - 1, 0, len(ts) - 1)   # hold (1 µs: stamp rounding)
    qc = np.asarray(sp["orientation"], float)[isp][k]
    ec = np.array([quat.to_euler(qq) for qq in qc])
    thrust = np.asarray(sp["thrust_n"], float)[isp][k]
    m = float(mass_kg) if mass_kg else Vehicle().mass_kg
    az = thrust * np.cos(ec[:, 0]) * np.cos(ec[:, 1]) / m - G
    return {"t": t - t[0], "theta_cmd": ec[:, 1], "phi_cmd": ec[:, 0], "theta": lin(eul[:, 1]),
            "phi": lin(eul[:, 0]), "v_W": np.stack([lin(vW[:, i]) for i in range(3)], axis=1),
            "yaw": lin(yaw), "az_cmd": az}


# ---------------------------------------------------------------------- synthetic data
def synthetic_flight(coeffs: dict, duration_s=120.0, dt=0.01, noise_att=math.radians(0.2),
                     noise_vel=0.02, seed=0) -> dict:
    """A 'manual flight' of the model with known coefficients: smooth random attitude and
    vertical commands (low-pass filtered noise), position held loosely by a PD on velocity."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / dt)

    def smooth(sigma, tau):
        w = rng.normal(0.0, 1.0, n)
        y = np.zeros(n)
        a = math.exp(-dt / tau)
        for k in range(1, n):
            y[k] = a * y[k - 1] + math.sqrt(1 - a * a) * w[k]
        return sigma * y

    th_c = smooth(math.radians(6), 0.4)
    ph_c = smooth(math.radians(6), 0.4)
    az = smooth(1.0, 0.5)
    b2t = (coeffs["b_theta_theta"], coeffs["b_theta_dtheta"], coeffs["b_theta_r"])
    b2p = (coeffs["b_phi_phi"], coeffs["b_phi_dphi"], coeffs["b_phi_r"])
    # pilot: weak velocity feedback so the vehicle does not drift away
    th = np.zeros(n); ph = np.zeros(n); v = np.zeros((n, 3))
    xt = np.zeros(2); xp = np.zeros(2)
    At = np.array([[0, 1], [-b2t[0], -b2t[1]]]); Bt = np.array([0, b2t[2]])
    Ap = np.array([[0, 1], [-b2p[0], -b2p[1]]]); Bp = np.array([0, b2p[2]])
    Adt, Bdt = _zoh(At, Bt[:, None], dt)
    Adp, Bdp = _zoh(Ap, Bp[:, None], dt)
    cx, cy, cz = coeffs["c_x"], coeffs["c_y"], coeffs["c_z"]
    for k in range(n):
        th[k], ph[k] = xt[0], xp[0]
        th_c[k] -= 0.02 * v[k, 0]
        ph_c[k] += 0.02 * v[k, 1]
        az[k] -= 0.3 * v[k, 2]
        xt = Adt @ xt + Bdt[:, 0] * th_c[k]
        xp = Adp @ xp + Bdp[:, 0] * ph_c[k]
        if k + 1 < n:
            # exact ZOH of v' = -c v + drive (drive held over the step)
            for j, (c, d) in enumerate(((cx, G * th[k]), (cy, -G * ph[k]), (cz, az[k]))):
                ad = math.exp(-c * dt)
                v[k + 1, j] = ad * v[k, j] + (1 - ad) / c * d
    return {"t": np.arange(n) * dt, "theta_cmd": th_c, "phi_cmd": ph_c,
            "theta": th + rng.normal(0, noise_att, n), "phi": ph + rng.normal(0, noise_att, n),
            "v_N": v + rng.normal(0, noise_vel, (n, 3)), "az_cmd": az}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="safemav-mpc-identify", description=__doc__.split("\n")[0])
    ap.add_argument("signals", help=".npz or .csv with the recorded signals, or an MCAP recording / bag directory")
    ap.add_argument("-o", "--output", help="ROS 2 parameter YAML to write")
    ap.add_argument("--node", default="mpc", help="node name in the YAML (default mpc)")
    ap.add_argument("--link", default="mavlink", help="the link node that gets the hover line (mavlink or px4_dds)")
    ap.add_argument("--train-frac", type=float, default=0.7)
    a = ap.parse_args(argv)
    try:
        sig = load_signals(a.signals)
        ident = identify(sig, a.train_frac)
    except (OSError, KeyError, ValueError) as e:
        print(f"identify: {e}", file=sys.stderr)
        return 2
    print(ident.report())
    text = to_yaml(ident, a.node, a.link)
    if a.output:
        Path(a.output).write_text(text)
        print(f"wrote {a.output}")
    else:
        print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
