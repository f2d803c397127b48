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

from irhandeye.calib.errors import HandeyeError

import warnings
from dataclasses import dataclass

import numpy as np

from irhandeye.vision.jit import check_backend, njit

__all__ = ["kabsch", "kabsch_arrays", "KabschFit", "refine_pose", "RefinedPose", "project_rectified_frame",
           "fit_leds", "LedFit", "pose_covariance"]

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


def kabsch(model, observed, *, backend: str = "compiled") -> KabschFit:
    """Least-squares rigid transform taking ``model`` points onto ``observed``.

    Parameters
    ----------
    model, observed : (k, 3) float, k >= 3, metres.
    backend : {"compiled", "numpy"}

    Returns
    -------
    KabschFit with the proper rotation (det +1, Umeyama's reflection fix).
    """
    A = np.asarray(model, dtype=float).reshape(-1, 3)
    B = np.asarray(observed, dtype=float).reshape(-1, 3)
    if len(A) != len(B) or len(A) < 3:
        raise HandeyeError(f"kabsch: need k >= 3 matching points, got {len(A)} and {len(B)}")
    R, t, rms, rms_improper = kabsch_arrays(A, B, backend=check_backend(backend))
    return KabschFit(R=R, t=t, rms=rms, rms_improper=rms_improper)


def kabsch_arrays(A, B, backend: str = "compiled"):
    """:func:`kabsch` without the checks, for the per-frame loop.

    Parameters
    ----------
    A, B : (k, 3) float64 ndarray, k >= 3, metres (``B ~ R A + t``).
    backend : {"compiled", "numpy"}

    Returns
    -------
    R : (3, 3), t : (3,), rms : float, rms_improper : float (see :class:`KabschFit`).
    """
    if backend == "numpy":
        return _kabsch_numpy(np.asarray(A, dtype=float), np.asarray(B, dtype=float))
    # writable C-contiguous copies (a few numbers): one compiled specialisation for every caller
    return _kabsch(np.array(A, dtype=float, order="C"), np.array(B, dtype=float, order="C"))


def _kabsch_numpy(A, B):
    """:func:`kabsch_arrays` by ``scipy``'s ``Rotation.align_vectors`` on the centred points:
    the proper fit, and the best reflecting one as the proper fit of the mirrored model
    (``z -> -z``) followed by the mirror; the residuals computed from the fitted points."""
    from scipy.spatial.transform import Rotation

    ca, cb = A.mean(0), B.mean(0)
    A0, B0 = A - ca, B - cb
    out = []
    for mirror in (np.ones(3), np.array([1.0, 1.0, -1.0])):
        with warnings.catch_warnings():  # a planar or collinear layout: the fit is still the least-squares one
            warnings.simplefilter("ignore", UserWarning)
            rot, _ = Rotation.align_vectors(B0, A0 * mirror)
        R = rot.as_matrix() * mirror
        r = B0 - A0 @ R.T
        out.append((R, np.sqrt((r * r).sum() / len(A))))
    (R, rms), (_, rms_improper) = out
    return R, cb - R @ ca, float(rms), float(rms_improper)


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


