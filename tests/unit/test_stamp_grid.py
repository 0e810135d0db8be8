"""Controllers tick on multiples of their period of the state's stamps (safemav.common.grid)."""
import pytest

from safemav.common.grid import StampGrid


def test_ticks_on_the_sample_that_crosses_each_multiple():
    g = StampGrid(0.01)
    stamps = [round(0.01 * k + off, 6) for k in range(10) for off in (0.003, 0.005, 0.008, 0.010)]  # the 400 Hz IMU
    ticks = [t for t in stamps if g.due(t)]
    assert ticks == pytest.approx([0.01 * k for k in range(1, 11)])   # the sample at each tick's end


def test_microsecond_quantisation_is_tolerated_and_a_clock_jump_restarts_the_grid():
    g = StampGrid(0.02)
    assert g.due(1.0) and not g.due(1.01) and g.due(1.019_999) and not g.jumped
    assert g.due(0.5) and g.jumped and g.jumps == 1  # replay / reset: back to an earlier time
    assert not g.due(0.51) and g.due(0.52)
    with pytest.raises(ValueError):
        StampGrid(0.0)
