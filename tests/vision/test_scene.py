import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.vision import render, scene


@pytest.fixture(scope="module")
def setup():
    rig = render.default_rig(distortion=True)
    marker = render.default_marker()
    rng = np.random.default_rng(11)
    return rig, marker, scene.random_cam2gripper(rng), scene.random_marker2base(rng)


def project_both(rig, points, cam2marker):
    """Independent projection with cv2.projectPoints: (2, n, 2) pixels and (2, n) depths."""
    out, depth = [], []
    right2left = np.eye(4)
    right2left[:3, :3] = rig.R.T
    right2left[:3, 3] = -rig.R.T @ rig.T
    for K, D, c2m in ((rig.K1, rig.D1, cam2marker), (rig.K2, rig.D2, cam2marker @ right2left)):
        m2c = np.linalg.inv(c2m)
        rv, _ = cv2.Rodrigues(m2c[:3, :3])
        uv, _ = cv2.projectPoints(points, rv, m2c[:3, 3], K, D)
        out.append(uv[:, 0])
        depth.append(points @ m2c[:3, :3].T[:, 2] + m2c[2, 3])
    return np.stack(out), np.stack(depth)


def check_in_view(rig, marker, cams, margin=10.0):
    w, h = rig.image_size
    for c in cams:
        uv, depth = project_both(rig, marker.points, c)
        assert np.all(depth > 0.3)
        assert np.all((uv[..., 0] > margin) & (uv[..., 0] < w - margin) & (uv[..., 1] > margin)
                      & (uv[..., 1] < h - margin))


def rel_angles_deg(poses):
    A = np.linalg.inv(poses[:-1]) @ poses[1:]
    return np.degrees(np.linalg.norm(Rotation.from_matrix(A[:, :3, :3]).as_rotvec(), axis=1)), A


def test_stopgo_stations_see_the_marker_and_rotate_richly(setup):
    rig, marker, X, M = setup
    p = scene.stopgo_path(np.random.default_rng(2), rig, marker.points, X, M, 40)
    assert len(p.t) == len(p.frame_t) == 40 and np.all(np.diff(p.t) > 0)
    check_in_view(rig, marker, p.cam2marker)
    d = np.linalg.norm(p.cam2marker[:, :3, 3] - marker.points.mean(0), axis=1)
    assert d.min() >= 0.5 and d.max() <= 1.2 and d.max() - d.min() > 0.4
    ang, A = rel_angles_deg(p.gripper2base)
    assert ang.min() >= 10.0 - 1e-9 and ang.max() <= 40.0 + 1e-9
    axes = Rotation.from_matrix(A[:, :3, :3]).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    assert np.linalg.eigvalsh(axes.T @ axes / len(axes)).min() > 0.1  # axes spread in 3-D
    # The chain: cam2base = gripper2base @ cam2gripper = marker2base @ cam2marker.
    np.testing.assert_allclose(p.gripper2base @ X, M @ p.cam2marker, atol=1e-12)


def test_stopgo_path_determines_x_for_opencv(setup):
    # Independent reference: cv2.calibrateHandEye on the noise-free stations returns the X they were built with.
    rig, marker, X, M = setup
    p = scene.stopgo_path(np.random.default_rng(3), rig, marker.points, X, M, 12)
    target2cam = np.linalg.inv(p.cam2marker)
    R, t = cv2.calibrateHandEye(p.gripper2base[:, :3, :3], p.gripper2base[:, :3, 3], target2cam[:, :3, :3],
                                target2cam[:, :3, 3], method=cv2.CALIB_HAND_EYE_PARK)
    np.testing.assert_allclose(R, X[:3, :3], atol=1e-6)
    np.testing.assert_allclose(t.ravel(), X[:3, 3], atol=1e-6)


def test_approach_path_gets_closer_with_growing_moves(setup):
    rig, marker, X, M = setup
    p = scene.approach_path(np.random.default_rng(4), rig, marker.points, X, M, 35)
    assert len(p.t) == 35
    check_in_view(rig, marker, p.cam2marker)
    # the middle of the stereo pair comes closer to the marker's centre at every station
    middle = p.cam2marker[:, :3, :3] @ (0.5 * -rig.R.T @ np.ravel(rig.T)) + p.cam2marker[:, :3, 3]
    d = np.linalg.norm(middle - marker.points.mean(0), axis=1)
    assert np.all(np.diff(d) < 0) and d[0] > 1.0 and d[-1] < 0.65
    ang, A = rel_angles_deg(p.gripper2base)
    assert ang.min() >= 10.0 - 1e-9 and ang.max() <= 40.0 + 1e-9
    moves = np.linalg.norm(A[:, :3, 3], axis=1)
    assert moves[-5:].mean() > 2.0 * moves[:5].mean()


