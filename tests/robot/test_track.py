import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.robot.track import OutOfSpanError, PoseTrack


def analytic_path(t):
    """A smooth robot-like path: (m,) seconds -> (m, 4, 4).

    Translation: sinusoids of 5-8 cm amplitude and 8-12 s period (peak
    acceleration about 0.03 m/s^2). Rotation: a fixed offset, then a slowly
    varying rotation vector, so the axis itself turns (not a single-axis path,
    for which geodesic interpolation would be exact).
    """
    t = np.asarray(t, dtype=float)
    w = 2 * np.pi / np.array([10.0, 8.0, 12.0])
    p = np.array([0.4, -0.1, 0.3]) + np.array([0.06, 0.05, 0.08]) * np.sin(w * t[:, None] + [0.0, 1.0, 2.0])
    rv = np.stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.4 * t), 0.25 * np.sin(0.3 * t + 1.0)], axis=1)
    R = Rotation.from_rotvec([0.1, 2.0, -0.5]) * Rotation.from_rotvec(rv)
    T = np.tile(np.eye(4), (t.size, 1, 1))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p
    return T


def errors(T_est, T_true):
    dt = np.linalg.norm(T_est[:, :3, 3] - T_true[:, :3, 3], axis=1)
    rel = Rotation.from_matrix(T_est[:, :3, :3]).inv() * Rotation.from_matrix(T_true[:, :3, :3])
    return dt, rel.magnitude()


def test_interpolation_error_against_analytic_path_at_125_hz():
    t = np.arange(0.0, 20.0, 1.0 / 125.0)
    track = PoseTrack(t, analytic_path(t))
    rng = np.random.default_rng(1)
    q = rng.uniform(t[0], t[-1], 5000)
    poses, ok = track.poses_at(q)
    assert ok.all()
    dt, dr = errors(poses, analytic_path(q))
    assert dt.max() <= 1e-6
    assert dr.max() <= 1e-6
    # Linear interpolation errs by at most max|p''| h^2 / 8 and reaches about that
    # at mid-interval: the translation error is the one of linear interpolation.
    amp = np.array([0.06, 0.05, 0.08])
    w = 2 * np.pi / np.array([10.0, 8.0, 12.0])
    bound = np.sqrt(np.sum((amp * w**2) ** 2)) * (1 / 125.0) ** 2 / 8
    assert 0.5 * bound <= dt.max() <= bound * (1 + 1e-6)
    # The same path sampled at 5 Hz: linear/geodesic interpolation is visibly
    # worse, so the figures above measure interpolation and not a lookup.
    t5 = np.arange(0.0, 20.2, 0.2)
    dt5, dr5 = errors(PoseTrack(t5, analytic_path(t5)).poses_at(q)[0], analytic_path(q))
    assert dt5.max() > 1e-4 and dr5.max() > 1e-4


def test_constant_screw_motion_is_interpolated_exactly():
    # Constant angular velocity about a fixed axis and constant linear velocity:
    # linear translation and Slerp are both exact, at any fraction between samples.
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    t = np.array([0.0, 0.3, 1.0, 1.2])

    def path(tt):
        tt = np.asarray(tt, dtype=float)
        T = np.tile(np.eye(4), (tt.size, 1, 1))
        T[:, :3, :3] = (Rotation.from_rotvec([0.0, 0.0, 1.0]) * Rotation.from_rotvec(np.outer(0.9 * tt, axis))).as_matrix()
        T[:, :3, 3] = np.array([0.1, 0.2, 0.3]) + np.outer(tt, [0.05, -0.02, 0.01])
        return T

    track = PoseTrack(t, path(t), max_gap=1.0)
    q = np.array([0.1, 0.15, 0.299, 0.65, 1.1, 1.19999])
    poses, ok = track.poses_at(q)
    assert ok.all()
    np.testing.assert_allclose(poses, path(q), atol=1e-12)


