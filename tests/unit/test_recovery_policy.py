"""Failure reconfiguration policy (safemav.recovery.policy): reduced box, stages, core reconfiguration."""
import math

import numpy as np
import pytest

from safemav.allocation.core import AllocationParams, Allocator
from safemav.common import params as P
from safemav.common import quat
from safemav.nmpc.params import NmpcWeights
from safemav.recovery.policy import RecoveryParams, RecoveryPolicy, apply_allocation, reduced_box



def vehicle():
    from safemav.sim.schema import SimConfig
    return P.load(SimConfig, ["params/vehicles/hex_bidir.yaml"], "sim").vehicle


@pytest.mark.parametrize("motor", [0, 1, 2])
def test_reduced_box_corners_are_producible(motor):
    v = vehicle()
    mg = v.hover_thrust_n
    failed = np.zeros(6, bool)
    failed[motor] = True
    lo_r, hi_r, info = reduced_box(v, failed, "reverse_opposite", 0.1, (13.0, 25.0), 1.0)
    lo_d, hi_d, _ = reduced_box(v, failed, "drop_yaw", 0.1, (13.0, 25.0), 1.0)
    # reversing the opposite motor enlarges the admissible set (thesis Fig 4.6-4.8)
    assert hi_r[0] > hi_d[0] > 0.1
    # every roll/pitch/thrust corner is produced exactly by the allocation with the motor failed
    al = Allocator(AllocationParams(vehicle=v, failure_strategy="reverse_opposite", weights=(10.0, 10.0, 1e-6, 10.0)))
    al.set_failed(motor)
    for sx in (-1, 1):
        for sy in (-1, 1):
            for t in (lo_r[3], hi_r[3]):
                u = np.array([sx * hi_r[0] * 0.999, sy * hi_r[0] * 0.999, 0.0, t])
                F, cost, err = al.solve_all(u)
                k = int(np.argmin(cost))
                ua = al._As[k] @ F[k]
                assert np.allclose(ua[[0, 1, 3]], u[[0, 1, 3]], atol=2e-3), (u, ua)
                assert F[k][motor] == 0.0
    # 5 % beyond the limit some corner is not producible
    a = hi_r[0] * 1.05
    worst = 0.0
    for sx in (-1, 1):
        for sy in (-1, 1):
            for t in (lo_r[3], hi_r[3]):
                u = np.array([sx * a, sy * a, 0.0, t])
                F, cost, err = al.solve_all(u)
                k = int(np.argmin(cost))
                worst = max(worst, float(np.max(np.abs((al._As[k] @ F[k] - u)[[0, 1, 3]]))))
    assert worst > 1e-3
    assert info["thrust"] == [13.0, 25.0] and lo_r[3] < mg < hi_r[3]


def _policy(**kw):
    v = vehicle()
    rp = P.build(RecoveryParams, {k: (val, "test") for k, val in kw.items()})
    w = NmpcWeights()
    return RecoveryPolicy(rp, v, w, ([-0.8, -0.8, -0.1, 8.0], [0.8, 0.8, 0.1, 36.0]), (10.0, 10.0, 1.0, 1.0), 0.1)


def test_stages_and_configurations():
    pol = _policy(stabilise_min_s=0.3, stabilise_max_s=1.5)
    assert pol.stage == "healthy"
    nm, al = pol.on_failure(0, 10.0)
    assert pol.stage == "stabilise"
    assert al.strategy == "drop_yaw" and nm.weights.q_q[2] == 0.0
    assert nm.u_min[2] >= -0.1 and nm.u_max[2] <= 0.1          # yaw moment never wider than healthy
    assert nm.u_max[0] > 0.8                                   # roll/pitch authority of the five motors
    assert pol.on_failure(0, 10.01) is None                    # same motor twice: nothing new
    level = quat.IDENTITY
    assert pol.update(10.1, [0.0, 0.0, 0.0], level) is None    # before stabilise_min_s
    tilted = quat.from_euler(0.5, 0.0, 0.0)
    assert pol.update(10.5, [0.0, 0.0, 0.0], tilted) is None   # still tilted
    assert pol.update(10.5, [2.0, 0.0, 0.0], level) is None    # still rotating
    nm2, al2 = pol.update(10.5, [0.1, 0.0, 3.0], level)        # calm (yaw rate does not count)
    assert pol.stage == "recover"
    assert al2.strategy == "reverse_opposite" and al2.t_hyst_s == pol.p.t_hyst_post_s
    assert nm2.weights.q_q[2] == pol.p.q_q_recover[2] > 0
    assert pol.update(11.0, [5.0, 5.0, 0.0], tilted) is None   # stays in recover


def test_stabilise_ends_at_max_time_and_disabled_policy():
    pol = _policy(stabilise_min_s=0.2, stabilise_max_s=0.6)
    pol.on_failure(3, 0.0)
    assert pol.update(0.59, [3.0, 0.0, 0.0], quat.IDENTITY) is None
    assert pol.update(0.61, [3.0, 0.0, 0.0], quat.IDENTITY) is not None and pol.stage == "recover"
    off = _policy(enabled=False)
    assert off.on_failure(0, 1.0) is None and off.stage == "healthy"


def test_apply_allocation_keeps_failure_and_direction_state():
    v = vehicle()
    al = Allocator(AllocationParams(vehicle=v, failure_strategy="reverse_opposite"))
    al.set_failed(0)
    pol = _policy()
    _, cfg = pol.on_failure(0, 0.0)
    apply_allocation(al, cfg)
    assert al.failed[0] and al.effective_strategy == "drop_yaw"
    assert not al.allowed_patterns.any() or set(al.allowed_patterns) == {0}
    mg = v.hover_thrust_n
    r = al.allocate([0.0, 0.0, 0.1, mg], 0.0)                  # +Mz would need motor 4 reversed
    assert r.f[0] == 0.0 and np.all(r.f >= 0.0)
    _, cfg2 = pol.update(1.0, [0.0, 0.0, 0.0], quat.IDENTITY)
    apply_allocation(al, cfg2)
    assert al.effective_strategy == "reverse_opposite" and al.failed[0]
    assert math.isclose(al.params.vehicle.propulsion.t_hyst_s, pol.p.t_hyst_post_s)
    assert tuple(al.params.weights) == tuple(pol.p.alloc_weights_post)
    r = al.allocate([0.0, 0.0, 0.1, mg], 2.0)
    assert r.f[3] < 0.0 and r.reversed[3]                      # now the opposite motor reverses
