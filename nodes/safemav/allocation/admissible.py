"""Admissible control-input set V (thesis 4.6, eq 4.9, Fig 4.6-4.8).

V = union over the allowed direction patterns d of the zonotopes A(d) * box(d), with
box(d)_i = [f_min(d_i), f_max(d_i)] (a failed motor has f_min = f_max = 0).  Each zonotope is
handled exactly through its H-representation (every facet normal of a 4-D zonotope is
orthogonal to three of its generators); the volume of the union (agility metric) is a seeded
Monte-Carlo estimate with its standard error, the volume of a single zonotope is exact.

Cases (thesis 4.6, motor #1 failed): 1 ``all_bidirectional`` (motors #2..#6 reversible),
2 ``opposite_bidirectional`` (only motor #4 reversible), 3 ``positive_only``; the same three
are also computed for the healthy vehicle (case 2 = motor #4 reversible).

``python -m safemav.allocation.admissible --out DIR`` writes fig_4_6.png (cut Mz = 0),
fig_4_7.png (cut T = m g), fig_4_8.png (cut Mz = 0 and T = m g) and admissible.json.
"""
from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from safemav.common import vehicle as veh
from safemav.common.vehicle import G, N_MOTORS, Vehicle

CASES = ("all_bidirectional", "opposite_bidirectional", "positive_only")


@dataclass
class Zonotope:
    pattern: int
    c: np.ndarray        # (4,) centre
    G: np.ndarray        # (4, m) half-width generators (zero ones dropped)
    N: np.ndarray        # (k, 4) unit facet normals (one per +/- pair)
    h: np.ndarray        # (k,) |N (x - c)| <= h

    def volume(self) -> float:
        """Exact: 2^4 * sum over 4-subsets of |det| (half-width generators)."""
        m = self.G.shape[1]
        return float(sum(abs(np.linalg.det(self.G[:, list(s)])) for s in itertools.combinations(range(m), 4)) * 16.0)


def _normal(g3: np.ndarray) -> np.ndarray | None:
    """Unit vector orthogonal to the three columns of g3 (4x3), None if they are dependent."""
    n = np.array([(-1) ** k * np.linalg.det(np.delete(g3, k, axis=0)) for k in range(4)])
    s = np.linalg.norm(n)
    return None if s < 1e-12 else n / s


def zonotope(A: np.ndarray, lo: np.ndarray, hi: np.ndarray, pattern: int = 0) -> Zonotope:
    c = A @ (0.5 * (lo + hi))
    half = 0.5 * (hi - lo)
    keep = half > 0
    Gm = A[:, keep] * half[keep][None, :]
    normals = []
    for s in itertools.combinations(range(Gm.shape[1]), 3):
        n = _normal(Gm[:, list(s)])
        if n is None:
            continue
        if n[np.argmax(np.abs(n))] < 0:
            n = -n
        if not any(np.allclose(n, q, atol=1e-10) for q in normals):
            normals.append(n)
    N = np.array(normals).reshape(-1, 4)
    h = np.abs(N @ Gm).sum(axis=1)
    return Zonotope(pattern, c, Gm, N, h)


def case_masks(case: str, failed: int | None) -> np.ndarray:
    """Which motors may reverse in a case (thesis 4.6); failed is the 0-based failed motor."""
    if case == "all_bidirectional":
        rev = np.ones(N_MOTORS, dtype=bool)
    elif case == "opposite_bidirectional":
        rev = np.zeros(N_MOTORS, dtype=bool)
        rev[veh.opposite_motor(0 if failed is None else failed)] = True
    elif case == "positive_only":
        rev = np.zeros(N_MOTORS, dtype=bool)
    else:
        raise ValueError(f"unknown case {case!r}")
    if failed is not None:
        rev[failed] = False
    return rev


