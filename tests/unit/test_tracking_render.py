"""Camera simulation of the moving landing pattern (safemav.tracking.render)."""
import cv2
import numpy as np

from safemav.common import quat
from safemav.tracking.render import (FisheyeCamera, Renderer, RenderParams, VehicleParams, camera_pose,
                                     target_state)


def test_fisheye_projection_roundtrip_and_jacobian():
    cam = FisheyeCamera()
    rng = np.random.default_rng(0)
    p_C = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-2, 2, 50), rng.uniform(0.5, 5, 50)])
    u, ok = cam.project(p_C)
    m = cam.unproject(u[ok])
    assert np.allclose(m, p_C[ok, :2] / p_C[ok, 2:3], atol=1e-6)
    J = cam.project_jacobian(p_C[:3])
    d = np.array([1e-4, -2e-4, 3e-4])
    u2, _ = cam.project(p_C[:3] + d)
    assert np.allclose(u2 - u[:3], J @ d, atol=1e-4)
    # wide: a point 80 deg off the axis is still in the image (horizontally)
    a = np.radians(80)
    _, ok = cam.project(np.array([[np.sin(a), 0, np.cos(a)]]))
    assert ok[0]


def test_vehicle_is_a_pure_function_of_time_and_seed_within_table_3_1_speeds():
    vp = VehicleParams(speed_mps=5.7)
    a = [target_state(t, 3, vp)["r_WT"] for t in np.arange(0, 30, 0.5)]
    b = [target_state(t, 3, vp)["r_WT"] for t in np.arange(0, 30, 0.5)]
    c = [target_state(t, 4, vp)["r_WT"] for t in np.arange(0, 30, 0.5)]
    assert np.array_equal(a, b) and not np.allclose(a, c)
    for v_mean in (1.3, 5.7):
        vp = VehicleParams(speed_mps=v_mean)
        speeds = [np.linalg.norm(target_state(t, 1, vp)["v_WT"]) for t in np.arange(0, 60, 0.25)]
        assert abs(np.mean(speeds) - v_mean) < 0.35
        assert max(speeds) < v_mean + 0.8
    # steering changes: the heading changes (figure-eight turns and weaving)
    yaw_rates = [target_state(t, 1, VehicleParams(speed_mps=4.0))["yaw_rate"] for t in np.arange(0, 60, 0.5)]
    assert max(yaw_rates) > 0.2 and min(yaw_rates) < -0.2


def test_rendered_tags_are_detected_at_their_projected_corners():
    R = Renderer(seed=2)
    t = 4.0
    tr = R.target(t)
    T_WC = camera_pose(tr["r_WT"] + [0.8, -0.5, 4.0], quat.from_euler(0.1, -0.05, 0.4))
    img = R.render(t, T_WC)
    assert img.shape == (480, 752) and img.dtype == np.uint8
    det = cv2.aruco.ArucoDetector(R.pattern.dictionary, cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(img)
    assert sorted(np.asarray(ids).ravel().tolist()) == [0, 1, 2, 3]
    C_WT = quat.to_matrix(tr["q_WT"])
    T_CW = np.linalg.inv(T_WC)
    for c, i in zip(corners, np.asarray(ids).ravel()):
        p_W = tr["r_WT"] + R.pattern.tag_corners_T[int(i)] @ C_WT.T
        u, ok = R.cam.project(p_W @ T_CW[:3, :3].T + T_CW[:3, 3])
        assert ok.all()
        assert np.abs(u - c.reshape(4, 2)).max() < 2.0
    # deterministic for (t, seed); the noise and the exposure change with time
    assert np.array_equal(img, R.render(t, T_WC))
    assert not np.array_equal(img, R.render(t + 0.05, T_WC))


def test_motion_blur_and_exposure_change_the_image():
    fast = RenderParams(vehicle=VehicleParams(speed_mps=5.7), noise_sigma=0.0, gain_var=0.0, offset_var=0.0)
    sharp = RenderParams(vehicle=VehicleParams(speed_mps=5.7), noise_sigma=0.0, gain_var=0.0, offset_var=0.0,
                         exposure_s=0.0)
    t = 3.0
    Rf, Rs = Renderer(fast, seed=1), Renderer(sharp, seed=1)
    T_WC = camera_pose(Rf.target(t)["r_WT"] + [0, 0, 2.0], quat.IDENTITY)
    a, b = Rf.render(t, T_WC).astype(float), Rs.render(t, T_WC).astype(float)
    T_CT = np.linalg.inv(T_WC) @ np.block([[quat.to_matrix(Rf.target(t)["q_WT"]), Rf.target(t)["r_WT"][:, None]],
                                           [np.zeros((1, 3)), np.ones((1, 1))]])
    x0, y0, x1, y1 = Rf._pattern_roi(T_CT, 1.5)
    a, b = a[y0:y1, x0:x1], b[y0:y1, x0:x1]
    # blur lowers the gradient energy of the (moving) pattern
    ga = np.square(np.diff(a, axis=1)).sum() + np.square(np.diff(a, axis=0)).sum()
    gb = np.square(np.diff(b, axis=1)).sum() + np.square(np.diff(b, axis=0)).sum()
    assert ga < 0.9 * gb
    expo = Renderer(RenderParams(noise_sigma=0.0, gain_var=0.4), seed=1)
    means = [expo.render(tt, T_WC).mean() for tt in np.arange(0, 9, 1.0)]
    assert max(means) - min(means) > 10
