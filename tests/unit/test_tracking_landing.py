"""Landing mission core (Fig 3.9, Fig 3.10, Table 3.2) and the closed-loop landing on the pattern."""

import numpy as np
import pytest

from safemav.tracking.core import TargetEstimate
from safemav.tracking.landing import LandingMission, LandingParams, MavState
from safemav.tracking.sim import run_landing


def _est(t, r, v, detected=True, t_last=None):
    return TargetEstimate(valid=True, t=t, r_WT=np.array(r, float), v_WT=np.array(v, float),
                          t_last_detection=t if detected else t_last, mode="track")


def test_state_machine_follows_fig_3_10_including_detection_loss():
    p = LandingParams()
    m = LandingMission(p)
    dt = 0.01
    r = np.array([3.0, 2.0, 0.45])          # on the 45 cm box
    v = np.zeros(3)
    # Idle -> TakeOff on the first valid state; invalid states keep it idle and disarmed
    mode, ref = m.update(0.0, MavState(False, r, v), None)
    assert mode == "Idle" and not ref.armed
    t = 0.0
    mode, ref = m.update(t, MavState(True, r, v), None)
    assert mode == "TakeOff" and ref.armed
    # climb at the take-off velocity
    zs = []
    while m.mode == "TakeOff" and t < 30:
        t += dt
        mode, ref = m.update(t, MavState(True, r, v), None)
        zs.append(ref.r_W[2])
        r = r + (ref.r_W - r) * 0.2      # the MAV follows its reference
    assert m.mode == "Waypoint"
    assert abs((zs[100] - zs[0]) / (100 * dt) - p.zdot_takeoff_mps) < 0.05
    assert abs(ref.r_W[2] - p.z_takeoff_height_m) < 1e-9 or m.mode == "Waypoint"
    # Waypoint: go to the cross point with zero velocity
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), None)
    assert mode == "Waypoint" and np.allclose(ref.r_W, [0, 0, p.z_takeoff_height_m]) and np.allclose(ref.v_W, 0)
    # target detected -> Follow; the reference is target + v * t_Prediction, the velocity the target's
    r_T, v_T = np.array([1.0, -1.0, 1.0]), np.array([2.0, 0.0, 0.0])
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    assert mode == "Follow"
    assert np.allclose(ref.r_W[:2], r_T[:2] + v_T[:2] * p.t_prediction_s) and np.allclose(ref.v_W[:2], v_T[:2])
    assert ref.r_W[2] == p.z_takeoff_height_m
    # detections stop: Follow survives t_DetectionTimeOut, then Waypoint
    t_det = t
    while t < t_det + p.t_detection_timeout_s - 0.02:
        t += dt
        mode, _ = m.update(t, MavState(True, r, v), _est(t_det, r_T, v_T, detected=False, t_last=t_det))
        assert mode == "Follow"
    t += 0.05
    mode, ref = m.update(t, MavState(True, r, v), _est(t_det, r_T, v_T, detected=False, t_last=t_det))
    assert mode == "Waypoint" and np.allclose(ref.r_W, [0, 0, p.z_takeoff_height_m])
    # detected again, MAV over the target with matching velocity -> Follow -> LandP1
    r = np.array([r_T[0], r_T[1], p.z_takeoff_height_m])
    v = v_T.copy()
    t += dt
    m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    assert mode == "LandP1" and ref.v_W[2] == -p.zdot_descending_p1_mps
    # LandP1 also returns to Waypoint on detection loss
    t_det = t
    t += p.t_detection_timeout_s + 0.02
    mode, _ = m.update(t, MavState(True, r, v), _est(t_det, r_T, v_T, detected=False, t_last=t_det))
    assert mode == "Waypoint"
    # again to LandP1, then descend: LandP2 below z_LandingP2Offset
    for _ in range(2):
        t += dt
        mode, ref = m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    assert mode == "LandP1"
    r[2] = r_T[2] + p.z_landing_p2_offset_m - 0.01
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    assert mode == "LandP2"
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), _est(t, r_T, v_T))
    assert ref.v_W[2] == -p.zdot_descending_p2_mps and ref.armed
    # LandP2 ignores the detection timeout: the landing is not cancelled
    t_det = t
    t += 3 * p.t_detection_timeout_s
    mode, ref = m.update(t, MavState(True, r, v), _est(t_det, r_T, v_T, detected=False, t_last=t_det))
    assert mode == "LandP2"
    # Landed at z_SuccessfulLandingOffset: disarm
    r[2] = r_T[2] + p.z_successful_landing_offset_m - 0.01
    t += dt
    mode, ref = m.update(t, MavState(True, r, v), _est(t_det, r_T, v_T, detected=False, t_last=t_det))
    assert mode == "Landed" and not ref.armed
    names = [b for _, _, b in m.transitions]
    assert names == ["TakeOff", "Waypoint", "Follow", "Waypoint", "Follow", "LandP1", "Waypoint", "Follow",
                     "LandP1", "LandP2", "Landed"]


