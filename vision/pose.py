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

__all__ = ["kabsch", "KabschFit", "refine_pose", "RefinedPose", "project_rectified_frame"]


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
        T = np.eye(4)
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
    ca = A.mean(0)
    cb = B.mean(0)
    A0 = A - ca
    B0 = B - cb
    U, S, Vt = np.linalg.svd(B0.T @ A0)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    Dm = np.diag([1.0, 1.0, d])
    R = U @ Dm @ Vt
    t = cb - R @ ca
    k = len(A)
    e_total = (A0 * A0).sum() + (B0 * B0).sum()
    s_all = S[0] + S[1] + S[2]
    s_flip = S[0] + S[1] - S[2]
    proper = max(e_total - 2.0 * (s_all if d > 0 else s_flip), 0.0)
    improper = max(e_total - 2.0 * (s_flip if d > 0 else s_all), 0.0)
    return KabschFit(R=R, t=t, rms=float(np.sqrt(proper / k)), rms_improper=float(np.sqrt(improper / k)))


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


def _skew_rows(Y):
    """(k, 3, 3) matrices -[Y]x (derivative of exp(w) Y with respect to w at 0)."""
    k = len(Y)
    S = np.zeros((k, 3, 3))
    S[:, 0, 1] = Y[:, 2]
    S[:, 0, 2] = -Y[:, 1]
    S[:, 1, 0] = -Y[:, 2]
    S[:, 1, 2] = Y[:, 0]
    S[:, 2, 0] = Y[:, 1]
    S[:, 2, 1] = -Y[:, 0]
    return S


def refine_pose(marker2rect, model, obs, P1, P2, *, iterations: int = 8, tol: float = 1e-10) -> RefinedPose:
    """Gauss-Newton on the reprojection error in both rectified images.

    Parameters
    ----------
    marker2rect : (4, 4) initial pose, marker -> rectified left frame.
    model : (k, 3) LED positions, marker frame, metres.
    obs : (k, 4) observed rectified [ul, vl, ur, vr], pixels.
    P1, P2 : (3, 4) rectified projections.
    iterations : int
    tol : float, stop when the update (rad, m) is below this.

    Returns
    -------
    RefinedPose
    """
    from scipy.spatial.transform import Rotation

    R = np.array(marker2rect[:3, :3], dtype=float)
    t = np.array(marker2rect[:3, 3], dtype=float)
    X = np.asarray(model, dtype=float)
    o = np.asarray(obs, dtype=float).reshape(-1, 4)
    P1 = np.asarray(P1, dtype=float)
    P2 = np.asarray(P2, dtype=float)
    fx, fy = P1[0, 0], P1[1, 1]
    t1, t2 = P1[0, 3], P2[0, 3]
    k = len(X)
    converged = False
    it = 0
    J = np.zeros((k, 4, 6))
    for it in range(1, iterations + 1):
        Y = X @ R.T + t
        r = project_rectified_frame(Y, P1, P2) - o
        z = Y[:, 2]
        iz = 1.0 / z
        iz2 = iz * iz
        # d(projection)/dY, (k, 4, 3)
        dP = np.zeros((k, 4, 3))
        dP[:, 0, 0] = fx * iz
        dP[:, 0, 2] = -(fx * Y[:, 0] + t1) * iz2
        dP[:, 1, 1] = fy * iz
        dP[:, 1, 2] = -fy * Y[:, 1] * iz2
        dP[:, 2, 0] = fx * iz
        dP[:, 2, 2] = -(fx * Y[:, 0] + t2) * iz2
        dP[:, 3] = dP[:, 1]
        J[:, :, :3] = dP @ _skew_rows(Y)
        J[:, :, 3:] = dP
        Jf = J.reshape(-1, 6)
        rf = r.reshape(-1)
        delta = -np.linalg.solve(Jf.T @ Jf + 1e-12 * np.eye(6), Jf.T @ rf)
        dR = Rotation.from_rotvec(delta[:3]).as_matrix()
        R = dR @ R
        t = dR @ t + delta[3:]
        if np.abs(delta).max() < tol:
            converged = True
            break
    Y = X @ R.T + t
    r = project_rectified_frame(Y, P1, P2) - o
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return RefinedPose(T, r, float(np.sqrt((r * r).mean())), it, converged)
