"""Visual error of aerial writing (safemav_tools.eval_writing): raster + 2-D ICP + nearest neighbour."""
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from safemav_tools.eval_writing import icp_2d, visual_error  # noqa: E402

from safemav.arm import writing as W  # noqa: E402


def plan_points(text="RSS", h=0.1):
    tr = W.WritingTrajectory(W.WritingParams(text=text, height_m=h, v_max_mps=0.1, a_max_mps2=0.05))
    S = tr.sampled(0.01)
    c = S["contact"]
    xy = S["r_TE"][c, :2]
    brk = np.concatenate([[True], ~c[:-1]])[c]
    return xy, brk


def test_icp_recovers_a_rigid_transform():
    xy, _ = plan_points()
    a = math.radians(3.0)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    moved = (xy - xy.mean(axis=0)) @ R.T + xy.mean(axis=0) + [0.004, -0.003]
    Ri, ti, reg = icp_2d(moved, xy)
    assert np.abs(reg - xy).max() < 2e-4


def test_visual_error_is_offset_free_and_sees_a_wobble():
    xy, brk = plan_points()
    v0 = visual_error(xy, brk, xy + [0.006, 0.004], brk)          # a shifted but perfect trace
    assert v0["visual_mean_mm"] < 0.5 and v0["visual_coverage"] > 0.95
    assert v0["visual_unregistered_mean_mm"] > 4.0
    rng = np.random.default_rng(0)
    wob = xy + 0.004 * np.sin(np.arange(len(xy)) / 7.0)[:, None] * [0.0, 1.0] + rng.normal(0, 3e-4, xy.shape)
    v1 = visual_error(xy, brk, wob, brk)
    assert 0.8 < v1["visual_mean_mm"] < 4.0 and v1["visual_max_mm"] > 3.0
    half = np.arange(len(xy)) < len(xy) // 2                        # half the text not written
    v2 = visual_error(xy, brk, xy[half], brk[half])
    assert v2["visual_coverage"] < 0.7
