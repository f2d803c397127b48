import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf


def random_transform(rng):
    return tf.make_transform(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(),
                             rng.uniform(-1, 1, 3))


def test_invert_round_trip():
    rng = np.random.default_rng(0)
    T = random_transform(rng)
    np.testing.assert_allclose(tf.invert(T) @ T, np.eye(4), atol=1e-12)
    stack = np.stack([random_transform(rng) for _ in range(5)])
    np.testing.assert_allclose(tf.invert(stack) @ stack, np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)


def test_pose_vector_convention_maps_tool_point_to_base():
    # A TCP 0.5 m along base x, rotated 90 deg about base z: the tool's own x axis
    # points along base y, so the tool point (0.1, 0, 0) sits at base (0.5, 0.1, 0).
    gripper2base = tf.pose_vector_to_matrix([0.5, 0.0, 0.0, 0.0, 0.0, np.pi / 2])
    p_base = gripper2base @ np.array([0.1, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(p_base[:3], [0.5, 0.1, 0.0], atol=1e-12)
    # Swapping src and dst (using base2gripper) must not give the same point.
    p_swapped = tf.invert(gripper2base) @ np.array([0.1, 0.0, 0.0, 1.0])
    assert not np.allclose(p_swapped[:3], [0.5, 0.1, 0.0], atol=1e-3)


def test_pose_vector_round_trip_and_batch():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-1, 1, (10, 3)),
                             Rotation.random(10, random_state=2).as_rotvec()])
    T = tf.pose_vector_to_matrix(poses)
    assert T.shape == (10, 4, 4)
    back = tf.matrix_to_pose_vector(T)
    np.testing.assert_allclose(tf.pose_vector_to_matrix(back), T, atol=1e-12)


def test_quaternion_is_scalar_last():
    R = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()
    q = tf.matrix_to_quaternion_xyzw(R)
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-12)  # SciPy reads it back


def test_motion_satisfies_ax_equals_xb():
    rng = np.random.default_rng(3)
    cam2gripper = random_transform(rng)
    marker2base = random_transform(rng)
    g = [random_transform(rng) for _ in range(2)]
    cam2marker = [tf.invert(marker2base) @ q @ cam2gripper for q in g]
    A = tf.motion(g[0], g[1])
    B = tf.motion(cam2marker[0], cam2marker[1])
    np.testing.assert_allclose(A @ cam2gripper, cam2gripper @ B, atol=1e-12)
    # The other direction of X does not solve it.
    assert not np.allclose(A @ tf.invert(cam2gripper), tf.invert(cam2gripper) @ B, atol=1e-6)


def test_angles():
    R = Rotation.from_rotvec([0.3, 0.0, 0.0]).as_matrix()
    assert tf.rotation_angle(R) == pytest.approx(0.3)
    np.testing.assert_allclose(tf.rotation_axis(R), [1, 0, 0], atol=1e-12)
    assert np.arctan2(*tf.axes_sin_cos_unchecked([1, 0, 0], [0, 1, 0])) == pytest.approx(np.pi / 2)
    assert np.arctan2(*tf.axes_sin_cos_unchecked([1, 0, 0], [1, 1e-9, 0])) == pytest.approx(1e-9)
    np.testing.assert_allclose(tf.rotation_axis(np.eye(3)), 0.0)


def test_as_transform_rejects_bad_input():
    with pytest.raises(ValueError, match="4x4"):
        tf.as_transform(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        tf.as_transform(bad)
    refl = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="proper rotation"):
        tf.as_transform(refl)


def test_as_transform_checks_a_stack_and_names_the_first_bad_one():
    rng = np.random.default_rng(5)
    stack = np.stack([random_transform(rng) for _ in range(4)])
    out = tf.as_transform(stack, "poses")
    assert out.shape == (4, 4, 4) and out is not stack and np.array_equal(out, stack)
    bad = stack.copy()
    bad[2, :3, :3] *= 1.0 + 3 * tf.RIGID_TOL
    with pytest.raises(ValueError, match=r"poses\[2\]: rotation block"):
        tf.as_transform(bad, "poses")
    assert np.array_equal(tf.as_transform(bad, "poses", strict_check=False), bad)   # the fast path: shape, finite
    bad[1, 0, 3] = np.inf
    with pytest.raises(ValueError, match=r"poses\[1\]: non-finite"):
        tf.as_transform(bad, "poses", strict_check=False)


def test_the_scalar_fast_path_and_the_validator_agree_on_the_one_tolerance():
    rng = np.random.default_rng(6)
    T = random_transform(rng)
    for scale in (0.3, 0.9, 1.1, 3.0):
        for where in ((0, 0), (0, 1), (2, 1)):
            bad = T.copy()
            bad[where] += scale * tf.RIGID_TOL / max(abs(T[where]), 0.5) / 2
            err = np.abs(bad[:3, :3].T @ bad[:3, :3] - np.eye(3)).max()   # the rule, written out
            fast = tf.rigid_violation_unchecked(bad.tolist()) is None
            try:
                tf.as_transform(bad)
                full = True
            except ValueError:
                full = False
            assert fast == full == (err <= tf.RIGID_TOL), (scale, where, err)


def test_project_to_rotation_is_the_nearest_rotation_for_one_and_a_stack():
    rng = np.random.default_rng(40)
    R = Rotation.random(5, random_state=1).as_matrix()
    noisy = R + 1e-3 * rng.normal(size=R.shape)
    P = tf.project_to_rotation(noisy)
    for k in range(5):
        U, _, Vt = np.linalg.svd(noisy[k])            # the textbook polar factor
        np.testing.assert_allclose(P[k], U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt, atol=1e-12)
        np.testing.assert_allclose(tf.project_to_rotation(noisy[k]), P[k], atol=1e-15)
    assert np.all(np.linalg.det(P) > 0)
    # a reflection goes to the nearest proper rotation, never to a det -1 matrix
    assert np.linalg.det(tf.project_to_rotation(np.diag([1.0, 1.0, -1.0]))) > 0


@pytest.mark.parametrize("angle_deg", [0.0, 1e-6, 0.5, 90.0, 179.9, 180.0 - 1e-7, 180.0])
def test_relative_angle_is_accurate_near_zero_and_near_pi(angle_deg):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R1 = Rotation.from_rotvec([0.2, 0.1, -0.4]).as_matrix()
    R2 = R1 @ Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    got = tf.relative_angle_unchecked(R1.tolist(), R2.tolist())
    assert np.degrees(got) == pytest.approx(angle_deg, abs=1e-9)


def test_rigid_violation_names_what_is_wrong():
    T = np.eye(4)
    assert tf.rigid_violation_unchecked(T.tolist()) is None
    bad = T.copy(); bad[0, 0] = np.nan
    assert "non-finite" in tf.rigid_violation_unchecked(bad.tolist())
    bad = T.copy(); bad[3, 0] = 1.0
    assert "last row" in tf.rigid_violation_unchecked(bad.tolist())
    bad = np.diag([1.0, 1.0, -1.0, 1.0])
    assert "proper rotation" in tf.rigid_violation_unchecked(bad.tolist())
    bad = T.copy(); bad[0, 1] = 1e-3
    assert "proper rotation" in tf.rigid_violation_unchecked(bad.tolist())
