"""Long runs keep the sensor phase.  The lockstep simulator releases a 10 ms control tick when a
setpoint computed from the IMU sample at the tick's end arrives; the 400 Hz samples sit 3, 5, 8 and
10 ms into each tick.  Accumulated rounding (t += dt on the plant, next += 1/rate on the schedule)
once slipped the last sample into the next tick after ~347 s: every setpoint was then 'stale' and the
AABM run crawled at one tick per lockstep timeout."""
import numpy as np

from safemav.sim.core import Periodic, Plant


def test_plant_time_is_exact_after_many_steps():
    p = Plant(seed=1)
    p.set_state(r_WB=[0.0, 0.0, 2.0], on_ground=False)
    n = 0
    for _ in range(50):                     # 500 s of 1 ms steps, in chunks of 10 000
        p.step_n(0.001, np.zeros(6), 10_000)
        n += 10_000
    assert abs(p.t - n * 0.001) < 1e-12


def test_the_400_hz_samples_keep_their_place_in_the_10_ms_tick_for_an_hour():
    clk = Periodic(400.0, 0.0)
    offsets = set()
    for k in range(1, 3_600_001):           # one hour of 1 ms plant steps, times as the plant keeps them
        t = k * 0.001
        if clk.due(t) and k > 10:           # (the very first sample is taken at the first step)
            offsets.add(k % 10)
    assert offsets == {3, 5, 8, 0}          # 3, 5, 8 and 10 ms into every tick, to the end


def test_periodic_restarts_after_falling_behind():
    clk = Periodic(100.0, 0.0)
    assert clk.due(0.0) and not clk.due(0.005) and clk.due(0.01)
    assert clk.due(0.5)                     # a long gap: due once, then on the new phase
    assert not clk.due(0.505) and clk.due(0.51)
