"""Tests of calib.synthetic: the Sec. 4.1 stream generator."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.synthetic import (DEGENERATE_MOTIONS, MOTIONS, add_pose_noise, random_cam2gripper,
                             simulate_stream)
from irhandeye.calib.transforms import invert, motion, rotation_angle, rotation_axis


@pytest.mark.parametrize("model", MOTIONS + DEGENERATE_MOTIONS)
def test_true_poses_close_the_hand_eye_chain(model):
    rng = np.random.default_rng(1)
    X = random_cam2gripper(rng)
    s = simulate_stream(rng, 60, motion=model, cam2gripper=X)
    # gripper2base @ cam2gripper = cam2base = marker2base @ cam2marker
    np.testing.assert_allclose(s.gripper2base_true @ s.cam2gripper, s.marker2base @ s.cam2marker_true, atol=1e-12)
    # the same with src and dst of X swapped would not hold
    assert not np.allclose(s.gripper2base_true @ invert(s.cam2gripper), s.marker2base @ s.cam2marker_true,
                           atol=1e-3)
    np.testing.assert_array_equal(s.cam2gripper, X)
    assert s.t.shape == (60,) and np.all(np.diff(s.t) > 0)
    for T in (s.cam2marker, s.gripper2base, s.cam2marker_true, s.gripper2base_true):
        assert T.shape == (60, 4, 4)
        R = T[:, :3, :3]
        np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


CAMERA_MODELS = tuple(m for m in MOTIONS if m != "paper")    # "paper" walks the gripper, not the camera


@pytest.mark.parametrize("model", CAMERA_MODELS + DEGENERATE_MOTIONS)
def test_camera_keeps_the_marker_in_view(model):
    s = simulate_stream(np.random.default_rng(2), 300, motion=model)
    P = s.cam2marker_true
    to_marker = -P[:, :3, 3] / np.linalg.norm(P[:, :3, 3], axis=1, keepdims=True)
    optical_axis = P[:, :3, 2]  # camera z in the marker frame
    off = np.degrees(np.arccos(np.clip(np.sum(to_marker * optical_axis, axis=1), -1, 1)))
    # gaze offset up to 8 deg per axis for the motion models; the degenerate ones translate at a
    # fixed orientation, the marker drifting off-centre: within 20 deg (a 50-deg field of view)
    assert off.max() < (12.0 if model in CAMERA_MODELS else 20.0)
    dist = np.linalg.norm(P[:, :3, 3], axis=1)
    assert dist.min() >= 0.4 - 1e-9 and dist.max() <= 1.3
    assert np.all(P[:, 2, 3] > 0)  # in front of the marker plane


def test_paper_model_steps_are_shis_and_uncorrelated():
    # per step 6 deg x |g| and 30 mm x |h|, g, h ~ N(0, I/3): E|g| = sqrt(8 / (3 pi)) = 0.921
    e_norm = np.sqrt(8.0 / (3.0 * np.pi))
    angles, moves = [], []
    for seed in range(4):
        s = simulate_stream(np.random.default_rng(seed), 500, motion="paper")
        A = motion(s.gripper2base_true[:-1], s.gripper2base_true[1:])
        angles.append(np.degrees(rotation_angle(A)))
        moves.append(1e3 * np.linalg.norm(A[:, :3, 3], axis=1))
        # confined: the camera stays in front of the marker, 0.1-0.8 m from it (nominal 0.4 m above)
        P = s.cam2marker_true
        d = np.linalg.norm(P[:, :3, 3], axis=1)
        assert d.min() > 0.1 and d.max() < 0.8 and np.all(P[:, 2, 3] > 0)
        # and near the nominal orientation, looking down: optical axis within 60 deg of -z on the median
        tilt = np.degrees(np.arccos(np.clip(-P[:, 2, 2], -1, 1)))
        assert np.median(tilt) < 30.0
    a, m = np.concatenate(angles), np.concatenate(moves)
    # the pull back adds a little rotation: 5.5-5.8 deg measured
    assert 6.0 * e_norm * 0.95 < a.mean() < 6.0 * e_norm * 1.1
    assert 30.0 * e_norm * 0.95 < m.mean() < 30.0 * e_norm * 1.05
    assert abs(np.corrcoef(a, m)[0, 1]) < 0.1          # rotation and translation of a step independent


def test_random_walk_has_small_consecutive_motions_and_jumpy_large_ones():
    walk = simulate_stream(np.random.default_rng(3), 300, motion="random-walk")
    jumpy = simulate_stream(np.random.default_rng(3), 300, motion="jumpy")
    a_walk = np.degrees(rotation_angle(motion(walk.gripper2base_true[:-1], walk.gripper2base_true[1:])))
    a_jump = np.degrees(rotation_angle(motion(jumpy.gripper2base_true[:-1], jumpy.gripper2base_true[1:])))
    assert 2.0 < np.median(a_walk) < 12.0
    assert np.median(a_jump) > 60.0
    # a random walk still wanders: the first and last stations are far apart in orientation
    span = np.degrees(rotation_angle(motion(walk.gripper2base_true[:1], walk.gripper2base_true[150:])))
    assert np.median(span) > 20.0


def test_degenerate_models_are_degenerate():
    pt = simulate_stream(np.random.default_rng(4), 50, motion="pure-translation")
    A = motion(pt.gripper2base_true[:-1], pt.gripper2base_true[1:])
    assert rotation_angle(A).max() < 1e-9
    assert np.linalg.norm(A[:, :3, 3], axis=1).min() > 1e-3
    sa = simulate_stream(np.random.default_rng(4), 50, motion="single-axis")
    A = motion(sa.gripper2base_true[:-1], sa.gripper2base_true[1:])
    k = rotation_axis(A)
    # every motion rotates about the same gripper axis (up to sign)
    assert np.abs(np.abs(k @ k[0]) - 1.0).max() < 1e-9
    assert rotation_angle(A).min() > 1e-3
    st = simulate_stream(np.random.default_rng(4), 50, motion="static")
    np.testing.assert_allclose(st.gripper2base_true, np.broadcast_to(st.gripper2base_true[0], (50, 4, 4)))
    assert not np.allclose(st.gripper2base, st.gripper2base_true)  # noise only


def test_noise_has_the_papers_uniform_relative_amplitude():
    rng = np.random.default_rng(5)
    T = simulate_stream(rng, 2000, motion="jumpy", rot_noise=0.0, trans_noise=0.0).gripper2base_true
    noisy = add_pose_noise(np.random.default_rng(6), T, 0.001, 0.01)
    dt = (noisy[:, :3, 3] - T[:, :3, 3]) / np.linalg.norm(T[:, :3, 3], axis=1, keepdims=True)
    assert np.abs(dt).max() <= 0.01
    assert np.abs(dt).max() > 0.0099  # uniform: reaches the bound
    assert np.std(dt) == pytest.approx(0.01 / np.sqrt(3), rel=0.05)  # std of U(-a, a) is a / sqrt(3)
    # rotation: entrywise perturbation of 0.1 %, projected back onto SO(3)
    dR = noisy[:, :3, :3] - T[:, :3, :3]
    assert np.abs(dR).max() < 0.002
    ang = np.degrees(rotation_angle(np.swapaxes(T[:, :3, :3], 1, 2) @ noisy[:, :3, :3]))
    assert 0.01 < np.median(ang) < 0.1
    np.testing.assert_array_equal(add_pose_noise(np.random.default_rng(6), T, 0.0, 0.0)[:, :3, 3], T[:, :3, 3])


def test_seeded_and_reproducible():
    a = simulate_stream(np.random.default_rng(7), 30)
    b = simulate_stream(7, 30)
    c = simulate_stream(np.random.default_rng(8), 30)
    np.testing.assert_array_equal(a.cam2marker, b.cam2marker)
    np.testing.assert_array_equal(a.gripper2base, b.gripper2base)
    assert not np.allclose(a.cam2marker, c.cam2marker)


def test_bad_arguments():
    with pytest.raises(ValueError, match="motion: expected one of"):
        simulate_stream(0, 10, motion="circle")
    with pytest.raises(ValueError, match="n_stations"):
        simulate_stream(0, 0)
    with pytest.raises(ValueError, match="rot_noise"):
        simulate_stream(0, 10, rot_noise=-1.0)
    with pytest.raises(ValueError, match="rng"):
        simulate_stream("seed", 10)
    with pytest.raises(ValueError, match="cam2gripper"):
        simulate_stream(0, 10, cam2gripper=np.eye(3))


def test_approach_rotation_is_mostly_a_roll_that_changes_from_station_to_station():
    # "mostly a roll about the optical axis, up to roll_step_deg": the roll must move on at every station
    # (it once stayed at the first station's, leaving only the view's turn and the gaze).
    from irhandeye.calib.synthetic import approach_poses
    P = approach_poses(np.random.default_rng(1), 35, step_angle_deg=(10.0, 40.0), roll_step_deg=35.0)
    R = P[:, :3, :3]
    rel = Rotation.from_matrix(np.swapaxes(R[:-1], 1, 2) @ R[1:]).as_rotvec(degrees=True)   # camera frame
    roll, rest = np.abs(rel[:, 2]), np.linalg.norm(rel[:, :2], axis=1)
    assert np.percentile(roll, 90) > 24.0
    assert np.median(roll) > np.median(rest)


def test_approach_poses_places_the_rig_centre_and_asks_accept_of_every_station():
    from irhandeye.calib.synthetic import approach_poses
    centre, rig_centre = np.array([0.01, -0.02, 0.0]), np.array([0.07, 0.0, 0.0])
    asked = []

    def accept(pose):               # a test of the caller's: keep the rig's middle on the +y side of the axis
        asked.append(pose)
        return (pose @ np.r_[rig_centre, 1.0])[1] > centre[1]

    P = approach_poses(np.random.default_rng(3), 20, distance=(0.7, 0.55), gripper_step=None, lateral=0.08,
                       step_angle_deg=(5.0, 15.0), centre=centre, rig_centre=rig_centre, accept=accept, restarts=5)
    middle = P[:, :3, :3] @ rig_centre + P[:, :3, 3]
    assert np.all(middle[:, 1] > centre[1]) and len(asked) > len(P)          # some candidates were refused
    d = np.linalg.norm(middle - centre, axis=1)
    assert np.all(np.diff(d) < 0) and 0.68 < d[0] < 0.72 and 0.53 < d[-1] < 0.57
    assert np.all(np.hypot(*(middle - centre)[:, :2].T) <= 0.08 + 1e-12)
    # the optical axis passes within the gaze (5 deg) of the centre
    to_centre = centre - P[:, :3, 3]
    cosang = np.einsum("ij,ij->i", P[:, :3, 2], to_centre) / np.linalg.norm(to_centre, axis=1)
    assert np.all(np.degrees(np.arccos(np.clip(cosang, -1, 1))) < 5.0 * np.sqrt(2) + np.degrees(np.arctan(0.07 / 0.53)) + 0.5)
    with pytest.raises(ValueError, match="cannot place station 0"):
        approach_poses(1, 10, accept=lambda pose: False, max_tries=50, restarts=2)
    with pytest.raises(ValueError, match="lateral"):
        approach_poses(1, 10, lateral=0.0)


def test_approach_stream_follows_the_papers_description():
    from irhandeye.calib.synthetic import approach_stream
    s = approach_stream(np.random.default_rng(1), 35, distance=(1.15, 0.55), gripper_step=(0.04, 0.12),
                        step_angle_deg=(10.0, 40.0), cam_noise=(0.0, 0.0), robot_noise=(0.0, 0.0))
    np.testing.assert_allclose(s.gripper2base_true @ s.cam2gripper, s.marker2base @ s.cam2marker_true, atol=1e-12)
    d = np.linalg.norm(s.cam2marker_true[:, :3, 3], axis=1)
    assert np.all(np.diff(d) < 0) and 1.1 < d[0] < 1.2 and 0.5 < d[-1] < 0.6     # each station closer
    A = motion(s.gripper2base_true[:-1], s.gripper2base_true[1:])
    ang = np.degrees(rotation_angle(A))
    move = np.linalg.norm(A[:, :3, 3], axis=1)
    assert ang.min() >= 10.0 - 1e-9 and ang.max() <= 40.0 + 1e-9
    target = np.linspace(0.04, 0.12, 35)[1:]
    assert np.all(move >= 0.7 * target - 1e-12) and np.all(move <= 1.3 * target + 1e-12)   # larger and larger
    np.testing.assert_array_equal(s.cam2marker, s.cam2marker_true)                           # no noise asked
    # confined in front of the marker, and the tracker's noise as asked
    c = approach_stream(np.random.default_rng(2), 35, distance=(0.6, 0.55), gripper_step=None,
                        step_angle_deg=(5.0, 15.0), lateral=0.06, cam_noise=(0.1, 1.0))
    assert np.all(np.hypot(c.cam2marker_true[:, 0, 3], c.cam2marker_true[:, 1, 3]) <= 0.06 + 1e-12)
    err = np.degrees(rotation_angle(np.swapaxes(c.cam2marker_true[:, :3, :3], 1, 2) @ c.cam2marker[:, :3, :3]))
    assert 0.05 < np.median(err) < 0.3           # 0.1 deg per axis: 0.15 deg median of the 3-D angle
    with pytest.raises(ValueError, match="distance"):
        approach_stream(1, 35, distance=(0.5, 0.6))
