"""FCU sample time → graph time (safemav.mavlink.clock)."""
import numpy as np
import pytest

from safemav.mavlink.clock import FcuClock


def test_modes_receive_and_fcu():
    assert FcuClock("receive").stamp(1.0, 50.0) == 50.0
    assert FcuClock("fcu").stamp(1.0, 50.0) == 1.0
    with pytest.raises(ValueError):
        FcuClock("gps")


def test_offset_mode_removes_link_jitter():
    rng = np.random.default_rng(3)
    c = FcuClock("fcu_offset", window=400)
    fcu = np.arange(2000) * 0.0025 + 12.0
    rx = fcu + 100.0 + 0.002 + rng.exponential(0.003, size=fcu.size)     # delay >= 2 ms, jittery
    st = np.array([c.stamp(f, r) for f, r in zip(fcu, rx)])
    assert np.all(st <= rx + 1e-12)                                       # never later than reception
    late = st[200:] - fcu[200:]
    assert np.ptp(late) < 1e-3 and late.mean() == pytest.approx(100.002, abs=1e-3)
    assert np.all(np.diff(st[200:]) > 0.002)                              # 400 Hz spacing kept
    assert np.std(np.diff(st[200:])) < np.std(np.diff(rx[200:])) / 10


def test_offset_mode_resets_on_fcu_reboot_and_graph_clock_jump():
    c = FcuClock("fcu_offset")
    for k in range(100):
        c.stamp(5.0 + k * 0.0025, 0.5 + k * 0.0025)        # graph clock still 0.x (no /clock yet)
    # sim time starts at 1000 s: the stamps follow at once, not after the window forgets
    s = c.stamp(5.25, 1000.0)
    assert s == pytest.approx(1000.0) and c.resets == 1
    # FCU reboot: its clock restarts at 0
    s = c.stamp(0.0, 1000.3)
    assert s == pytest.approx(1000.3) and c.resets == 2
