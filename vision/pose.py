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

from calib.errors import HandeyeError

from dataclasses import dataclass

import numpy as np

from vision.jit import njit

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
        raise HandeyeError(f"kabsch: need k >= 3 matching points, got {len(A)} and {len(B)}")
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
    # writable C-contiguous copies (a few numbers): one compiled specialisation for every caller
    return _kabsch(np.array(A, dtype=float, order="C"), np.array(B, dtype=float, order="C"))


@njit
def _kabsch(A, B):
    """:func:`kabsch_arrays`, compiled: centroids, the cross-covariance ``H = B0^T A0``
    and its SVD (LAPACK through numpy's ``svd``), ``R = U diag(1, 1, +-1) V^T``; the
    residuals from the singular values, ``|A0|^2 + |B0|^2 - 2 (s0 + s1 +- s2)``."""
    k = A.shape[0]
    ca = np.zeros(3)
    cb = np.zeros(3)
    for i in range(k):
        for j in range(3):
            ca[j] += A[i, j]
            cb[j] += B[i, j]
    for j in range(3):
        ca[j] /= k
        cb[j] /= k
    H = np.zeros((3, 3))
    e_total = 0.0
    for i in range(k):
        for p in range(3):
            bp = B[i, p] - cb[p]
            ap = A[i, p] - ca[p]
            e_total += ap * ap + bp * bp
            for q in range(3):
                H[p, q] += bp * (A[i, q] - ca[q])
    U, S, Vt = np.linalg.svd(H)
    M = U @ Vt
    # det of an orthogonal 3x3 matrix: (row0 x row1) . row2
    det = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) * M[2, 0] + (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) * M[2, 1] \
        + (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) * M[2, 2]
    if det > 0:
        R = M
        s_proper, s_improper = S[0] + S[1] + S[2], S[0] + S[1] - S[2]
    else:
        for p in range(3):
            U[p, 2] = -U[p, 2]
        R = U @ Vt
        s_proper, s_improper = S[0] + S[1] - S[2], S[0] + S[1] + S[2]
    t = np.empty(3)
    for p in range(3):
        t[p] = cb[p] - (R[p, 0] * ca[0] + R[p, 1] * ca[1] + R[p, 2] * ca[2])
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
    ``T <- exp([w, d]) T`` (Rodrigues' formula; compiled, :func:`_gauss_newton`).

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
    # writable C-contiguous copies (a few numbers): one compiled specialisation for every caller
    R0 = np.array(marker2rect[:3, :3], dtype=float, order="C")
    t0 = np.array(marker2rect[:3, 3], dtype=float, order="C")
    X = np.array(model, dtype=float, order="C").reshape(-1, 3)
    o = np.array(obs, dtype=float, order="C").reshape(-1, 4)
    if len(X) != len(o):
        raise HandeyeError(f"refine_pose: {len(X)} model points but {len(o)} observations")
    R, t, res, it, converged = _gauss_newton(
        R0, t0, X, o, float(P1[0, 0]), float(P1[1, 1]), float(P1[0, 2]), float(P1[1, 2]), float(P2[0, 2]),
        float(P1[0, 3]), float(P2[0, 3]), int(iterations), float(tol))
    T = _I4.copy()
    T[:3, :3] = R
    T[:3, 3] = t
    return RefinedPose(T, res, float(np.sqrt(np.vdot(res, res) / res.size)), int(it), bool(converged))


@njit
def _gauss_newton(R0, t0, X, o, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol):
    """:func:`refine_pose`'s iterations, compiled.

    Per step the (3k, 6) Jacobian of [u left, u right, sqrt(2) * mean row] is
    built row by row straight into the normal equations, solved by Cholesky (a
    pivot <= 0 stops the iterations, as ``cv2.solve(..., DECOMP_CHOLESKY)``
    failing does), and the update ``exp([w, d])`` applied on the left with
    Rodrigues' formula in the form of ``cv2.Rodrigues``.

    Returns
    -------
    R : (3, 3), t : (3,), res : (k, 4) residuals [ul, vl, ur, vr] px, iterations : int,
    converged : bool
    """
    R = R0.copy()
    t = t0.copy()
    k = X.shape[0]
    w2 = np.sqrt(2.0)
    A = np.empty((6, 6))
    g = np.empty(6)
    jr = np.empty(6)
    L = np.empty((6, 6))
    sol = np.empty(6)
    dR = np.empty((3, 3))
    converged = False
    it = 0
    for it in range(1, iterations + 1):
        A[:] = 0.0
        g[:] = 0.0
        for i in range(k):
            x = R[0, 0] * X[i, 0] + R[0, 1] * X[i, 1] + R[0, 2] * X[i, 2] + t[0]
            y = R[1, 0] * X[i, 0] + R[1, 1] * X[i, 1] + R[1, 2] * X[i, 2] + t[1]
            z = R[2, 0] * X[i, 0] + R[2, 1] * X[i, 1] + R[2, 2] * X[i, 2] + t[2]
            iz = 1.0 / z
            a0 = fx * iz
            for side in range(3):
                if side < 2:
                    # u left (side 0) and right (1): d/dY = (a0, 0, cu), principal point removed
                    pu = (fx * x + (t1 if side == 0 else t2)) * iz
                    cu = -pu * iz
                    jr[0] = y * cu
                    jr[1] = fx - x * cu
                    jr[2] = -y * a0
                    jr[3] = a0
                    jr[4] = 0.0
                    jr[5] = cu
                    r = pu - (o[i, 2 * side] - (cx1 if side == 0 else cx2))
                else:
                    # mean row, weight sqrt(2): d/dY = (0, a1, sqrt2 cv)
                    pv = fy * iz * y
                    a1 = w2 * fy * iz
                    wcv = -w2 * pv * iz
                    jr[0] = y * wcv - w2 * fy
                    jr[1] = -x * wcv
                    jr[2] = x * a1
                    jr[3] = 0.0
                    jr[4] = a1
                    jr[5] = wcv
                    r = w2 * (pv - (0.5 * (o[i, 1] + o[i, 3]) - cy))
                for p in range(6):
                    g[p] += jr[p] * r
                    for q in range(p + 1):
                        A[p, q] += jr[p] * jr[q]
        # Cholesky A = L L^T (lower triangle of A), then L L^T sol = g
        ok = True
        for p in range(6):
            s = A[p, p]
            for q in range(p):
                s -= L[p, q] * L[p, q]
            if not s > 0.0:
                ok = False
                break
            L[p, p] = np.sqrt(s)
            for r_ in range(p + 1, 6):
                s2 = A[r_, p]
                for q in range(p):
                    s2 -= L[r_, q] * L[p, q]
                L[r_, p] = s2 / L[p, p]
        if not ok:
            break
        for p in range(6):
            s = g[p]
            for q in range(p):
                s -= L[p, q] * sol[q]
            sol[p] = s / L[p, p]
        for p in range(5, -1, -1):
            s = sol[p]
            for q in range(p + 1, 6):
                s -= L[q, p] * sol[q]
            sol[p] = s / L[p, p]
        # delta = -sol: rotation vector w, translation d
        w0, w1, w2_ = -sol[0], -sol[1], -sol[2]
        theta = np.sqrt(w0 * w0 + w1 * w1 + w2_ * w2_)
        if theta < 2.220446049250313e-16:
            for p in range(3):
                for q in range(3):
                    dR[p, q] = 1.0 if p == q else 0.0
        else:
            c = np.cos(theta)
            sn = np.sin(theta)
            c1 = 1.0 - c
            e0, e1, e2 = w0 / theta, w1 / theta, w2_ / theta
            dR[0, 0] = c + c1 * e0 * e0
            dR[0, 1] = c1 * e0 * e1 - sn * e2
            dR[0, 2] = c1 * e0 * e2 + sn * e1
            dR[1, 0] = c1 * e1 * e0 + sn * e2
            dR[1, 1] = c + c1 * e1 * e1
            dR[1, 2] = c1 * e1 * e2 - sn * e0
            dR[2, 0] = c1 * e2 * e0 - sn * e1
            dR[2, 1] = c1 * e2 * e1 + sn * e0
            dR[2, 2] = c + c1 * e2 * e2
        Rn = np.empty((3, 3))
        tn = np.empty(3)
        for p in range(3):
            for q in range(3):
                Rn[p, q] = dR[p, 0] * R[0, q] + dR[p, 1] * R[1, q] + dR[p, 2] * R[2, q]
            tn[p] = dR[p, 0] * t[0] + dR[p, 1] * t[1] + dR[p, 2] * t[2] - sol[3 + p]
        R = Rn
        t = tn
        big = 0.0
        for p in range(6):
            big = max(big, abs(sol[p]))
        if big < tol:
            converged = True
            break
    res = np.empty((k, 4))
    for i in range(k):
        x = R[0, 0] * X[i, 0] + R[0, 1] * X[i, 1] + R[0, 2] * X[i, 2] + t[0]
        y = R[1, 0] * X[i, 0] + R[1, 1] * X[i, 1] + R[1, 2] * X[i, 2] + t[1]
        z = R[2, 0] * X[i, 0] + R[2, 1] * X[i, 1] + R[2, 2] * X[i, 2] + t[2]
        iz = 1.0 / z
        v = fy * iz * y + cy
        res[i, 0] = (fx * x + t1) * iz + cx1 - o[i, 0]
        res[i, 1] = v - o[i, 1]
        res[i, 2] = (fx * x + t2) * iz + cx2 - o[i, 2]
        res[i, 3] = v - o[i, 3]
    return R, t, res, it, converged
