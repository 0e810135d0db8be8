"""Extrinsics calibration of the aerial manipulator (thesis 5.7): T_BA (eq 5.9) and T_WT (eq 5.10–5.11).

T_BA (arm base → body): with the MAV moved by hand while the arm holds a fixed end effector
reference, mocap gives T_WB_i and r_WE_i and the servo encoders (through FK) give r_AE_i.  Eq 5.9
    min_{q_BA, r_BA} 1/N Σ ‖T_WB_i T_BA r_AE_i − r_WE_i‖²
is, because C_WB_i is orthogonal, the point-set registration r_BE_i := C_WB_iᵀ (r_WE_i − r_WB_i)
≈ C_BA r_AE_i + r_BA, whose exact least-squares solution on SE(3) is closed form (Kabsch/Umeyama
SVD with the det = +1 correction).  Encoder samples are linearly interpolated at the mocap times.

T_WT (contact surface → world): an initial T_WT0 (the Markley average of poses of an object on
the surface) is refined by T_T0T = [C_x(φ) C_y(θ), (0, 0, z)] (eq 5.10) minimising the squared
normal distances of surface points r_WT_i (eq 5.11).  The residual n·p_i − z n_z with
n = C_x(φ) C_y(θ) e_z is the orthogonal distance of p_i = T_WT0⁻¹ r_WT_i to the plane, so the
minimiser is the total-least-squares plane (SVD); the rotation about the normal stays that of
T_WT0 (unobservable from points).

``main(argv)``: ``safemav calibrate arm|surface FILE.npz [--json]`` (keys: see ``main``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from safemav.common import quat


# ------------------------------------------------------------------ helpers

def kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C, t) minimising Σ ‖C P_i + t − Q_i‖² over SE(3) (P, Q: (N, 3), N ≥ 3 non-collinear)."""
    P, Q = np.asarray(P, dtype=float), np.asarray(Q, dtype=float)
    mp, mq = P.mean(axis=0), Q.mean(axis=0)
    H = (P - mp).T @ (Q - mq)
    U, S, Vt = np.linalg.svd(H)
    if S[1] < 1e-9 * max(S[0], 1e-30):
        raise ValueError("points are (nearly) collinear: rotation not observable")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    C = Vt.T @ D @ U.T
    return C, mq - C @ mp