def refine_pose(marker2rect, model, obs, P1, P2, *, iterations: int = 3, tol: float = 3e-3,
                backend: str = "compiled") -> RefinedPose:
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
    backend : {"compiled", "numpy"}
        :func:`_gauss_newton` or its numpy twin (the same steps, vectorised).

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
    gn = _gauss_newton if check_backend(backend) == "compiled" else _gauss_newton_numpy
    R, t, res, it, converged = gn(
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


def _gauss_newton_numpy(R0, t0, X, o, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol):
    """:func:`_gauss_newton` in numpy: the (3k, 6) Jacobian as arrays, the normal equations by
    ``np.linalg.cholesky`` (a system that is not positive definite stops the iterations), the
    update ``exp([w, d])`` on the left through ``scipy``'s ``Rotation.from_rotvec``."""
    with np.errstate(all="ignore"):  # as the kernel: a zero depth gives inf/nan, not a warning
        return _gauss_newton_steps(R0, t0, X, o, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol)


def _jacobian(R, t, X, fx, fy, t1, t2):
    """The rows of :func:`refine_pose`'s least squares at ``marker2rect = [R, t]``: the (3k, 6)
    Jacobian of ``[u left (k), u right (k), sqrt(2) * mean row (k)]`` (principal points removed)
    for the update ``exp([w, d])`` on the left, and those predictions (3k,)."""
    w2 = np.sqrt(2.0)
    Y = X @ R.T + t
    x, y, z = Y[:, 0], Y[:, 1], Y[:, 2]
    iz = 1.0 / z
    a0 = fx * iz
    rows, pred = [], []
    for tt in (t1, t2):
        pu = (fx * x + tt) * iz
        cu = -pu * iz
        rows.append(np.stack([y * cu, fx - x * cu, -y * a0, a0, np.zeros_like(x), cu], 1))
        pred.append(pu)
    pv = fy * iz * y
    a1 = w2 * fy * iz
    wcv = -w2 * pv * iz
    rows.append(np.stack([y * wcv - w2 * fy, -x * wcv, x * a1, np.zeros_like(x), a1, wcv], 1))
    pred.append(w2 * pv)
    return np.concatenate(rows), np.concatenate(pred)


def pose_covariance(cam2marker, model, R1, P1, P2) -> np.ndarray:
    """Covariance of a fitted ``cam2marker`` per unit variance of the rectified centres.

    The inverse of ``J^T J``, ``J`` the Jacobian of :func:`refine_pose`'s
    reprojections (both images) at the pose: times the centres' noise variance
    (px^2, each coordinate), the covariance of the pose fit. The depth error
    along the viewing ray, from the disparity, is far larger than across it.

    Parameters
    ----------
    cam2marker : (4, 4) float, the left camera in the marker frame (``x_rect = R1 x_cam``).
    model : (k, 3) float, the LEDs of the fit, marker frame, metres (k >= 3).
    R1 : (3, 3), P1, P2 : (3, 4) the rectification.

    Returns
    -------
    (6, 6) float, (rad^2, m^2) per px^2, of ``d = (rotation, translation)``, both in
    the marker frame: ``R_true = Rotation.from_rotvec(d[:3]) * R`` and
    ``t_true = t + d[3:]`` for ``cam2marker = [R, t]``. Infinite where the
    fit does not determine the pose.
    """
    T = np.asarray(cam2marker, dtype=float)
    P1, P2 = np.asarray(P1, dtype=float), np.asarray(P2, dtype=float)
    # marker2rect = [R1 R^T, -R1 R^T t]
    Rm = np.asarray(R1, dtype=float) @ T[:3, :3].T
    tm = -Rm @ T[:3, 3]
    J, _ = _jacobian(Rm, tm, np.asarray(model, dtype=float).reshape(-1, 3), P1[0, 0], P1[1, 1], P1[0, 3], P2[0, 3])
    try:
        C = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)
    # marker2rect <- exp([w, d]) marker2rect moves cam2marker by (-Rm^T w, -Rm^T d) (first order)
    G = np.zeros((6, 6))
    G[:3, :3] = G[3:, 3:] = -Rm.T
    return G @ C @ G.T


