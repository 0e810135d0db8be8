"""Writing sequence (safemav.arm.sequence): approach → dwell → write → dwell → retreat → done."""
import numpy as np

from safemav.arm import sequence as SQ
from safemav.arm import writing as W
from safemav.arm.node import _C_WT_WALL

R_BE0 = np.array([0.42, 0.0, -0.08])


def make(text="=", **kw):
    wp = W.WritingParams(text=text, v_max_mps=0.15, a_max_mps2=0.05)
    return SQ.WritingSequence(wp, _C_WT_WALL, [1.0, 0.0, 1.5], R_BE0, SQ.SequenceParams(**kw))


def test_contact_frame_is_right_handed_and_reads_left_to_right_from_the_mav():
    assert np.linalg.det(_C_WT_WALL) == 1.0
    assert np.allclose(_C_WT_WALL[:, 2], [-1, 0, 0]) and np.allclose(_C_WT_WALL[:, 1], [0, 0, 1])
    seq = make("RSS")
    # the first letter is to the MAV's left (+y_W) of the last one
    y = seq.R["r_WE"][:, 1]
    assert y[: len(y) // 10].mean() > y[-len(y) // 10:].mean()


def test_timeline_continuity_and_flags():
    seq = make()
    assert seq.state(0.0) == SQ.IDLE
    r_h = np.array([0.0, 0.0, 1.5])
    seq.start(10.0, r_h)
    t = np.arange(10.0, seq.knots[-1] + 1.0, 0.01)
    h = seq.reference(t)
    # continuous MAV reference (no jumps between phases), starting and ending at the hover point
    assert np.max(np.linalg.norm(np.diff(h.r_B, axis=0), axis=1)) < 0.01
    assert np.allclose(h.r_B[0], r_h) and np.allclose(h.r_B[-1], r_h)
    states = [seq.state(x) for x in t]
    assert [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]] == \
        [SQ.APPROACH, SQ.DWELL_IN, SQ.WRITE, SQ.DWELL_OUT, SQ.RETREAT, SQ.DONE]
    # end effector tracked only near the wall, contact only while writing, force only with the pen down
    st = np.array(states)
    assert np.all(h.track_E[st == SQ.APPROACH] == 0) and np.all(h.track_E[st == SQ.WRITE] == 1)
    assert h.contact[st == SQ.WRITE].any() and not h.contact[st != SQ.WRITE].any()
    assert np.allclose(h.f[h.contact], 42.95 * 0.005, rtol=1e-3)
    # eq 5.12 holds in the writing phase: r_WB = r_WE - C_WB r_BE0 (level, facing the wall)
    w = st == SQ.WRITE
    assert np.allclose(h.r_B[w], h.r_E[w] - R_BE0, atol=1e-9)
    # the pen plane: in contact the reference end effector is press_depth into the wall (x_W = 1)
    assert np.allclose(h.r_E[h.contact, 0], 1.005, atol=1e-4)


def test_centred_text():
    strokes = SQ.centred_strokes("Hello", 0.2, 0.2)
    pts = np.vstack([[pr.eval(s)[0] for s in np.linspace(0, pr.length, 5)] for st in strokes for pr in st])
    assert np.allclose(0.5 * (pts.min(axis=0) + pts.max(axis=0))[:2], 0.0, atol=1e-3)