def average_pose(r: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean position and Markley et al. (2007) average quaternion (principal eigenvector of Σ q qᵀ)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, V = np.linalg.eigh(q.T @ q)
    qa = V[:, np.argmax(w)]
    return np.asarray(r, dtype=float).mean(axis=0), qa if qa[3] >= 0 else -qa


def synchronise(t_target: np.ndarray, t_src: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of values (M, k) sampled at t_src (increasing) at t_target (N,)."""
    t_src = np.asarray(t_src, dtype=float)
    if np.any(np.diff(t_src) <= 0):
        raise ValueError("source timestamps must be strictly increasing")
    v = np.asarray(values, dtype=float)
    return np.stack([np.interp(t_target, t_src, v[:, j]) for j in range(v.shape[1])], axis=1)


# ------------------------------------------------------------------ T_BA (eq 5.9)

@dataclass
class ArmCalibration:
    C_BA: np.ndarray
    r_BA: np.ndarray                 # B r_A: arm base origin in B
    J: float                         # eq 5.9 cost: mean squared residual (m²)
    rms_m: float                     # sqrt(J)
    max_m: float
    n: int

    @property
    def q_BA(self) -> np.ndarray:
        return quat.from_matrix(self.C_BA)

    def as_dict(self) -> dict:
        return {"q_BA": self.q_BA.tolist(), "r_BA_m": self.r_BA.tolist(), "J_m2": self.J,
                "rms_mm": 1e3 * self.rms_m, "max_mm": 1e3 * self.max_m, "n": self.n}


def calibrate_arm(r_WB, q_WB, r_WE, r_AE) -> ArmCalibration:
    """Solve eq 5.9 (exactly) from N synchronised samples; rows with NaN are dropped."""
    r_WB, q_WB, r_WE, r_AE = (np.asarray(a, dtype=float) for a in (r_WB, q_WB, r_WE, r_AE))
    n = len(r_WB)
    if not (q_WB.shape == (n, 4) and r_WB.shape == r_WE.shape == r_AE.shape == (n, 3)):
        raise ValueError("need r_WB (N,3), q_WB (N,4), r_WE (N,3), r_AE (N,3)")
    ok = np.all(np.isfinite(np.hstack([r_WB, q_WB, r_WE, r_AE])), axis=1) & (np.linalg.norm(q_WB, axis=1) > 0.5)
    if ok.sum() < 3:
        raise ValueError("need at least 3 valid samples")
    r_WB, q_WB, r_WE, r_AE = r_WB[ok], q_WB[ok], r_WE[ok], r_AE[ok]
    C_WB = quat.to_matrix_rows(q_WB, normalise=True)
    r_BE = np.einsum("nji,nj->ni", C_WB, r_WE - r_WB)          # C_WBᵀ (r_WE − r_WB)
    C, t = kabsch(r_AE, r_BE)
    res = np.einsum("nij,nj->ni", C_WB, r_AE @ C.T + t) + r_WB - r_WE
    e = np.linalg.norm(res, axis=1)
    J = float(np.mean(e ** 2))
    return ArmCalibration(C_BA=C, r_BA=t, J=J, rms_m=math.sqrt(J), max_m=float(e.max()), n=int(ok.sum()))


# ------------------------------------------------------------------ T_WT (eq 5.10–5.11)

def Cx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Cy(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass
class SurfaceCalibration:
    C_WT: np.ndarray
    r_WT: np.ndarray
    phi: float
    theta: float
    z: float
    J: float                        # eq 5.11 cost: mean squared normal distance (m²)
    rms_m: float
    n: int

    @property
    def q_WT(self) -> np.ndarray:
        return quat.from_matrix(self.C_WT)

    def as_dict(self) -> dict:
        return {"q_WT": self.q_WT.tolist(), "r_WT_m": self.r_WT.tolist(), "phi_rad": self.phi,
                "theta_rad": self.theta, "z_m": self.z, "J_m2": self.J, "rms_mm": 1e3 * self.rms_m, "n": self.n}


def calibrate_surface(r_WT_points, C_WT0, r_WT0) -> SurfaceCalibration:
    """Refine T_WT0 by eq 5.10/5.11 from surface points (N ≥ 3, not collinear)."""
    P = np.asarray(r_WT_points, dtype=float)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 3:
        raise ValueError("need at least 3 valid surface points")
    C0, r0 = np.asarray(C_WT0, dtype=float), np.asarray(r_WT0, dtype=float)
    p = (P - r0) @ C0                                          # T_WT0⁻¹ r_WT_i, in T0
    m = p.mean(axis=0)
    U, S, Vt = np.linalg.svd(p - m)
    if S[1] < 1e-9 * max(S[0], 1e-30):
        raise ValueError("surface points are (nearly) collinear: plane not observable")
    n = Vt[2]
    if n[2] < 0:
        n = -n                                                 # keep the normal on T0's side
    theta = math.asin(float(np.clip(n[0], -1.0, 1.0)))         # n = C_x(φ) C_y(θ) e_z
    phi = math.atan2(-n[1], n[2])
    z = float(n @ m) / n[2]
    C_T0T = Cx(phi) @ Cy(theta)
    C_WT = C0 @ C_T0T
    r_WT = r0 + C0 @ np.array([0.0, 0.0, z])
    dist = (P - r_WT) @ C_WT[:, 2]
    J = float(np.mean(dist ** 2))
    return SurfaceCalibration(C_WT=C_WT, r_WT=r_WT, phi=phi, theta=theta, z=z, J=J, rms_m=math.sqrt(J), n=len(P))


# ------------------------------------------------------------------ command line

def _load(path: str) -> dict:
    try:
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise SystemExit(f"safemav calibrate: cannot read {path}: {e}") from None


def main(argv: list[str] | None = None) -> int:
    """``safemav calibrate arm FILE.npz``: keys r_WB (N,3), q_WB (N,4) xyzw, r_WE (N,3) and either
    r_AE (N,3) or t (N,), t_enc (M,), theta_enc (M,3) [rad] (FK of the interpolated encoder angles).
    ``safemav calibrate surface FILE.npz``: keys r_WT (N,3) surface points and either q_WT0 (4,) +
    r_WT0 (3,) or object poses q_obj (K,4) + r_obj (K,3) to average into T_WT0."""
    ap = argparse.ArgumentParser(prog="safemav calibrate", description="MAV-arm extrinsics (thesis 5.7)")
    ap.add_argument("what", choices=["arm", "surface"])
    ap.add_argument("file")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a parameter snippet")
    args = ap.parse_args(argv)
    d = _load(args.file)
    try:
        if args.what == "arm":
            missing = [k for k in ("r_WB", "q_WB", "r_WE") if k not in d]
            if missing:
                raise ValueError(f"missing keys {missing}")
            if "r_AE" in d:
                r_AE = d["r_AE"]
            elif all(k in d for k in ("t", "t_enc", "theta_enc")):
                from .kinematics import forward
                r_AE = forward(synchronise(d["t"], d["t_enc"], d["theta_enc"]))
            else:
                raise ValueError("need r_AE or (t, t_enc, theta_enc)")
            res = calibrate_arm(d["r_WB"], d["q_WB"], d["r_WE"], r_AE).as_dict()
        else:
            if "r_WT" not in d:
                raise ValueError("missing key r_WT")
            if "q_WT0" in d and "r_WT0" in d:
                r0, q0 = np.asarray(d["r_WT0"], dtype=float), np.asarray(d["q_WT0"], dtype=float)
            elif "q_obj" in d and "r_obj" in d:
                r0, q0 = average_pose(d["r_obj"], d["q_obj"])
            else:
                raise ValueError("need q_WT0 + r_WT0 or q_obj + r_obj")
            res = calibrate_surface(d["r_WT"], quat.to_matrix(quat.normalize(q0)), r0).as_dict()
    except ValueError as e:
        print(f"safemav calibrate {args.what}: {args.file}: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
