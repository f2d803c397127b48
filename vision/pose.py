"""Rigid pose of the marker: Kabsch/Umeyama fit, then reprojection refinement.

The 3-D fit (Kabsch with the reflection fix) gives ``marker2cam`` from the
triangulated points; it is then refined by Gauss-Newton on the reprojection
error in *both* rectified images, which weighs the measurements as they were
made (depth from disparity is far noisier than the image position): at a
metre, 0.1 degree of rotation moves the camera position in the marker frame
by 1.7 mm, so the 3-D fit alone is not enough.

Rectified images make the refinement distortion free: a point ``Y`` of the
rectified left frame projects to ``(fx Y1 + t1)/Y3 + cx1, fy Y2/Y3 + cy`` on
the left and ``(fx Y1 + t2)/Y3 + cx2`` on the right, with ``t1, t2 = P1[0,3], P2[0,3]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["kabsch", "kabsch_arrays", "KabschFit", "refine_pose", "RefinedPose", "project_rectified_frame"]

_I4 = np.eye(4)
_I4.setflags(write=False)


@dataclass(frozen=True, eq=False)
class KabschFit:
    """``observed ~ R @ model + t``.

    Attributes
    ----------
    R : (3, 3) proper rotation.
    t : (3,) metres.
    rms : float, metres, RMS residual of the proper fit.
    rms_improper : float, metres, RMS residual of the best *reflecting* fit
        (det -1): far below ``rms`` for a mirrored copy of a 3-D layout.
    """

    R: np.ndarray
    t: np.ndarray
    rms: float
    rms_improper: float

    @property
    def transform(self) -> np.ndarray:
        T = _I4.copy()
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T


def kabsch(model, observed) -> KabschFit:
    """Least-squares rigid transform taking ``model`` points onto ``observed``.

    Parameters
    ----------
    model, observed : (k, 3) float, k >= 3, metres.

    Returns
    -------
    KabschFit with the proper rotation (det +1, Umeyama's reflection fix).
    """
    A = np.asarray(model, dtype=float).reshape(-1, 3)
    B = np.asarray(observed, dtype=float).reshape(-1, 3)
    if len(A) != len(B) or len(A) < 3:
        raise ValueError(f"kabsch: need k >= 3 matching points, got {len(A)} and {len(B)}")
    R, t, rms, rms_improper = kabsch_arrays(A, B)
    return KabschFit(R=R, t=t, rms=rms, rms_improper=rms_improper)


def kabsch_arrays(A, B):
    """:func:`kabsch` without the checks, for the per-frame loop.

    Parameters
    ----------
    A, B : (k, 3) float64 ndarray, k >= 3, metres (``B ~ R A + t``).

    Returns
    -------
    R : (3, 3), t : (3,), rms : float, rms_improper : float (see :class:`KabschFit`).
    """
    import cv2

    k = len(A)
    # both point sets centred in one go: [A | B] is (k, 6)
    AB = np.concatenate((A, B), axis=1)
    c = AB.sum(0) / k
    AB -= c
    A0 = AB[:, :3]
    S, U, Vt = cv2.SVDecomp(AB[:, 3:].T @ A0)
    M = U @ Vt
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M.tolist()
    s0, s1, s2 = S.ravel().tolist()
    # det of an orthogonal 3x3 matrix: (row0 x row1) . row2
    if (m01 * m12 - m02 * m11) * m20 + (m02 * m10 - m00 * m12) * m21 + (m00 * m11 - m01 * m10) * m22 > 0:
        R = M
        s_proper, s_improper = s0 + s1 + s2, s0 + s1 - s2
    else:
        U[:, 2] *= -1.0
        R = U @ Vt
        s_proper, s_improper = s0 + s1 - s2, s0 + s1 + s2
    t = c[3:] - R @ c[:3]
    e_total = float(np.vdot(AB, AB))
    return (R, t, max(e_total - 2.0 * s_proper, 0.0) ** 0.5 / k ** 0.5,
            max(e_total - 2.0 * s_improper, 0.0) ** 0.5 / k ** 0.5)


def project_rectified_frame(Y, P1, P2):
    """Project (k, 3) points of the rectified left frame; returns (k, 4) [ul, vl, ur, vr]."""
    fx, fy = P1[0, 0], P1[1, 1]
    z = Y[:, 2]
    v = fy * Y[:, 1] / z + P1[1, 2]
    ul = (fx * Y[:, 0] + P1[0, 3]) / z + P1[0, 2]
    ur = (fx * Y[:, 0] + P2[0, 3]) / z + P2[0, 2]
    return np.stack([ul, v, ur, v], axis=1)


@dataclass(frozen=True, eq=False)
class RefinedPose:
    """Result of :func:`refine_pose`.

    Attributes
    ----------
    marker2rect : (4, 4)  marker frame -> rectified left frame.
    residuals_px : (k, 4) [ul, vl, ur, vr] reprojection residuals, pixels.
    rms_px : float
    iterations : int
    converged : bool
    """

    marker2rect: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    iterations: int
    converged: bool


def refine_pose(marker2rect, model, obs, P1, P2, *, iterations: int = 3, tol: float = 3e-3) -> RefinedPose:
    """Gauss-Newton on the reprojection error in both rectified images.

    The two row measurements of a rectified pair see the same ``fy Y2 / Y3``,
    so they enter as their mean with weight 2 (the same least-squares problem,
    three rows per LED instead of four). Updates are left-multiplied,
    ``T <- exp([w, d]) T`` (rotation by ``cv2.Rodrigues``).

    Parameters
    ----------
    marker2rect : (4, 4) initial pose, marker -> rectified left frame.
    model : (k, 3) LED positions, marker frame, metres.
    obs : (k, 4) observed rectified [ul, vl, ur, vr], pixels.
    P1, P2 : (3, 4) rectified projections.
    iterations : int
        Gauss-Newton steps at most.
    tol : float
        Stop after a step smaller than this (rad, m): Gauss-Newton converges
        quadratically here, so the next step would be ~tol^2 (from a Kabsch
        start the first step is ~1e-3 and leaves the pose within 1e-6 rad and
        1 um of the optimum; pass a tiny ``tol`` to iterate to the end).

    Returns
    -------
    RefinedPose
    """
    import cv2

    R = np.array(marker2rect[:3, :3], dtype=float)
    t = np.array(marker2rect[:3, 3], dtype=float)
    X = np.asarray(model, dtype=float)
    o = np.asarray(obs, dtype=float).reshape(-1, 4)
    fx, fy = float(P1[0, 0]), float(P1[1, 1])
    cx1, cy, cx2 = float(P1[0, 2]), float(P1[1, 2]), float(P2[0, 2])
    t12 = np.array([[float(P1[0, 3])], [float(P2[0, 3])]])
    k = len(X)
    w2 = np.sqrt(2.0)
    # observations as rows: u left, u right (principal points removed), mean row
    ouu = o[:, 0::2].T - np.array([[cx1], [cx2]])
    ov = 0.5 * (o[:, 1] + o[:, 3]) - cy
    # Jacobian rows [u left, u right, row * sqrt 2] x LED x (rotation, translation)
    J = np.zeros((3, k, 6))
    converged = False
    it = 0
    for it in range(1, iterations + 1):
        x, y, z = (X @ R.T + t).T
        iz = 1.0 / z
        puu = (fx * x + t12) * iz  # (2, k): projections minus the principal points
        pv = (fy * iz) * y
        cuu = -puu * iz
        cv = -pv * iz
        a0 = fx * iz
        a1 = (w2 * fy) * iz
        # d(projection)/dY rows a, rotation columns Y x a, translation columns a
        # u (left and right): a = (a0, 0, c)
        J[:2, :, 0] = y * cuu
        J[:2, :, 1] = fx - x * cuu
        J[:2, :, 2] = -y * a0
        J[:2, :, 3] = a0
        J[:2, :, 5] = cuu
        # row (weight sqrt 2): a = (0, a1, sqrt2 cv)
        wcv = w2 * cv
        J[2, :, 0] = y * wcv - w2 * fy
        J[2, :, 1] = -x * wcv
        J[2, :, 2] = x * a1
        J[2, :, 4] = a1
        J[2, :, 5] = wcv
        r = np.concatenate((puu - ouu, (w2 * (pv - ov))[None]))
        Jf = J.reshape(-1, 6)
        ok, sol = cv2.solve(Jf.T @ Jf, Jf.T @ r.reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            break
        delta = -sol.ravel()
        dR, _ = cv2.Rodrigues(delta[:3])
        R = dR @ R
        t = dR @ t + delta[3:]
        if abs(delta).max() < tol:
            converged = True
            break
    T = _I4.copy()
    T[:3, :3] = R
    T[:3, 3] = t
    # residuals [ul, vl, ur, vr] at the final pose
    x, y, z = (X @ R.T + t).T
    iz = 1.0 / z
    v = (fy * iz) * y + cy
    puu = (fx * x + t12) * iz
    res = np.empty((k, 4))
    res[:, 0] = puu[0] + cx1
    res[:, 2] = puu[1] + cx2
    res[:, 1] = v
    res[:, 3] = v
    res -= o
    return RefinedPose(T, res, float(np.sqrt(np.vdot(res, res) / res.size)), it, converged)
