"""Aerial-writing references (thesis 5.8): font, constant-acceleration profile, contact flags, eq 5.12."""
import math

import numpy as np
import pytest

from safemav.arm import writing as W
from safemav.common import quat


@pytest.fixture(scope="module")
def hello():
    p = W.WritingParams(text="Hello", height_m=0.08, v_max_mps=0.05, a_max_mps2=0.04)
    tr = W.WritingTrajectory(p)
    return tr, tr.sampled(0.004)


def _runs(mask):
    """(start, end) index pairs of the True runs of a boolean array."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.where(d == 1)[0], np.where(d == -1)[0]))


@pytest.mark.parametrize("text", ["RSS", "E=mc^2", "Hello"])
def test_path_passes_through_every_stroke_point(text):
    p = W.WritingParams(text=text)
    tr = W.WritingTrajectory(p)
    knots = np.array([tr.sample(t)[0] for t in tr.t_knots])
    for pts in W.stroke_points(tr.strokes):
        target = pts + np.array([0.0, 0.0, -p.press_depth_m])
        d = np.min(np.linalg.norm(knots[None, :, :] - target[:, None, :], axis=2), axis=1)
        # corners and stroke ends are piece boundaries: hit exactly; smooth joints are passed through
        smooth = d > 1e-9
        for q in target[smooth]:
            ts = np.linspace(0, tr.duration, 40001)
            near = min(np.linalg.norm(tr.sample(t)[0] - q) for t in ts[::8])
            assert near < 2e-3
        assert d[0] < 1e-9 and d[-1] < 1e-9


def test_drawn_samples_lie_on_the_glyphs(hello):
    tr, S = hello
    draw = S["contact"]
    for k, st in enumerate(tr.strokes):
        dense = np.concatenate([[pr.eval(s)[0] for s in np.linspace(0, pr.length, 400)] for pr in st])
        pts = S["r_TE"][draw & (S["stroke"] == k)]
        assert len(pts) > 0
        d = np.min(np.linalg.norm(pts[:, None, :2] - dense[None, :, :2], axis=2), axis=1)
        assert d.max() < 3e-4


def test_speed_and_acceleration_limits(hello):
    tr, S = hello
    p = tr.p
    speed = np.linalg.norm(S["v_TE"], axis=1)
    assert speed.max() <= p.v_max_mps * (1 + 1e-9)
    assert speed.max() > 0.5 * p.v_max_mps                       # the limit is used, not avoided
    assert np.linalg.norm(S["a_TE"], axis=1).max() <= p.a_max_mps2 * (1 + 1e-9)
    dt = np.diff(S["t"])[:, None]
    # the analytic velocity is the derivative of the position, and |Δv| ≤ a_max Δt everywhere
    v_fd = np.diff(S["r_TE"], axis=0) / dt
    v_mid = 0.5 * (S["v_TE"][1:] + S["v_TE"][:-1])
    assert np.max(np.linalg.norm(v_fd - v_mid, axis=1)) < 1e-3 * p.v_max_mps + 1e-6
    a_fd = np.linalg.norm(np.diff(S["v_TE"], axis=0) / dt, axis=1)
    assert a_fd.max() <= p.a_max_mps2 * (1 + 1e-6)


def test_contact_flags_approach_and_retract(hello):
    tr, S = hello
    p = tr.p
    ph, z = S["phase"], S["r_TE"][:, 2]
    runs = _runs(S["contact"])
    # corners stop but do not lift the pen: one contact run per stroke
    assert len(runs) == len(tr.strokes) == tr.n_contact_segments == 7      # H(3) e(1) l(1) l(1) o(1)
    assert np.allclose(z[S["contact"]], -p.press_depth_m)
    assert np.allclose(S["f_ref"][S["contact"]], p.k_s * p.press_depth_m)
    assert np.allclose(z[ph == W.TRAVEL], p.retract_height_m)
    assert np.all(S["f_ref"][ph == W.TRAVEL] == 0)
    for a, b in runs:
        assert ph[a - 1] == W.APPROACH and ph[b] == W.RETRACT
    # approach goes down, retract goes up, and the pen starts and ends retracted
    assert np.all(S["v_TE"][ph == W.APPROACH, 2] <= 1e-12)
    assert np.all(S["v_TE"][ph == W.RETRACT, 2] >= -1e-12)
    assert z[0] == pytest.approx(p.retract_height_m) and z[-1] == pytest.approx(p.retract_height_m)
    assert np.linalg.norm(S["v_TE"][0]) == 0 and np.linalg.norm(S["v_TE"][-1]) < 1e-9


def test_font_covers_the_thesis_texts_and_superscript():
    assert W.WritingTrajectory(W.WritingParams(text="RSS")).n_contact_segments == 4   # thesis: 4
    strokes = W.layout("E=mc^2", 0.1)
    two = W.stroke_points(strokes[-1:])[0]
    E = np.concatenate(W.stroke_points(strokes[:4]))
    assert two[:, 1].min() > 0.04 and np.ptp(two[:, 1]) < 0.07       # raised and smaller
    assert np.ptp(E[:, 1]) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="not in the stroke font"):
        W.layout("RSS?", 0.1)


def test_mav_references_eq_5_12():
    tr = W.WritingTrajectory(W.WritingParams(text="RSS"))
    S = tr.sampled(0.05)
    # a wall whose outward normal is -x_W (the MAV is at x < x_wall): T x along +y_W, y up, z = -x_W
    C_WT = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    r_WT = np.array([2.0, -0.5, 1.0])
    r_BE0 = np.array([0.05, -0.35, -0.1])                       # sideways mounted arm (to the right)
    q = W.facing_attitude(C_WT, r_BE0)
    arm_dir = quat.to_matrix(q) @ r_BE0
    assert arm_dir[0] / math.hypot(arm_dir[0], arm_dir[1]) == pytest.approx(1.0)   # into the wall
    ref = W.mav_references(S, C_WT, r_WT, q, r_BE0)
    assert np.allclose(ref["r_WB"] + quat.to_matrix(q) @ r_BE0, ref["r_WE"])
    assert np.allclose(ref["v_WB"], ref["v_WE"])                 # constant attitude: eq 5.12b
    assert np.allclose(ref["r_WE"][S["contact"], 0], r_WT[0] + tr.p.press_depth_m)
    w = np.array([0.0, 0.0, 0.2])
    ref2 = W.mav_references(S, C_WT, r_WT, q, r_BE0, w_B=w)
    assert np.allclose(ref2["v_WB"], ref2["v_WE"] - quat.to_matrix(q) @ np.cross(w, r_BE0))
