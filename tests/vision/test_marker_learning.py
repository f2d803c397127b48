"""The LED layout learned from frames (vision.marker_learning), on frames made by hand.

The frames are the true layout projected through the rig's rectified
projections with seeded pixel noise and triangulated in closed form
(independent of the pipeline's blob detection); the truth is known exactly.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.vision.marker import make_marker
from irhandeye.vision.marker_learning import (FrameLeds, LearnConfig, layout_mismatch, learn_layout,
                                              view_spread_deg)
from irhandeye.vision.pose import project_rectified_frame
from irhandeye.vision.render import default_marker, default_rig
from irhandeye.vision.triangulation import triangulate_rectified

RIG = default_rig()
TRUTH = default_marker(5).points


def _frames(rng, n_frames, *, cone_deg=40.0, noise_px=0.03, strays=1, hide=True):
    """Frames of the true layout from directions within ``cone_deg`` of the LED axis (+z)."""
    P1, P2 = np.asarray(RIG.P1), np.asarray(RIG.P2)
    centre = TRUTH.mean(axis=0)
    out = []
    for k in range(n_frames):
        # the camera 0.7-1.0 m out along a direction within the cone, looking back at the marker
        tilt = np.radians(cone_deg) * np.sqrt(rng.uniform())
        az = rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        z = -d
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        cam2marker_R = np.column_stack([x, np.cross(z, x), z]) @ Rotation.from_rotvec(
            z * rng.uniform(-0.5, 0.5)).as_matrix()
        cam_c = centre + rng.uniform(0.7, 1.0) * d
        R = cam2marker_R.T  # marker -> rectified (the rectified frame taken as the camera's here)
        t = -R @ cam_c
        Y = TRUTH @ R.T + t
        obs = project_rectified_frame(Y, P1, P2) + rng.normal(0, noise_px, (len(Y), 4))
        keep = np.ones(len(Y), bool)
        if hide and k % 4 == 3:
            keep[rng.integers(len(Y))] = False
        obs = obs[keep]
        if strays:
            s = obs[:1] + rng.normal(0, 30, (strays, 4))
            s[:, 3] = s[:, 1]
            obs = np.vstack([obs, s])
        perm = rng.permutation(len(obs))
        obs = obs[perm]
        pts = triangulate_rectified(obs[:, :2], obs[:, 2:], P1, P2)
        idx = np.arange(len(obs), dtype=np.int64)
        out.append(FrameLeds(float(k), obs, pts, idx, idx))
    return out


def _perturbed(mm, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=TRUTH.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return make_marker(TRUTH + 1e-3 * mm * d, "start")


def _truth_in_gauge_of(start):
    """The true layout rigidly aligned to the start's points (the gauge the learned layout keeps)."""
    c0, c1 = TRUTH.mean(0), start.points.mean(0)
    U, _, Vt = np.linalg.svd((TRUTH - c0).T @ (start.points - c1))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return (TRUTH - c0) @ R.T + c1


@pytest.mark.parametrize("mm", [0.3, 1.0, 1.8])
def test_learned_layout_is_the_truth_in_the_start_frame(mm):
    frames = _frames(np.random.default_rng(3), 30)
    start = _perturbed(mm, 11)
    got = learn_layout(frames, start, RIG)
    expected = _truth_in_gauge_of(start)
    err = np.linalg.norm(got.marker.points - expected, axis=1)
    assert err.max() < 0.05e-3  # 0.03 px noise at 0.7-1 m: a few hundredths of a mm
    # the start's own error is far larger: the learning did the work
    assert np.linalg.norm(start.points - expected, axis=1).min() > 0.5 * mm * 1e-3
    np.testing.assert_allclose(got.correction_m, got.marker.points - start.points, atol=1e-12)
    assert got.frames_used == 30 and got.led_frames.min() >= 20
    assert got.rms_px < 0.06 and np.all(got.residual_px < 0.06)
    assert 40.0 < got.view_spread_deg <= 80.0


def test_poses_are_the_frames_cameras():
    frames = _frames(np.random.default_rng(4), 15, strays=0, hide=False)
    start = _perturbed(0.5, 2)
    got = learn_layout(frames, start, RIG)
    # each frame's LEDs, carried into the learned marker frame by its pose, land on the layout
    R1 = np.asarray(RIG.R1)
    for fr, c2m in zip(frames, got.cam2marker):
        cam_pts = fr.points @ R1  # rectified -> camera frame: x_cam = R1^T x_rect
        in_marker = cam_pts @ c2m[:3, :3].T + c2m[:3, 3]
        d = np.linalg.norm(in_marker[:, None] - got.marker.points[None], axis=2).min(axis=1)
        assert d.max() < 1.5e-3  # depth noise; a wrong frame (R1 left out: ~2 deg at 1 m) is 30 mm off


def test_refuses_frames_all_from_one_side():
    frames = _frames(np.random.default_rng(5), 20, cone_deg=3.0)
    with pytest.raises(HandeyeError, match=r"from one side .*spread over [0-9.]+ deg, at least 20 deg"):
        learn_layout(frames, _perturbed(0.3, 1), RIG)


def test_refuses_too_few_frames():
    frames = _frames(np.random.default_rng(6), 6)
    with pytest.raises(HandeyeError, match="identified in 6 of 6 frames, at least 10 needed"):
        learn_layout(frames, _perturbed(0.3, 1), RIG)


def test_view_spread_is_the_largest_angle():
    a = np.radians(30.0)
    u = [[0, 0, 1], [np.sin(a), 0, np.cos(a)], [0, np.sin(a / 2), np.cos(a / 2)]]
    assert view_spread_deg(u) == pytest.approx(np.degrees(np.arccos(np.cos(a) * np.cos(a / 2))))


def test_mismatch_names_the_distance_errors():
    frames = _frames(np.random.default_rng(7), 12, noise_px=0.02)
    start = _perturbed(1.0, 5)
    what, found, examined = layout_mismatch(frames, start)
    assert (found, examined) == (12, 12)
    # the true distance errors of the pairs, as the message's range
    dd = np.abs(make_marker(TRUTH).distances - start.distances)[np.triu_indices(5, 1)] * 1e3
    lo, hi = (float(v) for v in what.split("by ")[1].split(" mm")[0].split("-"))
    assert hi == pytest.approx(dd.max(), abs=0.06)
    assert lo >= 0.3 and "the same way in every frame" in what
    assert "one scale" not in what           # LEDs off each their own way: a caliper's error
    assert layout_mismatch(frames, make_marker(TRUTH))[0] == ""


def test_mismatch_by_one_scale_names_the_rig():
    # every length 1 % longer than the layout's (a rig baseline 1 % long triangulates so)
    frames = _frames(np.random.default_rng(7), 12, noise_px=0.02)
    what, _, _ = layout_mismatch(frames, make_marker(TRUTH / 1.01))
    assert "all of them 1 % longer than the layout's" in what and "check rig.yaml" in what
