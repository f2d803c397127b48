"""Triangulation of rectified stereo pairs into the (left) camera frame.

Closed form for rectified rows: with ``P1 = [f 0 cx1 t1; 0 f cy 0; 0 0 1 0]``
and ``P2 = [f 0 cx2 t2; 0 f cy 0; 0 0 1 0]`` a point ``(X, Y, Z)`` of the
rectified left frame projects to ``xl = (f X + t1)/Z + cx1``,
``xr = (f X + t2)/Z + cx2`` and ``y = f Y / Z + cy`` in both images, so
``Z = (t1 - t2) / ((xl - cx1) - (xr - cx2))``. The row is the mean of both
rows. Points go back to the camera frame with ``R1``: ``x_rect = R1 x_cam``,
so ``x_cam = R1^T x_rect``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["triangulate_rectified", "rectified_to_camera", "triangulate", "rectified_triangulation_matrix"]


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


def rectified_to_camera(points_rect, R1) -> np.ndarray:
    """``x_cam = R1^T x_rect`` for (n, 3) points (metres)."""
    return np.asarray(points_rect, dtype=float).reshape(-1, 3) @ np.asarray(R1, dtype=float)


def triangulate(rig, left, right) -> np.ndarray:
    """Triangulate rectified pixel pairs of ``rig`` into the left camera frame.

    Parameters
    ----------
    rig : vision.rig.StereoRig
    left, right : (n, 2) float, rectified pixels.

    Returns
    -------
    (n, 3) float, metres, left camera frame.
    """
    return rectified_to_camera(triangulate_rectified(left, right, rig.P1, rig.P2), rig.R1)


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
