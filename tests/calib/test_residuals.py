import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf
from irhandeye.calib.andreff import andreff_solution
from irhandeye.calib.residuals import heldout_rms, rms_ax_xb, rms_truth

from .conftest import make_stream


def heldout_motions(labels, Q, P, used):
    """The oracle: every motion inv(Q_a) Q_b, inv(P_a) P_b of stations a < b whose labels are not a used motion."""
    used = {frozenset(u) for u in used}
    pairs = [(a, b) for a in range(len(labels)) for b in range(a + 1, len(labels))
             if frozenset((labels[a], labels[b])) not in used]
    if not pairs:
        return np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
    return (np.stack([tf.motion(Q[a], Q[b]) for a, b in pairs]), np.stack([tf.motion(P[a], P[b]) for a, b in pairs]))


def test_rms_truth_on_hand_worked_numbers():
    X = tf.make_transform(Rotation.random(random_state=1).as_matrix(), [0.1, 0.0, 0.05])
    eps = 0.01
    X_est = X.copy()
    X_est[:3, :3] = X[:3, :3] @ Rotation.from_rotvec([0, 0, eps]).as_matrix()
    X_est[:3, 3] += [0.003, 0.004, 0.0]
    rr, rt = rms_truth(X_est, X)
    # R (Rz(eps) - I): Frobenius norm^2 = 4 (1 - cos eps), over 9 entries; |dt| = 5 mm over 3 entries.
    assert rr == pytest.approx(math.sqrt(4 * (1 - math.cos(eps)) / 9), rel=1e-9)
    assert rt == pytest.approx(0.005 / math.sqrt(3), rel=1e-12)


def test_ax_xb_residual_zero_for_true_x_and_hand_worked_for_a_translation_offset():
    s = make_stream(np.random.default_rng(2), 6)
    A = tf.motion(s["Q"][:-1], s["Q"][1:])
    B = tf.motion(s["P"][:-1], s["P"][1:])
    rr, rt = rms_ax_xb(s["X"], A, B)
    assert rr < 1e-14 and rt < 1e-14
    delta = np.array([0.002, -0.001, 0.003])
    X2 = s["X"].copy()
    X2[:3, 3] += delta
    rr, rt = rms_ax_xb(X2, A, B)
    # A X' - X' B = [[0, (R_a - I) delta]]: rotation part untouched.
    expected = np.sqrt(np.mean([np.sum(((a[:3, :3] - np.eye(3)) @ delta) ** 2) / 3 for a in A]))
    assert rr < 1e-14
    assert rt == pytest.approx(expected, rel=1e-9)


def test_heldout_residual_exposes_an_overfit_calibration():
    # Two noisy motions: Andreff fits them closely whatever the noise; held-out motions do not agree.
    s = make_stream(np.random.default_rng(4), 10, rot_step=0.3, rot_noise=2e-3, trans_noise=2e-2)
    Q, P = s["Q"], s["P"]
    A = np.stack([tf.motion(Q[0], Q[1]), tf.motion(Q[1], Q[2])])
    B = np.stack([tf.motion(P[0], P[1]), tf.motion(P[1], P[2])])
    X = andreff_solution(A, B).cam2gripper
    own = rms_ax_xb(X, A, B)
    Ah, Bh = heldout_motions(list(range(10)), Q, P, [(0, 1), (1, 2)])
    held = rms_ax_xb(X, Ah, Bh)
    truth_held = rms_ax_xb(s["X"], Ah, Bh)
    assert held[0] > own[0] and held[1] > own[1]
    assert held[0] > truth_held[0]     # the true X fits the held-out motions better than the estimate


def test_heldout_rms_from_stations_equals_the_motion_residual():
    s = make_stream(np.random.default_rng(6), 8, rot_noise=1e-3, trans_noise=1e-2)
    X = s["X"].copy()
    X[:3, :3] = X[:3, :3] @ Rotation.from_rotvec([0.01, -0.02, 0.005]).as_matrix()
    X[:3, 3] += [0.004, 0.0, -0.003]
    labels = list(range(3, 11))
    used = [(3, 4), (6, 4), (9, 10)]
    A, B = heldout_motions(labels, s["Q"], s["P"], used)
    assert len(A) == 28 - 3
    np.testing.assert_allclose(heldout_rms(X, labels, s["Q"], s["P"], used), rms_ax_xb(X, A, B), rtol=1e-12)
    assert all(math.isnan(v) for v in heldout_rms(X, [1, 2], s["Q"][:2], s["P"][:2], [(1, 2)]))