def test_touchdown_is_detected_when_the_mav_stops_descending():
    p = LandingParams()
    m = LandingMission(p)
    m.mode = "LandP2"
    m.z_ref = 2.0
    m.t = 0.0
    r_T = np.array([0.0, 0.0, 1.0])
    r = np.array([0.0, 0.0, 1.6])            # sitting 0.6 m above the (mis-)estimated target height
    t = 0.0
    while m.mode == "LandP2" and t < 2.0:
        t += 0.01
        m.update(t, MavState(True, r, np.zeros(3)), _est(t, r_T, np.zeros(3)))
    assert m.mode == "Landed" and t < 1.0


def test_reference_low_pass_filters_noisy_estimates():
    p = LandingParams(f_cutoff_position_hz=2.0, f_cutoff_velocity_hz=2.0)
    m = LandingMission(p)
    m.mode, m.t = "Follow", 0.0
    rng = np.random.default_rng(0)
    refs = []
    for k in range(1, 400):
        t = 0.01 * k
        r_T = np.array([2.0 * t, 0.0, 1.0]) + rng.normal(0, 0.1, 3)
        v_T = np.array([2.0, 0.0, 0.0]) + rng.normal(0, 0.3, 3)
        _, ref = m.update(t, MavState(True, np.array([2 * t, 5.0, 5.2]), np.array([2.0, 0, 0])), _est(t, r_T, v_T))
        refs.append(ref.v_W[:2].copy())
    refs = np.array(refs[100:])
    assert np.std(refs[:, 0]) < 0.3 * 0.3 and abs(np.mean(refs[:, 0]) - 2.0) < 0.05


@pytest.mark.parametrize("speed", [1.3, 3.5, 5.0])
def test_closed_loop_landing_on_the_moving_pattern(speed):
    run = run_landing(speed, seed=1)
    print(f"speed {speed}: landed {run.landed} on target {run.on_target} e_xy {run.e_xy_m*100:.1f} cm "
          f"t_tracking {run.t_tracking_s:.2f} s transitions {[(round(a, 2), c) for a, _, c in run.transitions]}")
    assert run.landed and run.on_target
    assert run.e_xy_m <= 0.15            # thesis: up to 45.8 cm
    assert 2.0 < run.t_tracking_s < 12.0
    assert [c for _, _, c in run.transitions][-4:] == ["Follow", "LandP1", "LandP2", "Landed"]


def test_closed_loop_occlusion_returns_to_waypoint_then_lands():
    # occlude the camera for 0.8 s shortly after the MAV starts following
    run = run_landing(2.4, seed=3, occlude=lambda t: 1.2 <= t < 2.0)
    names = [c for _, _, c in run.transitions]
    print("transitions", [(round(a, 2), c) for a, _, c in run.transitions], f"e_xy {run.e_xy_m*100:.1f} cm")
    i = names.index("Follow")
    assert names[i + 1] == "Waypoint"            # t_DetectionTimeOut after the occlusion began
    t_back = [a for a, _, c in run.transitions if c == "Waypoint"][1]
    assert 1.15 + 0.5 <= t_back <= 1.2 + 0.5 + 0.2   # last frame seen at 1.15 s
    assert run.landed and run.on_target and run.e_xy_m <= 0.15


def test_descent_gate_holds_the_altitude_while_far_off_the_target():
    import numpy as _np
    from safemav.tracking.core import TargetEstimate as _E
    from safemav.tracking.landing import LandingMission as _LM, LandingParams as _LP, MavState as _MS
    for gate, expect_hold in ((0.0, False), (0.5, True)):
        m = _LM(_LP(descent_gate_xy_m=gate, predict_to_now=True, t_prediction_s=0.0))
        v = _np.array([2.0, 0.0, 0.0])
        t = 0.0
        m.update(t, _MS(True, _np.array([0.0, 0.0, 5.2]), _np.zeros(3)))    # Idle -> TakeOff -> Waypoint
        for k in range(1, 4):
            t = 0.02 * k
            e = _E(valid=True, t=t, r_WT=_np.array([2.0 * t, 0.0, 1.0]), v_WT=v, t_last_detection=t)
            mode, _ = m.update(t, _MS(True, _np.array([2.0 * t, 0.0, 5.2]), v), e)
        assert mode == "LandP1"
        z0 = m.z_ref
        for k in range(4, 30):                  # the MAV 1 m beside the target
            t = 0.02 * k
            e = _E(valid=True, t=t, r_WT=_np.array([2.0 * t, 0.0, 1.0]), v_WT=v, t_last_detection=t)
            mode, ref = m.update(t, _MS(True, _np.array([2.0 * t, 1.0, 5.0]), v), e)
        assert (m.z_ref == z0) == expect_hold and (m.descent_held > 0) == expect_hold
        assert (ref.v_W[2] == 0.0) == expect_hold
