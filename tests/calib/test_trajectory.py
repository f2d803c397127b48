"""The robot trajectory (calib.trajectory): interpolation, velocity and the one gap rule, against analytic paths."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.trajectory import MAX_GAP_S, Trajectory


def screw_path(t):
    """A constant screw motion: rotation about a fixed axis at 0.4 rad/s, translation at (0.1, -0.05, 0.02) m/s."""
    t = np.asarray(t, dtype=float)
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, :3] = (Rotation.from_rotvec([0.2, -0.1, 0.3]) *
                      Rotation.from_rotvec(np.outer(t, [0.0, 0.4, 0.0]))).as_matrix()
    out[:, :3, 3] = np.array([0.5, 0.1, 0.3]) + np.outer(t, [0.1, -0.05, 0.02])
    return out


def test_velocity_is_the_body_rate_and_the_linear_rate_of_the_path():
    t = np.arange(0.0, 3.0, 0.008)
    traj = Trajectory(t, screw_path(t), 0.12)
    ts = np.array([0.0013, 1.5071, 2.9])
    R, p, omega, v, ok = traj.at(ts)
    assert ok.all()
    np.testing.assert_allclose(omega, np.tile([0.0, 0.4, 0.0], (3, 1)), atol=1e-12)   # body frame: R' = R [w]x
    np.testing.assert_allclose(v, np.tile([0.1, -0.05, 0.02], (3, 1)), atol=1e-12)
    np.testing.assert_allclose(R, screw_path(ts)[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(p, screw_path(ts)[:, :3, 3], atol=1e-12)
    # the base-frame rate differs: the test would catch the other convention
    world = Rotation.from_matrix(screw_path(ts + 1e-6)[:, :3, :3] @ np.swapaxes(R, 1, 2)).as_rotvec() / 1e-6
    assert np.abs(world - omega).max() > 1e-3


def test_the_gap_rule_gives_a_pose_at_a_sample_and_no_velocity_across_a_gap():
    t = np.array([0.0, 0.1, 0.2, 1.0, 1.1])
    traj = Trajectory(t, screw_path(t))
    assert traj.max_gap_s == MAX_GAP_S == 0.5
    poses, ok = traj.poses_at([0.15, 0.2, 0.6, 1.0, 1.05, -0.1, 1.2])
    assert ok.tolist() == [True, True, False, True, True, False, False]
    assert np.array_equal(poses[1], screw_path(t)[2])          # a sample's own row, bit for bit
    assert np.isnan(poses[2]).all()
    _, vok = traj.segment([0.15, 0.2, 0.6, 1.0, 1.1])
    assert vok.tolist() == [True, False, False, True, True]    # 0.2 starts the 0.8 s gap: no velocity there
    assert "gap of 0.800 s" in traj.why_not(0.6) and "outside" in traj.why_not(2.0) and traj.why_not(0.2) == ""
    assert Trajectory(t, screw_path(t), math.inf).poses_at([0.6])[1][0]


def test_equal_times_keep_the_last_row():
    t = np.array([0.0, 1.0, 1.0, 2.0])
    T = screw_path([0.0, 0.7, 1.0, 2.0])
    traj = Trajectory(t, T, 1.5)
    assert np.array_equal(traj.poses_at([1.0])[0][0], T[2])
    assert len(traj) == 4 and traj.knot_t.tolist() == [0.0, 1.0, 2.0]
    mid = traj.poses_at([0.5])[0][0]
    np.testing.assert_allclose(mid[:3, 3], (T[0, :3, 3] + T[2, :3, 3]) / 2, atol=1e-15)


def test_bad_input_is_refused():
    with pytest.raises(HandeyeError, match="non-decreasing"):
        Trajectory([1.0, 0.0], screw_path([0.0, 1.0]))
    bad = screw_path([0.0, 1.0])
    bad[1, 0, 0] += 1e-3
    with pytest.raises(HandeyeError, match=r"gripper2base\[1\]: rotation block"):
        Trajectory([0.0, 1.0], bad)
    with pytest.raises(HandeyeError, match="max_gap_s"):
        Trajectory([0.0, 1.0], screw_path([0.0, 1.0]), 0.0)
