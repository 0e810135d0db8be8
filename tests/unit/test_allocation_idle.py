"""Healthy-flight idle thrust (allocation node option): no motor is commanded below it."""
import numpy as np

from safemav.allocation.core import Allocator
from safemav.allocation.params import AllocationNodeParams, with_idle
from safemav.common import params as P


def test_idle_thrust_bounds_every_motor_and_default_is_the_thesis_range():
    p = P.build(AllocationNodeParams, {"healthy_bidirectional": (False, "t")})
    assert with_idle(p) is p                                   # default 0 N: Table 4.2's f_min = 0
    pi = P.build(AllocationNodeParams, {"healthy_bidirectional": (False, "t"), "idle_thrust_n": (0.4, "t")})
    al = Allocator(with_idle(pi))
    rng = np.random.default_rng(3)
    for k in range(300):
        u = np.array([rng.normal(0, 0.6), rng.normal(0, 0.6), rng.normal(0, 0.1), rng.uniform(3, 40)])
        f = al.allocate(u, 0.01 * k).f
        assert np.all(f >= 0.4 - 1e-9) and np.all(f <= 7.5 + 1e-9)
