"""Detection, patch tracking and the target EKF (safemav.tracking.core, thesis 3.6.2)."""
import math

import numpy as np
import pytest

from safemav.common import quat
from safemav.tracking.core import EkfParams, TargetEKF, TargetTracker, TrackerParams
from safemav.tracking.render import FisheyeCamera, Renderer, RenderParams, VehicleParams, camera_pose


def _fly(speed, n=60, seed=2, height=3.5, lag_s=0.3, hide=None, far=None):
    """Camera following the target loosely (lagging, offset, wobbling); returns per-frame records."""
    R = Renderer(RenderParams(vehicle=VehicleParams(speed_mps=speed, s0_m=-20.0)), seed=seed)
    trk = TargetTracker()
    out = []
    for k in range(n):
        t = 0.05 * k
        tr = R.target(t)
        r_WB = R.target(t - lag_s)["r_WT"] + np.array([0.4 * math.sin(t), 0.3, height])
        if far is not None and far(t):
            r_WB = r_WB + np.array([25.0, 0.0, 0.0])
        T_WC = camera_pose(r_WB, quat.from_euler(0.08 * math.sin(2 * t), 0.06 * math.cos(1.3 * t), 0.3))
        img = R.render(t, T_WC, tr)
        if hide is not None and hide(t):
            img[:] = 110
        est = trk.process(t, img, T_WC)
        out.append((t, tr, est))
    return trk, out


@pytest.mark.parametrize("speed", [1.3, 3.5, 5.7])
def test_tracks_the_rendered_pattern_at_table_3_1_speeds(speed):
    trk, out = _fly(speed)
    assert all(e.valid and e.mode == "track" for _, _, e in out)
    conv = out[20:]   # after 1 s
    ep = np.array([np.linalg.norm(e.r_WT - tr["r_WT"]) for _, tr, e in conv])
    ev = np.array([np.linalg.norm(e.v_WT - tr["v_WT"]) for _, tr, e in conv])
    eyaw = np.array([abs((quat.yaw(e.q_WT) - tr["yaw"] + np.pi) % (2 * np.pi) - np.pi) for _, tr, e in conv])
    print(f"speed {speed}: |e_r| median {np.median(ep)*100:.1f} cm max {ep.max()*100:.1f} cm, "
          f"|e_v| median {np.median(ev):.2f} max {ev.max():.2f} m/s, yaw max {np.degrees(eyaw.max()):.2f} deg")
    assert np.median(ep) < 0.03 and ep.max() < 0.10
    assert np.median(ev) < 0.25 and ev.max() < 0.8
    assert np.degrees(eyaw.max()) < 3.0
    assert max(abs(e.yaw_rate - tr["yaw_rate"]) for _, tr, e in conv) < 0.1
    assert min(e.n_keypoints for _, _, e in conv) >= 8


def test_ekf_is_consistent_ish():
    """NEES of position and velocity over a 5.7 m/s run: not overconfident."""
    trk, out = _fly(5.7, n=80)
    nees_r, nees_v = [], []
    for _, tr, e in out[20:]:
        dr, dv = e.r_WT - tr["r_WT"], e.v_WT - tr["v_WT"]
        nees_r.append(dr @ np.linalg.solve(e.P[0:3, 0:3], dr))
        nees_v.append(dv @ np.linalg.solve(e.P[6:9, 6:9], dv))
    print(f"NEES position mean {np.mean(nees_r):.2f}, velocity mean {np.mean(nees_v):.2f} (dof 3)")
    # sigma 5 px (thesis) is conservative against this simulator's ~1 px errors: NEES is below 3,
    # but the filter must not be overconfident (mean NEES well above 3 or frequent 99% outliers)
    assert np.mean(nees_r) < 3.0 and np.mean(nees_v) < 3.0
    assert np.mean(np.array(nees_r) > 11.34) < 0.05 and np.mean(np.array(nees_v) > 11.34) < 0.05
    assert np.mean(nees_r) > 1e-3  # and not absurdly underconfident


