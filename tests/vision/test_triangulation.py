"""Triangulation against cv2.triangulatePoints, and the R1 convention."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.vision.rig import make_rig
from irhandeye.vision.triangulation import rectified_triangulation_matrix, triangulate_pairs, triangulate_rectified

K1 = np.array([[930.0, 0.0, 378.7], [0.0, 963.5, 288.4], [0.0, 0.0, 1.0]])
K2 = np.array([[936.0, 0.0, 371.0], [0.0, 969.0, 292.2], [0.0, 0.0, 1.0]])


def _rig(toe_in=5.0):
    R = Rotation.from_euler("YXZ", [-toe_in, 0.3, -0.2], degrees=True).as_matrix().T
    T = -R @ np.array([0.14, 0.002, -0.001])
    return make_rig(image_size=(752, 582), K1=K1, D1=np.array([-0.1, 0.05, 0, 0, 0]), K2=K2,
                    D2=np.array([-0.08, 0.03, 0, 0, 0]), R=R, T=T)


def test_matches_cv2_triangulatepoints_with_noise():
    rig = _rig()
    rng = np.random.default_rng(4)
    X = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.5], (40, 3))
    l, r = rig.project_rectified(X)
    l = l + rng.normal(0, 0.2, l.shape)
    r = r + rng.normal(0, 0.2, r.shape)
    ours = triangulate_rectified(l, r, rig.P1, rig.P2)
    h = cv2.triangulatePoints(rig.P1, rig.P2, l.T, r.T)
    ref = (h[:3] / h[3]).T
    # both are exact on the rows' mean; the DLT weighs the rows slightly differently
    np.testing.assert_allclose(ours, ref, atol=2e-4 * np.abs(ref).max())
    # exact projections: identical to rounding
    l0, r0 = rig.project_rectified(X)
    h0 = cv2.triangulatePoints(rig.P1, rig.P2, l0.T, r0.T)
    np.testing.assert_allclose(triangulate_rectified(l0, r0, rig.P1, rig.P2), (h0[:3] / h0[3]).T, atol=1e-9)


def test_points_come_back_in_the_left_camera_frame():
    rig = _rig()
    rng = np.random.default_rng(5)
    X = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.5], (10, 3))
    left_raw, right_raw = rig.project_raw(X)
    l = rig.rectify_points(left_raw, "left")
    r = rig.rectify_points(right_raw, "right")
    # x_cam = R1^T x_rect, i.e. rows times R1
    np.testing.assert_allclose(triangulate_rectified(l, r, rig.P1, rig.P2) @ rig.R1, X, atol=1e-7)
    # the rectified frame is not the camera frame (toe-in): R1 matters
    Xr = triangulate_rectified(l, r, rig.P1, rig.P2)
    assert np.abs(Xr - X).max() > 0.01
    assert np.abs(Xr @ rig.R1.T - X).max() > 0.01  # R1 instead of R1^T is wrong
    # swapped images give no points in front of the rig
    assert np.all(triangulate_rectified(r, l, rig.P1, rig.P2)[:, 2] < 0)


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_pairs_are_triangulated_as_cv2_triangulatepoints(backend):
    """The pipeline's step (candidate pairs through the linear map) against the closed form
    and cv2.triangulatePoints, on exact and noisy projections; the observations are the pairs'."""
    rig = _rig()
    rng = np.random.default_rng(6)
    M = np.ascontiguousarray(rectified_triangulation_matrix(rig.P1, rig.P2))
    X = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.5], (12, 3))
    L, R = rig.project_rectified(X)
    L = L + rng.normal(0, 0.1, L.shape)
    R = R + rng.normal(0, 0.1, R.shape)
    il = rng.permutation(12)[:8].astype(np.int64)
    ir = il.copy()
    O, Xr = triangulate_pairs(L, R, il, ir, rig.P1, rig.P2, backend=backend, matrix=M)
    np.testing.assert_array_equal(O, np.hstack([L[il], R[ir]]))
    np.testing.assert_allclose(Xr, triangulate_rectified(L[il], R[ir], rig.P1, rig.P2), rtol=1e-12, atol=1e-12)
    h = cv2.triangulatePoints(rig.P1, rig.P2, L[il].T, R[ir].T)
    np.testing.assert_allclose(Xr, (h[:3] / h[3]).T, atol=2e-4 * np.abs(Xr).max())
    # no candidates: empty arrays
    O0, X0 = triangulate_pairs(L, R, il[:0], ir[:0], rig.P1, rig.P2, backend=backend)
    assert O0.shape == (0, 4) and X0.shape == (0, 3)
