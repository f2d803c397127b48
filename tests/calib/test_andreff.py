import cv2
import numpy as np
import pytest

from irhandeye.calib import transforms as tf
from irhandeye.calib.andreff import andreff_solution

from .conftest import all_pair_motions, make_stream


def solve_andreff(A, B):
    """X of Andreff's solution, where the motions determine it."""
    sol = andreff_solution(A, B)
    assert sol.degenerate_reason() is None, sol.degenerate_reason()
    return sol.cam2gripper


def opencv_andreff(Q, P):
    """cv2.calibrateHandEye on absolute poses: gripper2base = Q, target2cam = inv(cam2marker)."""
    target2cam = tf.invert(P)
    R, t = cv2.calibrateHandEye(list(Q[:, :3, :3]), list(Q[:, :3, 3]),
                                list(target2cam[:, :3, :3]), list(target2cam[:, :3, 3]),
                                method=cv2.CALIB_HAND_EYE_ANDREFF)
    return tf.make_transform(R, t.ravel())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_agrees_with_opencv_andreff_on_noise_free_data(seed):
    s = make_stream(np.random.default_rng(seed), 8, rot_step=0.4, trans_step=0.05)
    A, B = all_pair_motions(s["Q"], s["P"])       # the same 28 pairs OpenCV forms
    X = solve_andreff(A, B)
    X_cv = opencv_andreff(s["Q"], s["P"])
    np.testing.assert_allclose(X, X_cv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(X, s["X"], rtol=0, atol=1e-9)


def test_two_pairs_recover_x_exactly():
    s = make_stream(np.random.default_rng(7), 3, rot_step=0.5)
    Q, P = s["Q"], s["P"]
    A = np.stack([tf.motion(Q[0], Q[1]), tf.motion(Q[1], Q[2])])
    B = np.stack([tf.motion(P[0], P[1]), tf.motion(P[1], P[2])])
    np.testing.assert_allclose(solve_andreff(A, B), s["X"], atol=1e-10)


def test_convention_swapping_roles_gives_inverse_not_x():
    s = make_stream(np.random.default_rng(3), 6, rot_step=0.4)
    A, B = all_pair_motions(s["Q"], s["P"])
    # Swapping gripper and camera motions solves B Y = Y A, i.e. Y = inv(X) = gripper2cam.
    Y = solve_andreff(B, A)
    np.testing.assert_allclose(Y, tf.invert(s["X"]), atol=1e-9)
    assert not np.allclose(Y, s["X"], atol=1e-3)
    # Feeding base2gripper instead of gripper2base (src and dst swapped) does not give X.
    A_wrong, _ = all_pair_motions(tf.invert(s["Q"]), s["P"])
    X_wrong = andreff_solution(A_wrong, B).cam2gripper
    assert tf.rotation_error_deg(X_wrong, s["X"]) > 1.0


def test_noisy_data_close_to_truth_and_to_opencv():
    s = make_stream(np.random.default_rng(11), 12, rot_step=0.4, rot_noise=1e-3, trans_noise=1e-3)
    A, B = all_pair_motions(s["Q"], s["P"])
    X = solve_andreff(A, B)
    X_cv = opencv_andreff(s["Q"], s["P"])
    assert tf.rotation_error_deg(X, s["X"]) < 0.5
    assert tf.rotation_error_deg(X, X_cv) < 0.5
    assert 0 < tf.rotation_error_deg(X, s["X"])  # noise does perturb it


@pytest.mark.parametrize("motion,why", [("translation", "no rotation"),
                                         ("one-axis", "single axis"),
                                         ("still", "no rotation")])
def test_degenerate_motions_are_named(motion, why):
    s = make_stream(np.random.default_rng(5), 6, motion=motion)
    A, B = all_pair_motions(s["Q"], s["P"])
    assert why in andreff_solution(A, B).degenerate_reason()


def test_bad_input():
    with pytest.raises(ValueError, match="at least 2"):
        andreff_solution(np.eye(4)[None], np.eye(4)[None])
    with pytest.raises(ValueError, match="shape"):
        andreff_solution(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))
    bad = np.tile(np.eye(4), (2, 1, 1))
    bad[0, 0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        andreff_solution(bad, np.tile(np.eye(4), (2, 1, 1)))