def zonotopes(vehicle: Vehicle, case: str, failed: int | None = None) -> list[Zonotope]:
    prop = vehicle.propulsion
    rev = case_masks(case, failed)
    out = []
    for p in range(1 << N_MOTORS):
        d = np.array([(p >> i) & 1 for i in range(N_MOTORS)], dtype=bool)
        if np.any(d & ~rev):
            continue
        A = veh.allocation_matrix(vehicle.arm_length_m, prop, d)
        lo, hi = prop.bounds(d)
        if failed is not None:
            lo[failed] = hi[failed] = 0.0
        out.append(zonotope(A, lo, hi, p))
    return out


def _stack(zs: list[Zonotope]):
    k = max(z.N.shape[0] for z in zs)
    Ns = np.zeros((len(zs), k, 4))
    hs = np.full((len(zs), k), np.inf)
    cs = np.zeros((len(zs), 4))
    for j, z in enumerate(zs):
        Ns[j, :z.N.shape[0]] = z.N
        hs[j, :z.N.shape[0]] = z.h
        cs[j] = z.c
    return Ns, hs, cs


@njit(cache=True)
def _inside_union(X, Ns, hs, cs, tol):
    n = X.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for a in range(n):
        for z in range(Ns.shape[0]):
            ok = True
            for k in range(Ns.shape[1]):
                if hs[z, k] == np.inf:
                    break
                t = 0.0
                for q in range(4):
                    t += Ns[z, k, q] * (X[a, q] - cs[z, q])
                if abs(t) > hs[z, k] + tol:
                    ok = False
                    break
            if ok:
                out[a] = True
                break
    return out


def inside(X: np.ndarray, zs: list[Zonotope], tol: float = 1e-9) -> np.ndarray:
    """Membership of points X (n, 4) in the union."""
    Ns, hs, cs = _stack(zs)
    return _inside_union(np.ascontiguousarray(X, dtype=float), Ns, hs, cs, tol)