def _gauss_newton_steps(R0, t0, X, o, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol):
    from scipy.spatial.transform import Rotation

    R, t = R0.copy(), t0.copy()
    w2 = np.sqrt(2.0)
    converged = False
    it = 0
    for it in range(1, iterations + 1):
        J, pred = _jacobian(R, t, X, fx, fy, t1, t2)
        r = pred - np.concatenate([o[:, 0] - cx1, o[:, 2] - cx2, w2 * (0.5 * (o[:, 1] + o[:, 3]) - cy)])
        A = J.T @ J
        try:
            Lc = np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(Lc)):
            break
        sol = np.linalg.solve(Lc.T, np.linalg.solve(Lc, J.T @ r))
        if not np.all(np.isfinite(sol)):
            break
        dR = Rotation.from_rotvec(-sol[:3]).as_matrix()
        R = dR @ R
        t = dR @ t - sol[3:]
        if np.abs(sol).max() < tol:
            converged = True
            break
    P1 = np.array([[fx, 0.0, cx1, t1], [0.0, fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P2 = np.array([[fx, 0.0, cx2, t2], [0.0, fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return R, t, project_rectified_frame(X @ R.T + t, P1, P2) - o, it, converged


@dataclass(frozen=True, eq=False)
class LedFit:
    """Result of :func:`fit_leds`.

    Attributes
    ----------
    code : int
        ``FIT_OK``, ``LED_OFF`` (an LED reprojects too far and no more can be
        dropped), ``RMS`` (reprojection RMS too large) or ``RESIDUAL`` (3-D residual).
    cam2marker : (4, 4), the left camera in the marker frame (identity unless ``FIT_OK``).
    residual_m : float, metres, RMS of triangulated LEDs minus the fitted model.
    rms_px : float, RMS reprojection residual.
    n_leds : int, LEDs of the pose.
    worst_led : int, worst_px : float, the LED that failed (``LED_OFF``).
    model_index : (n_leds,) int, the LEDs of the pose.
    """

    code: int
    cam2marker: np.ndarray
    residual_m: float
    rms_px: float
    n_leds: int
    worst_led: int
    worst_px: float
    model_index: np.ndarray


#: :func:`fit_leds` outcomes.
FIT_OK, LED_OFF, RMS, RESIDUAL = 0, 1, 2, 3
#: Gauss-Newton steps and step tolerance of the fit: ``refine_pose``'s defaults.
_REFINE = (3, 3e-3)


def fit_leds(marker2rect, model, model_index, point_index, obs, points, R1, P1, P2, *, need: int,
             max_reprojection_px: float, max_rms_px: float, fit_rms_m: float,
             backend: str = "compiled") -> LedFit:
    """Step 5 of the pipeline: the pose of identified LEDs, refined on both images.

    Gauss-Newton (:func:`refine_pose`) from the identification's rigid fit;
    while the worst LED (largest squared residual, left or right image)
    reprojects farther than ``max_reprojection_px`` it is dropped, if ``need``
    LEDs remain, and the pose refitted from Kabsch; then the RMS reprojection
    and the 3-D residual checks.

    Parameters
    ----------
    marker2rect : (4, 4), the identification's fit, marker -> rectified left frame.
    model : (n, 3) float64, LED positions, marker frame, metres.
    model_index, point_index : (k,) int64, LED of each identified candidate, and the candidate.
    obs : (m, 4) float64, ``[ul, vl, ur, vr]`` of every candidate, rectified pixels.
    points : (m, 3) float64, the candidates triangulated in the rectified left frame, metres.
    R1 : (3, 3) float64, ``x_rect = R1 x_cam``.
    P1, P2 : (3, 4) rectified projections.
    need : int, fewest LEDs of a pose.
    max_reprojection_px, max_rms_px, fit_rms_m : float, the checks.
    backend : {"compiled", "numpy"}

    Returns
    -------
    LedFit
    """
    checks = (int(need), float(max_reprojection_px) ** 2, float(max_rms_px), float(fit_rms_m), *_REFINE)
    if check_backend(backend) == "numpy":
        return LedFit(*_fit_leds_numpy(marker2rect, model, model_index, point_index, obs, points, R1, P1, P2,
                                       *checks))
    proj = (float(P1[0, 0]), float(P1[1, 1]), float(P1[0, 2]), float(P1[1, 2]), float(P2[0, 2]),
            float(P1[0, 3]), float(P2[0, 3]))
    return LedFit(*_fit_leds(marker2rect, model, model_index, point_index, obs, points, R1, *proj, *checks))


def _fit_leds_numpy(marker2rect, model, mi, pi, O, Xr, R1, P1, P2, need, max_reproj2, max_rms, fit_rms,
                    iterations, tol):
    """:func:`_fit_leds` in numpy: the same loop over :func:`refine_pose` and :func:`kabsch`
    (``backend="numpy"``)."""
    eye = np.eye(4)
    mi, pi = np.asarray(mi), np.asarray(pi)
    start = marker2rect
    while True:
        if start is None:  # refit after a drop
            start = kabsch(model[mi], Xr[pi], backend="numpy").transform
        fit = refine_pose(start, model[mi], O[pi], P1, P2, iterations=iterations, tol=tol, backend="numpy")
        start = None
        res = fit.residuals_px
        e = np.maximum(res[:, 0] ** 2 + res[:, 1] ** 2, res[:, 2] ** 2 + res[:, 3] ** 2)
        nan = np.isnan(e)
        worst = int(np.argmax(nan)) if nan.any() else int(np.argmax(e))
        if not e[worst] > max_reproj2 and not nan.any():
            break
        if len(mi) - 1 < need:
            return LED_OFF, eye, np.nan, np.nan, len(mi), int(mi[worst]), float(np.sqrt(e[worst])), mi
        keep = np.arange(len(mi)) != worst
        mi, pi = mi[keep], pi[keep]
    k = len(mi)
    R, t = fit.marker2rect[:3, :3], fit.marker2rect[:3, 3]
    rms = fit.rms_px
    if not np.isfinite(rms) or rms > max_rms:
        return RMS, eye, np.nan, rms, k, -1, np.nan, mi
    d = Xr[pi] - (model[mi] @ R.T + t)
    residual = float(np.sqrt((d * d).sum() / k))
    if residual > fit_rms:
        return RESIDUAL, eye, residual, rms, k, -1, np.nan, mi
    cam2marker = eye.copy()
    cam2marker[:3, :3] = R.T @ R1
    cam2marker[:3, 3] = -(R.T @ t)
    return FIT_OK, cam2marker, residual, rms, k, -1, np.nan, mi


@njit
def _fit_leds(marker2rect, model, mi, pi, O, Xr, R1, fx, fy, cx1, cy, cx2, t1, t2, need, max_reproj2, max_rms,
               fit_rms, iterations, tol):
    """:func:`fit_leds`, compiled: :func:`_gauss_newton` (``iterations`` and ``tol`` as
    ``refine_pose``'s), the drops refitted from :func:`_kabsch`.

    Returns
    -------
    code : ``FIT_OK``, ``LED_OFF``, ``_RMS`` or ``_RESIDUAL``.
    cam2marker : (4, 4), the left camera in the marker frame (with ``x_rect = R1 x_cam``).
    residual : float, metres, RMS of triangulated LEDs minus the fitted model.
    rms : float, px, RMS reprojection residual.
    n_leds : int, LEDs of the pose.
    worst_led : int, worst_px : float, the LED that failed (``LED_OFF``).
    mi : (n_leds,) int, the LEDs of the pose.
    """
    cam2marker = np.eye(4)
    mi = mi.copy()
    pi = pi.copy()
    R0 = np.ascontiguousarray(marker2rect[:3, :3])
    t0 = marker2rect[:3, 3].copy()
    while True:
        k = mi.shape[0]
        X = np.empty((k, 3))
        obs = np.empty((k, 4))
        for i in range(k):
            X[i] = model[mi[i]]
            obs[i] = O[pi[i]]
        if R0.shape[0] == 0:  # refit after a drop
            Y = np.empty((k, 3))
            for i in range(k):
                Y[i] = Xr[pi[i]]
            R0, t0, _, _ = _kabsch(X, Y)
        R, t, res, _, _ = _gauss_newton(R0, t0, X, obs, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol)
        R0 = np.empty((0, 3))
        worst = 0
        e_worst = -1.0
        for i in range(k):
            e = max(res[i, 0] ** 2 + res[i, 1] ** 2, res[i, 2] ** 2 + res[i, 3] ** 2)
            if np.isnan(e):  # as numpy's argmax: the first nan
                worst, e_worst = i, e
                break
            if e > e_worst:
                worst, e_worst = i, e
        if e_worst <= max_reproj2:
            break
        if k - 1 < need:
            return LED_OFF, cam2marker, np.nan, np.nan, k, mi[worst], np.sqrt(e_worst), mi
        keep = np.arange(k) != worst
        mi = mi[keep]
        pi = pi[keep]
    k = mi.shape[0]
    ss = 0.0
    for i in range(k):
        for c in range(4):
            ss += res[i, c] * res[i, c]
    rms = np.sqrt(ss / (4 * k))
    if not np.isfinite(rms) or rms > max_rms:
        return RMS, cam2marker, np.nan, rms, k, -1, np.nan, mi
    # residual: triangulated LEDs vs the fitted model (rotation invariant: rectified frame)
    ss = 0.0
    for i in range(k):
        p = model[mi[i]]
        for c in range(3):
            d = Xr[pi[i], c] - (R[c, 0] * p[0] + R[c, 1] * p[1] + R[c, 2] * p[2] + t[c])
            ss += d * d
    residual = np.sqrt(ss / k)
    if residual > fit_rms:
        return RESIDUAL, cam2marker, residual, rms, k, -1, np.nan, mi
    # marker2cam = [R1^T R, R1^T t]; cam2marker is its inverse: [R^T R1, -R^T t]
    for a in range(3):
        for b in range(3):
            cam2marker[a, b] = R[0, a] * R1[0, b] + R[1, a] * R1[1, b] + R[2, a] * R1[2, b]
        cam2marker[a, 3] = -(R[0, a] * t[0] + R[1, a] * t[1] + R[2, a] * t[2])
    return FIT_OK, cam2marker, residual, rms, k, -1, np.nan, mi