def test_midpoint_rotation_follows_the_short_geodesic():
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    T1[:3, 3] = [0.2, 0.0, 0.0]
    track = PoseTrack([0.0, 1.0], [T0, T1], max_gap=1.0)
    mid = track.pose_at(0.5)
    np.testing.assert_allclose(mid[:3, :3], Rotation.from_euler("z", 45, degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], [0.1, 0.0, 0.0], atol=1e-15)
    # A quarter of the way: 22.5 deg (a fraction applied backwards would give 67.5).
    q = track.pose_at(0.25)
    np.testing.assert_allclose(Rotation.from_matrix(q[:3, :3]).as_rotvec(), [0, 0, np.radians(22.5)], atol=1e-12)


def test_outside_span_and_inside_long_gap_are_refused():
    t = np.array([0.0, 0.1, 0.2, 1.2, 1.3])
    T = analytic_path(t)
    track = PoseTrack(t, T, max_gap=0.5)
    assert track.span == (0.0, 1.3)
    for bad in (-1e-9, 1.3 + 1e-9, 0.7, 0.2 + 1e-9, 1.2 - 1e-9, math.nan):
        with pytest.raises(OutOfSpanError):
            track.pose_at(bad)
    with pytest.raises(OutOfSpanError, match="gap of 1.000 s"):
        track.pose_at(0.7)
    with pytest.raises(OutOfSpanError, match="outside"):
        track.pose_at(2.0)
    # The samples at both ends of the gap are poses.
    np.testing.assert_array_equal(track.pose_at(0.2), T[2])
    np.testing.assert_array_equal(track.pose_at(1.2), T[3])
    np.testing.assert_array_equal(track.pose_at(1.3), T[4])
    poses, ok = track.poses_at([-0.5, 0.05, 0.7, 1.25, 5.0])
    np.testing.assert_array_equal(ok, [False, True, False, True, False])
    assert np.isnan(poses[~ok]).all() and np.isfinite(poses[ok]).all()
    # A larger limit bridges the same gap.
    assert PoseTrack(t, T, max_gap=1.5).poses_at([0.7])[1][0]


def test_equal_times_return_the_last_row_and_interpolate_from_it():
    T = analytic_path(np.array([0.0, 1.0, 2.0, 3.0]))
    t = np.array([0.0, 1.0, 1.0, 2.0])
    track = PoseTrack(t, T, max_gap=1.0)
    assert len(track) == 4
    np.testing.assert_array_equal(track.pose_at(1.0), T[2])
    mid = track.pose_at(1.5)
    np.testing.assert_allclose(mid[:3, 3], 0.5 * (T[2, :3, 3] + T[3, :3, 3]), atol=1e-15)
    np.testing.assert_array_equal(track.t, t)
    np.testing.assert_array_equal(track.gripper2base, T)


def test_accessors_are_copies():
    t = np.array([0.0, 1.0])
    T = analytic_path(t)
    track = PoseTrack(t, T)
    track.t[0] = 99.0
    track.gripper2base[0, 0, 3] = 99.0
    T[0, 0, 3] = 42.0  # the caller's array is not shared either
    assert track.span == (0.0, 1.0)
    assert track.pose_at(0.0)[0, 3] == analytic_path(t)[0, 0, 3]


def test_single_sample_track():
    T = analytic_path(np.array([3.0]))
    track = PoseTrack([3.0], T)
    np.testing.assert_array_equal(track.pose_at(3.0), T[0])
    with pytest.raises(OutOfSpanError):
        track.pose_at(3.0001)


@pytest.mark.parametrize(
    "t, poses, match",
    [
        ([0.0, 1.0], np.tile(np.eye(4), (3, 1, 1)), "shape"),
        ([1.0, 0.0], np.tile(np.eye(4), (2, 1, 1)), "non-decreasing"),
        ([0.0, np.inf], np.tile(np.eye(4), (2, 1, 1)), "non-finite"),
        ([0.0, 1.0], np.tile(np.diag([1.0, 1.0, -1.0, 1.0]), (2, 1, 1)), "proper rotation"),
        ([0.0, 1.0], np.tile(2 * np.eye(4), (2, 1, 1)), r"\[0, 0, 0, 1\]"),
    ],
)
def test_bad_input_is_refused(t, poses, match):
    with pytest.raises(ValueError, match=match):
        PoseTrack(t, poses)


def test_bad_max_gap_is_refused():
    with pytest.raises(ValueError, match="max_gap"):
        PoseTrack([0.0, 1.0], np.tile(np.eye(4), (2, 1, 1)), max_gap=0.0)
