"""Admissible control-input set (thesis 4.6, eq 4.9, Fig 4.6-4.8)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from safemav.allocation import admissible as adm
from safemav.allocation.core import AllocationParams, Allocator
from safemav.common.vehicle import G, Vehicle

V = Vehicle()
SCALE = np.abs(adm.zonotopes(V, "positive_only")[0].G).sum(axis=1)


@pytest.mark.parametrize("case,expected", [("all_bidirectional", "interior"),
                                           ("opposite_bidirectional", "interior"),
                                           ("positive_only", "boundary")])
def test_hover_interior_or_boundary_motor1_failed(case, expected):
    """Thesis 4.6: with motor #1 failed, hover is interior in cases 1 and 2, on the boundary in 3."""
    st = adm.hover_status(V, adm.zonotopes(V, case, failed=0), SCALE)
    assert st["status"] == expected
    if expected == "interior":
        assert st["margin_scaled"] > 0.1
    else:
        assert st["margin_scaled"] < 1e-9
        # the blocked direction really is infeasible for the allocator: pushing hover along it
        # leaves a residual (positive thrust only, motor 1 failed)
        al = Allocator(AllocationParams(allow_reversal=False))
        al.set_failed(0)
        d = np.array(st["tightest_direction_scaled"]) * SCALE
        u = np.array([0, 0, 0, V.mass_kg * G]) + 0.02 * d / np.linalg.norm(d / SCALE)
        F, cost, err = al.solve_all(u)
        A = al._As[0]
        assert np.abs(A @ F[0] - u).max() > 1e-4


def test_hover_interior_healthy():
    for case in adm.CASES:
        assert adm.hover_status(V, adm.zonotopes(V, case), SCALE)["status"] == "interior"


def test_membership_matches_allocator_and_volumes():
    """A point is in V iff the allocator (same patterns, yaw not dropped) reaches it exactly."""
    rng = np.random.default_rng(0)
    zs = adm.zonotopes(V, "opposite_bidirectional", failed=0)
    al = Allocator(AllocationParams(failure_strategy="reverse_opposite", lam=1e-9))
    al.set_failed(0)
    lo, hi = adm.bounding_box(zs)
    X = rng.uniform(lo, hi, (300, 4))
    inside = adm.inside(X, zs)
    agree = 0
    for x, ins in zip(X, inside):
        F, cost, err = al.solve_all(x)
        reach = np.min(np.abs(np.einsum("pij,pj->pi", al._As, F) - x).max(axis=1)[al._allowed]) < 1e-4
        agree += reach == ins
    assert agree >= 297              # a few points within 1e-4 of the boundary may disagree
    assert 20 < inside.sum() < 280
    # exact volume of a single zonotope vs Monte Carlo; bidirectional motors enlarge V
    z1 = adm.zonotopes(V, "positive_only", failed=0)
    vol_mc, se = adm.volume_mc(z1, 60_000, seed=3)
    assert abs(vol_mc - z1[0].volume()) < 4 * se
    v2, _ = adm.volume_mc(zs, 60_000, seed=4)
    v1, _ = adm.volume_mc(adm.zonotopes(V, "all_bidirectional", failed=0), 60_000, seed=5)
    assert v1 > v2 > 1.5 * vol_mc


def test_main_writes_json(tmp_path):
    assert adm.main(["--out", str(tmp_path), "--samples", "5000", "--no-plots"]) == 0
    d = json.loads((tmp_path / "admissible.json").read_text())
    assert d["cases"]["motor1_failed/positive_only"]["hover"]["status"] == "boundary"
    assert d["cases"]["motor1_failed/opposite_bidirectional"]["hover"]["status"] == "interior"
    assert len(d["cases"]) == 6