def test_approach_path_in_front_of_the_marker_keeps_every_led_in_both_views(setup):
    # The Table 1 study's region (a short approach within 6 cm of the marker's axis, free moves)
    # rendered: the same path as calib.synthetic.approach_poses, each station checked in both images.
    rig, marker, X, M = setup
    p = scene.approach_path(np.random.default_rng(7), rig, marker.points, X, M, 35, distance=(0.6, 0.55),
                            gripper_step=None, lateral=0.06)
    check_in_view(rig, marker, p.cam2marker)
    middle = p.cam2marker[:, :3, :3] @ (0.5 * -rig.R.T @ np.ravel(rig.T)) + p.cam2marker[:, :3, 3]
    off = middle - marker.points.mean(0)
    assert np.all(np.diff(np.linalg.norm(off, axis=1)) < 0)
    assert np.all(np.hypot(off[:, 0], off[:, 1]) <= 0.06 + 1e-12)
    ang, _ = rel_angles_deg(p.gripper2base)
    assert ang.min() >= 10.0 - 1e-9 and ang.max() <= 40.0 + 1e-9


def test_continuous_path_is_smooth_and_sampled_at_both_rates(setup):
    rig, marker, X, M = setup
    p = scene.continuous_path(np.random.default_rng(5), rig, marker.points, X, M, 30, frame_rate=10.0,
                              robot_rate=125.0)
    np.testing.assert_allclose(np.diff(p.t), 1 / 125.0, atol=1e-12)
    np.testing.assert_allclose(np.diff(p.frame_t), 0.1, atol=1e-12)
    assert p.t[0] <= p.frame_t[0] and p.frame_t[-1] <= p.t[-1]
    check_in_view(rig, marker, p.cam2marker, margin=5.0)
    # Smooth: no jump between robot samples, and the readers' interpolation rule at the frame
    # times (linear translation, Slerp rotation) lands on the exact frame poses.
    step = np.linalg.norm(np.diff(p.gripper2base[:, :3, 3], axis=0), axis=1)
    assert step.max() < 0.006 and step.max() > 1e-4
    rot = Slerp(p.t, Rotation.from_matrix(p.gripper2base[:, :3, :3]))(p.frame_t)
    pos = np.stack([np.interp(p.frame_t, p.t, p.gripper2base[:, j, 3]) for j in range(3)], axis=1)
    ang = np.degrees((rot.inv() * Rotation.from_matrix(p.frame_gripper2base[:, :3, :3])).magnitude())
    assert ang.max() < 0.005
    assert np.abs(pos - p.frame_gripper2base[:, :3, 3]).max() < 5e-5
    np.testing.assert_allclose(p.frame_gripper2base @ X, M @ p.cam2marker, atol=1e-12)


def test_same_seed_same_path_and_bad_mode(setup):
    rig, marker, X, M = setup
    a = scene.make_path("stopgo", np.random.default_rng(9), rig, marker.points, X, M, 5)
    b = scene.make_path("stopgo", np.random.default_rng(9), rig, marker.points, X, M, 5)
    np.testing.assert_array_equal(a.gripper2base, b.gripper2base)
    with pytest.raises(ValueError, match="mode"):
        scene.make_path("spiral", np.random.default_rng(9), rig, marker.points, X, M, 5)


def test_unplaceable_marker_is_a_clear_error(setup):
    _, marker, X, M = setup
    tiny = render.default_rig(64, 48, baseline_m=0.9)  # a 0.9 m baseline and a 64 px image
    with pytest.raises(ValueError, match="cannot place"):
        scene.stopgo_path(np.random.default_rng(0), tiny, marker.points, X, M, 3,
                          limits=scene.ViewLimits(margin_px=20.0), max_tries=300)


def test_five_led_marker_spots_stay_apart_from_every_station(setup):
    # The raised LED must not merge with another LED's spot from any allowed viewing direction.
    rig, _, X, M = setup
    marker5 = render.default_marker(5)
    p = scene.stopgo_path(np.random.default_rng(6), rig, marker5.points, X, M, 40)
    gaps = []
    for c in p.cam2marker:
        uv, _ = project_both(rig, marker5.points, c)
        for view in uv:
            d = np.linalg.norm(view[:, None] - view[None], axis=2) + 1e9 * np.eye(len(view))
            gaps.append(d.min())
    assert min(gaps) > 15.0
