"""mission: landing — the Fig 3.10 state machine inside the mission life cycle (safemav.mission.landing)."""
import math

import numpy as np

from safemav.mission.core import MissionParams, VehicleView
from safemav.mission.landing import LandingFlight, estimate_from_msg
from safemav.tracking.landing import LandingParams

GRAPH = LandingParams(predict_to_now=True, t_prediction_s=0.0)     # as params/missions/landing.yaml


def _view(r, v=(0.0, 0.0, 0.0), armed=True):
    return VehicleView(np.asarray(r, float), np.asarray(v, float), 0.0, armed=armed, offboard=armed,
                       imu_rate_hz=400.0, battery_v=16.0)


def test_landing_mission_life_cycle_horizon_loss_and_disarm():
    p = MissionParams(mission="landing", start_delay_s=0.0, landing=GRAPH)
    m = LandingFlight(p)
    out = m.update(0.0, _view([0, 0, 0.3], armed=False))
    assert out.state == "Arming" and out.request_arm is True
    out = m.update(0.05, _view([0, 0, 0.3]))
    assert out.state == "TakeOff"
    # climb: the horizon rises at ż_TakeOffVelocity and stops at z_TakeOffHeight
    out = m.update(0.10, _view([0, 0, 0.3]))
    z = out.reference.r[:, 2]
    assert np.all(np.diff(z) >= -1e-12) and z.max() <= p.landing.z_takeoff_height_m + 1e-9 and z[-1] > z[0]
    out = m.update(0.2, _view([0, 0, 5.2]))
    assert out.state == "Waypoint"
    # the target seen: Follow; the horizon moves at the target's velocity from its present position
    v_T = np.array([3.0, 1.0, 0.0])
    est = estimate_from_msg(True, 0.25, [5.0, 0.0, 1.0], v_T, [0, 0, 0, 1], 0.0, 16)
    m.set_target(est)
    out = m.update(0.3, _view([0, 0, 5.2]))
    assert out.state == "Follow" and "detected" in out.reason
    ref = out.reference
    np.testing.assert_allclose(ref.r[0, :2], [5.0 + 3.0 * 0.05, 0.05], atol=1e-6)      # propagated to now
    np.testing.assert_allclose(np.diff(ref.r[:, :2], axis=0), np.tile(v_T[:2] * p.sample_dt_s, (len(ref.r) - 1, 1)))
    np.testing.assert_allclose(ref.v[:, :2], np.tile(v_T[:2], (len(ref.v), 1)))
    assert np.allclose(ref.r[:, 2], p.landing.z_takeoff_height_m)
    # no detection for longer than t_DetectionTimeOut: back to Waypoint (Fig 3.10)
    out = m.update(0.25 + p.landing.t_detection_timeout_s + 0.01, _view([5, 0, 5.2], v_T))
    assert out.state == "Waypoint" and "timeout" in out.reason
    # fresh again, right above it and as fast: Follow, LandP1 (descending horizon), LandP2, Landed
    t = 1.0
    m.set_target(estimate_from_msg(True, t, [8.0, 1.0, 1.0], v_T, [0, 0, 0, 1], 0.0, 16))
    out = m.update(t, _view([8.0, 1.0, 5.2], v_T))          # within the thresholds at once: through Follow
    assert out.state == "LandP1" and out.previous == "Follow" and "thresholds" in out.reason
    # both transitions of the tick are handed out, in order (the node publishes one message each)
    assert [(a, b, moved) for a, b, _, moved in out.transitions] == [("Waypoint", "Follow", True),
                                                                     ("Follow", "LandP1", True)]
    assert m.update(t + 0.01, _view([8.03, 1.01, 5.2], v_T)).transitions == []
    out = m.update(t + 0.02, _view([8.06, 1.02, 5.2], v_T))
    assert out.state == "LandP1"
    assert np.all(np.diff(out.reference.r[:, 2]) <= 1e-12) and out.reference.r[-1, 2] < out.reference.r[0, 2]
    out = m.update(t + 0.04, _view([8.12, 1.04, 3.4], v_T))
    assert out.state == "LandP2"
    out = m.update(t + 0.06, _view([8.18, 1.06, 1.3], v_T))      # 0.3 m above the pattern: <= 0.35 m
    assert out.state == "Landed" and out.request_arm is False
    # until disarmed: pushed down, no horizontal acceleration asked (the MAV's own velocity)
    assert out.reference.v[0, 2] < 0 and np.allclose(out.reference.v[0, :2], v_T[:2])
    out = m.update(t + 0.07, _view([8.2, 1.07, 1.3], [1.0, 0.5, 0.0]))
    assert np.allclose(out.reference.v[:, :2], [1.0, 0.5]) and np.allclose(out.reference.r[0, :2], [8.2, 1.07])
    out = m.update(t + 0.08, _view([8.24, 1.08, 1.3], v_T, armed=False))
    assert out.state == "Landed" and out.request_arm is None


def test_disarmed_in_flight_goes_idle_and_operator_land_leaves_the_state_machine():
    p = MissionParams(mission="landing", start_delay_s=0.0)
    m = LandingFlight(p)
    m.update(0.0, _view([0, 0, 0.3], armed=False))
    m.update(0.05, _view([0, 0, 0.3]))
    out = m.update(0.1, _view([0, 0, 1.0], armed=False))
    assert out.state == "Idle" and not m.flying
    m2 = LandingFlight(p)
    m2.update(0.0, _view([0, 0, 0.3], armed=False))
    m2.update(0.05, _view([0, 0, 0.3]))
    m2.update(0.1, _view([0, 0, 2.0]))
    ok, _ = m2.command(0.15, "land", view=_view([0, 0, 2.0]))
    assert ok and m2.state == "Land" and not m2.flying
    out = m2.update(0.2, _view([0, 0, 2.0]))
    assert out.state == "Land" and out.reference.r[-1, 2] < 2.0


def test_estimate_from_msg_without_a_detection():
    e = estimate_from_msg(False, 3.0, [0, 0, 0], [0, 0, 0], [0, 0, 0, 1], 1e9, 0)
    assert not e.valid and e.t_last_detection == -math.inf
