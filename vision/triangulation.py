"""Triangulation of rectified stereo pairs into the (left) camera frame.

Closed form for rectified rows: with ``P1 = [f 0 cx1 t1; 0 f cy 0; 0 0 1 0]``
and ``P2 = [f 0 cx2 t2; 0 f cy 0; 0 0 1 0]`` a point ``(X, Y, Z)`` of the
rectified left frame projects to ``xl = (f X + t1)/Z + cx1``,
``xr = (f X + t2)/Z + cx2`` and ``y = f Y / Z + cy`` in both images, so
``Z = (t1 - t2) / ((xl - cx1) - (xr - cx2))``. The row is the mean of both
rows. Points go back to the camera frame with ``R1``: ``x_rect = R1 x_cam``,
so ``x_cam = R1^T x_rect``. The per-frame pipeline triangulates its stereo
candidates with :func:`triangulate_pairs` (the closed form as one linear map,
:func:`rectified_triangulation_matrix`; compiled or numpy).
"""

from __future__ import annotations

import numpy as np

from irhandeye.vision.jit import check_backend, njit

__all__ = ["triangulate_rectified", "rectified_triangulation_matrix", "triangulate_pairs"]


def triangulate_rectified(left, right, P1, P2) -> np.ndarray:
    """Points in the rectified left frame from rectified pixel pairs.

    Parameters
    ----------
    left, right : (n, 2) float
        Rectified pixel positions of the same points in the left/right image.
    P1, P2 : (3, 4) float
        Rectified projections (``cv2.stereoRectify``), horizontal rig.

    Returns
    -------
    (n, 3) float, metres, rectified left frame. Points with no disparity
    come out non-finite.
    """
    L = np.asarray(left, dtype=float).reshape(-1, 2)
    R = np.asarray(right, dtype=float).reshape(-1, 2)
    P1 = np.asarray(P1, dtype=float)
    P2 = np.asarray(P2, dtype=float)
    fx, fy = P1[0, 0], P1[1, 1]
    cx1, cy, t1 = P1[0, 2], P1[1, 2], P1[0, 3]
    cx2, t2 = P2[0, 2], P2[0, 3]
    dl = L[:, 0] - cx1
    dr = R[:, 0] - cx2
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = (t1 - t2) / (dl - dr)
    X = (dl * Z - t1) / fx
    Y = (0.5 * (L[:, 1] + R[:, 1]) - cy) * Z / fy
    return np.stack([X, Y, Z], axis=1)


def rectified_triangulation_matrix(P1, P2) -> np.ndarray:
    """(4, 5) matrix ``M``: homogeneous points of the rectified left frame from
    rectified pixel pairs, ``(X W, Y W, Z W, W) = M @ (xl, yl, xr, yr, 1)``.

    The closed form of :func:`triangulate_rectified` as one linear map, with
    ``W = d / (t1 - t2)`` for the disparity ``d = (xl - cx1) - (xr - cx2)``
    (so ``Z = 1 / W``) and the row the mean of both rows.
    """
    P1 = np.asarray(P1, dtype=float)
    P2 = np.asarray(P2, dtype=float)
    fx, fy = P1[0, 0], P1[1, 1]
    cx1, cy, t1 = P1[0, 2], P1[1, 2], P1[0, 3]
    cx2, t2 = P2[0, 2], P2[0, 3]
    b = t1 - t2
    # W = (xl - xr - (cx1 - cx2)) / b;  X W = ((xl - cx1) - t1 W) / fx;  Y W = (y - cy) / fy;  Z W = 1
    w = np.array([1.0 / b, 0.0, -1.0 / b, 0.0, -(cx1 - cx2) / b])
    xw = (np.array([1.0, 0.0, 0.0, 0.0, -cx1]) - t1 * w) / fx
    yw = np.array([0.0, 0.5, 0.0, 0.5, -cy]) / fy
    zw = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    return np.stack([xw, yw, zw, w])


def triangulate_pairs(left, right, il, ir, P1, P2, *, backend: str = "compiled", matrix=None):
    """Observations and points of the rectified left frame of stereo pairs.

    Parameters
    ----------
    left, right : (nl, 2), (nr, 2) float64 ndarray, rectified pixels.
    il, ir : (k,) int64 ndarray, the pairs (``vision.stereo.plausible_pairs``).
    P1, P2 : (3, 4) float64, rectified projections.
    backend : {"compiled", "numpy"}
        The kernel (the closed form as the linear map of
        :func:`rectified_triangulation_matrix`) or :func:`triangulate_rectified`.
    matrix : (4, 5) float64 C-contiguous, optional
        ``rectified_triangulation_matrix(P1, P2)``, computed once by a caller that
        triangulates many frames.

    Returns
    -------
    O : (k, 4) float64, pixels, ``[ul, vl, ur, vr]`` of each pair.
    Xr : (k, 3) float64, metres, rectified left frame (non-finite without disparity).
    """
    if check_backend(backend) == "compiled":
        M = matrix if matrix is not None else np.ascontiguousarray(rectified_triangulation_matrix(P1, P2))
        return _triangulate_pairs(left, right, il, ir, M)
    return np.concatenate([left[il], right[ir]], axis=1), triangulate_rectified(left[il], right[ir], P1, P2)


@njit
def _triangulate_pairs(L, R, il, ir, M):
    """:func:`triangulate_pairs`, compiled."""
    k = il.shape[0]
    O = np.empty((k, 4))
    Xr = np.empty((k, 3))
    h = np.empty(4)
    for i in range(k):
        O[i, 0], O[i, 1] = L[il[i], 0], L[il[i], 1]
        O[i, 2], O[i, 3] = R[ir[i], 0], R[ir[i], 1]
        for c in range(4):
            h[c] = M[c, 4] + O[i, 0] * M[c, 0] + O[i, 1] * M[c, 1] + O[i, 2] * M[c, 2] + O[i, 3] * M[c, 3]
        for c in range(3):
            Xr[i, c] = h[c] / h[3]
    return O, Xr