def test_chi2_gate_rejects_a_wrong_keypoint():
    cam = FisheyeCamera()
    tracker = TargetTracker()
    kp = tracker.pattern.keypoints_T
    T_WC = camera_pose([0.2, -0.1, 4.0], quat.from_yaw(0.2))
    r_true, q_true = np.array([0.0, 0.0, 1.0]), quat.from_yaw(0.5)
    truth = TargetEKF(EkfParams(), cam)
    truth.reset(0.0, r_true, q_true)
    z, ok, _ = truth.h(kp, T_WC)
    assert ok.all()
    rng = np.random.default_rng(0)
    z = z + rng.normal(0, 1.0, z.shape)
    z_bad = z.copy()
    z_bad[5] += [30.0, -25.0]                      # one wrong match (a neighbouring corner)
    a, b = TargetEKF(EkfParams(), cam), TargetEKF(EkfParams(), cam)
    for f in (a, b):
        f.reset(0.0, r_true + [0.03, -0.02, 0.02], quat.multiply(quat.exp([0, 0, 0.02]), q_true))
        f.P[:] = np.diag([0.05 ** 2] * 3 + [0.05 ** 2] * 3 + [1.0] * 3)
    acc = a.update(z_bad, kp, T_WC)
    assert not acc[5] and acc.sum() == len(kp) - 1
    b.update(np.delete(z, 5, axis=0), np.delete(kp, 5, axis=0), T_WC)
    assert np.allclose(a.r, b.r, atol=1e-9)
    assert np.linalg.norm(a.r - r_true) < 0.025
    # without the gate the wrong keypoint pulls the estimate away
    c = TargetEKF(EkfParams(), cam)
    c.reset(0.0, r_true + [0.03, -0.02, 0.02], quat.multiply(quat.exp([0, 0, 0.02]), q_true))
    c.P[:] = np.diag([0.05 ** 2] * 3 + [0.05 ** 2] * 3 + [1.0] * 3)
    c.update(z_bad, kp, T_WC, gate=False)
    assert np.linalg.norm(c.r - b.r) > 0.01


def test_occlusion_loses_the_target_after_the_timeout_and_reacquires():
    p = TrackerParams()
    trk, out = _fly(3.5, n=90, hide=lambda t: 1.5 <= t < 3.2)
    by_t = {round(t, 2): e for t, _, e in out}
    assert by_t[1.45].valid and by_t[1.45].time_since_detection_s < 0.06
    # during the occlusion: still 'track' (predicting) until lost_timeout_s, then 'search'
    e = by_t[2.0]
    assert e.mode == "track" and e.valid and e.n_keypoints == 0 and 0.5 < e.time_since_detection_s < 0.6
    e = by_t[round(1.45 + p.lost_timeout_s + 0.1, 2)]
    assert e.mode == "search" and not e.valid
    assert trk.counters["lost"] == 1
    # pattern back: re-acquired and accurate again
    e, tr = out[-1][2], out[-1][1]
    assert e.valid and e.mode == "track" and trk.counters["acquisitions"] == 2
    assert np.linalg.norm(e.r_WT - tr["r_WT"]) < 0.05


def test_pattern_leaving_the_image_is_lost():
    trk, out = _fly(3.5, n=70, far=lambda t: t >= 1.5)
    assert out[29][2].valid
    assert not out[-1][2].valid and out[-1][2].mode == "search"
    # predict() extrapolates at constant velocity and flags staleness
    est = trk.predict(out[-1][0] + 1.0)
    assert not est.valid


def test_relock_after_aliasing_onto_the_neighbouring_tag():
    """The four tags look alike locally: a filter shifted by one tag pitch is caught by re-detection."""
    R = Renderer(RenderParams(vehicle=VehicleParams(speed_mps=2.0)), seed=5)
    trk = TargetTracker(TrackerParams(redetect_every=5))
    T = lambda t: camera_pose(R.target(t)["r_WT"] + [0.2, 0.1, 3.0], quat.IDENTITY)
    for k in range(10):
        t = 0.05 * k
        trk.process(t, R.render(t, T(t)), T(t))
    tr = R.target(0.45)
    C_WT = quat.to_matrix(tr["q_WT"])
    trk.ekf.r = trk.ekf.r + C_WT @ np.array([0.7, 0.0, 0.0])    # one tag pitch along x_T
    errs = []
    for k in range(10, 30):
        t = 0.05 * k
        e = trk.process(t, R.render(t, T(t)), T(t))
        errs.append(np.linalg.norm(e.r_WT - R.target(t)["r_WT"]))
    # the shifted keypoints are not found in their 60 px windows -> tag detection disagrees with the
    # estimate -> PnP re-initialisation, within the frame
    assert trk.counters["reinitialisations"] >= 1
    assert max(errs) < 0.05


def test_bad_inputs_are_rejected_without_raising():
    R = Renderer(seed=1)
    trk = TargetTracker()
    T_WC = camera_pose(R.target(1.0)["r_WT"] + [0, 0, 3.0], quat.IDENTITY)
    img = R.render(1.0, T_WC)
    assert trk.process(1.0, img, T_WC).valid
    bad = T_WC.copy()
    bad[0, 0] = np.nan
    trk.process(1.05, img, bad)
    trk.process(1.10, img[:100], T_WC)
    trk.process(0.5, img, T_WC)                         # stale stamp
    trk.process(float("nan"), img, T_WC)
    trk.process(1.15, img.astype(np.float32), T_WC)
    assert trk.counters["rejected_input"] == 5
    e = trk.process(1.2, img, r_WC=T_WC[:3, 3], q_WC=quat.from_matrix(T_WC[:3, :3]))
    assert e.valid and e.mode == "track"