def bounding_box(zs: list[Zonotope]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.min([z.c - np.abs(z.G).sum(axis=1) for z in zs], axis=0)
    hi = np.max([z.c + np.abs(z.G).sum(axis=1) for z in zs], axis=0)
    return lo, hi


def volume_mc(zs: list[Zonotope], n: int = 400_000, seed: int = 0, fixed: dict | None = None):
    """Monte-Carlo volume of the union (or of a cut: fixed = {axis: value}).  Returns (vol, stderr)."""
    lo, hi = bounding_box(zs)
    free = [k for k in range(4) if not fixed or k not in fixed]
    rng = np.random.default_rng(seed)
    X = np.empty((n, 4))
    for k in range(4):
        X[:, k] = fixed[k] if fixed and k in fixed else rng.uniform(lo[k], hi[k], n)
    hit = inside(X, zs, tol=0.0)
    box = float(np.prod([hi[k] - lo[k] for k in free]))
    p = hit.mean()
    return box * p, box * np.sqrt(p * (1 - p) / n)


def depth(u: np.ndarray, z: Zonotope, scale: np.ndarray) -> float:
    """Signed distance of u to the boundary of z in coordinates x / scale (> 0 inside)."""
    Ns = z.N * scale[None, :]            # normals in scaled coordinates
    nn = np.linalg.norm(Ns, axis=1)
    return float(np.min((z.h - np.abs(z.N @ (u - z.c))) / nn))


def hover_status(vehicle: Vehicle, zs: list[Zonotope], scale: np.ndarray, tol: float = 1e-7,
                 n_dirs: int = 4000, seed: int = 0) -> dict:
    """Interior / boundary / outside of u_hover = [0, 0, 0, m g] in the union V.

    The union is a neighbourhood of u iff the feasible-direction cones of the pieces that contain
    u cover every direction.  We test 2n_dirs random directions (scaled coordinates x / scale),
    the axes and every facet normal of those pieces; ``margin`` = min over directions of the
    largest step inside V (scaled units), so margin > 0 <=> interior (up to the sampling), and a
    direction with zero step is a boundary certificate (its outward direction is reported).
    """
    u = np.array([0.0, 0.0, 0.0, vehicle.mass_kg * G])
    ds = np.array([depth(u, z, scale) for z in zs])
    containing = [z for z, d in zip(zs, ds) if d >= -tol]
    res = {"single_piece_depth_scaled": float(ds.max())}
    if not containing:
        res.update(status="outside", margin_scaled=0.0)
        return res
    rng = np.random.default_rng(seed)
    D = rng.normal(size=(n_dirs, 4))
    D = np.vstack([D, -D, np.eye(4), -np.eye(4)] + [z.N / scale[None, :] for z in containing]
                  + [-z.N / scale[None, :] for z in containing])
    D /= np.linalg.norm(D, axis=1)[:, None]          # unit in scaled coordinates
    Draw = D * scale[None, :]                         # the same directions in raw units
    reach = np.zeros(len(D))
    for z in containing:                              # ray lengths, vectorised over directions
        nv = Draw @ z.N.T                             # (n_dirs, k)
        s_in = z.h - z.N @ (u - z.c)                  # room in +N direction
        s_out = z.h + z.N @ (u - z.c)                 # room in -N direction
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(nv > 1e-12, s_in[None, :] / nv, np.where(nv < -1e-12, s_out[None, :] / -nv, np.inf))
        reach = np.maximum(reach, np.maximum(t.min(axis=1), 0.0))
    j = int(np.argmin(reach))
    best, worst_dir = float(reach[j]), D[j]
    res["margin_scaled"] = float(best)
    res["tightest_direction_scaled"] = worst_dir.tolist()
    res["status"] = "interior" if best > 1e-6 else "boundary"
    return res


def analyse(vehicle: Vehicle | None = None, n_mc: int = 200_000, failed_cases=(None, 0)) -> dict:
    vehicle = vehicle or Vehicle()
    prop = vehicle.propulsion
    l = vehicle.arm_length_m
    # scale: half-ranges of the healthy positive-thrust set per axis
    z0 = zonotopes(vehicle, "positive_only")[0]
    scale = np.abs(z0.G).sum(axis=1)
    out = {"vehicle": {"mass_kg": vehicle.mass_kg, "arm_length_m": l, "f_max_pos": prop.f_max_pos,
                       "f_min_neg": prop.f_min_neg, "k_M_pos": prop.k_M_pos, "k_M_neg": prop.k_M_neg},
           "scale": scale.tolist(), "cases": {}}
    mg = vehicle.mass_kg * G
    for failed in failed_cases:
        for case in CASES:
            zs = zonotopes(vehicle, case, failed)
            vol, se = volume_mc(zs, n_mc, seed=1)
            a1, s1 = volume_mc(zs, n_mc, seed=2, fixed={2: 0.0})
            a2, s2 = volume_mc(zs, n_mc, seed=3, fixed={3: mg})
            a3, s3 = volume_mc(zs, n_mc, seed=4, fixed={2: 0.0, 3: mg})
            key = f"{'healthy' if failed is None else f'motor{failed + 1}_failed'}/{case}"
            out["cases"][key] = {
                "n_patterns": len(zs), "volume": vol, "volume_stderr": se,
                "volume_exact_if_single": zs[0].volume() if len(zs) == 1 else None,
                "cut_Mz0_volume": a1, "cut_Mz0_stderr": s1, "cut_Tmg_volume": a2, "cut_Tmg_stderr": s2,
                "cut_Mz0_Tmg_area": a3, "cut_Mz0_Tmg_stderr": s3,
                "hover": hover_status(vehicle, zs, scale)}
    return out


# ---------------------------------------------------------------- plotting (Fig 4.6-4.8)

def _cut_pieces(zs: list[Zonotope], fixed: dict):
    """Vertices of each zonotope cut by the affine subspace 'fixed' (in the free coordinates)."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection
    free = [k for k in range(4) if k not in fixed]
    pieces = []
    for z in zs:
        # |N (x - c)| <= h  ->  A_f x_f <= b
        Nf = z.N[:, free]
        off = z.N @ (np.array([fixed.get(k, 0.0) for k in range(4)]) - z.c)
        A = np.vstack([Nf, -Nf])
        b = np.r_[z.h - off, z.h + off]
        norms = np.linalg.norm(A, axis=1)
        good = norms > 1e-12
        A, b, norms = A[good], b[good], norms[good]
        res = linprog(np.r_[np.zeros(len(free)), -1.0], A_ub=np.c_[A, norms], b_ub=b,
                      bounds=[(None, None)] * len(free) + [(0, None)], method="highs")
        if not res.success or res.x[-1] < 1e-9:
            continue
        hs = HalfspaceIntersection(np.c_[A, -b], res.x[:-1])
        pts = hs.intersections
        if len(free) == 2:
            hull = ConvexHull(pts)
            pieces.append(pts[hull.vertices])
        else:
            pieces.append((pts, ConvexHull(pts).simplices))
    return pieces


def plot(vehicle: Vehicle, out_dir: Path, failed: int = 0) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    mg = vehicle.mass_kg * G
    titles = {"all_bidirectional": "bidirectional: all working motors",
              "opposite_bidirectional": "bidirectional: opposite motor only",
              "positive_only": "bidirectional off"}
    files = []
    specs = [("fig_4_6.png", {2: 0.0}, ("Mx [N m]", "My [N m]", "T [N]"), np.array([0.0, 0.0, mg])),
             ("fig_4_7.png", {3: mg}, ("Mx [N m]", "My [N m]", "Mz [N m]"), np.zeros(3)),
             ("fig_4_8.png", {2: 0.0, 3: mg}, ("Mx [N m]", "My [N m]"), np.zeros(2))]
    for fname, fixed, labels, star in specs:
        fig = plt.figure(figsize=(15, 5))
        for j, case in enumerate(CASES):
            zs = zonotopes(vehicle, case, failed)
            pieces = _cut_pieces(zs, fixed)
            if len(labels) == 2:
                ax = fig.add_subplot(1, 3, j + 1)
                for P in pieces:
                    ax.fill(P[:, 0], P[:, 1], color="tab:blue", alpha=0.25, lw=0.3, ec="tab:blue")
                ax.plot(*star, "r*", ms=14)
                ax.set_aspect("equal")
            else:
                ax = fig.add_subplot(1, 3, j + 1, projection="3d")
                for pts, simp in pieces:
                    ax.add_collection3d(Poly3DCollection(pts[simp], alpha=0.08, facecolor="tab:blue",
                                                         edgecolor="none"))
                allp = np.vstack([p for p, _ in pieces]) if pieces else np.zeros((1, 3))
                for k, setlim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
                    setlim(allp[:, k].min(), allp[:, k].max())
                ax.scatter(*star, c="r", marker="*", s=150)
                ax.set_zlabel(labels[2])
            ax.set_xlabel(labels[0])
            ax.set_ylabel(labels[1])
            ax.set_title(f"{titles[case]} ({len(pieces)} pieces)", fontsize=9)
        cut = ", ".join(("Mx", "My", "Mz", "T")[k] + f" = {v:.2f}" for k, v in fixed.items())
        fig.suptitle(f"admissible set V, motor #{failed + 1} failed, cut {cut}")
        p = out_dir / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(str(p))
    return files


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="safemav.allocation.admissible", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--samples", type=int, default=200_000, help="Monte-Carlo samples per volume")
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    v = Vehicle()
    res = analyse(v, a.samples)
    if not a.no_plots:
        res["plots"] = plot(v, out)
    (out / "admissible.json").write_text(json.dumps(res, indent=2))
    for k, c in res["cases"].items():
        print(f"{k:40s} patterns {c['n_patterns']:2d}  vol {c['volume']:.4g} +- {c['volume_stderr']:.2g}  "
              f"hover {c['hover']['status']} (margin {c['hover']['margin_scaled']:.3g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
