"""Rigid transforms as 4x4 ``src2dst`` arrays, and the conversions the project uses.

Convention (see STYLE.md): a transform named ``a2b`` maps coordinates in frame
``a`` to frame ``b``; it is also the pose of ``a`` in ``b``. Chains read left
to right: ``cam2base = gripper2base @ cam2gripper``.

Quaternions are scalar-last ``(x, y, z, w)``, SciPy's convention; this is the
one module that converts them. Rotations go through
``scipy.spatial.transform.Rotation``.

UR pose vectors are ``(x, y, z, rx, ry, rz)``: translation in metres and a
rotation vector (axis times angle, radians), as ``getActualTCPPose()`` returns
and ``robot.csv`` stores.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "RIGID_TOL",
    "skew_stack",
    "as_transform",
    "make_transform",
    "invert",
    "pose_vector_to_matrix",
    "matrix_to_pose_vector",
    "matrix_to_quaternion_xyzw",
    "QUATERNION_ORDERS",
    "motion",
    "rotation_angle",
    "rotation_axis",
    "angle_axis_unchecked",
    "axes_sin_cos_unchecked",
    "rotation_error_deg",
    "translation_error",
    "project_to_rotation",
    "rigid_violation_unchecked",
    "relative_angle_unchecked",
]

#: Orders four quaternion numbers may be written in: scalar-last (ours, TUM, ROS, SciPy) or
#: scalar-first (Eigen, MATLAB, EuRoC). A file whose header names its columns says which.
QUATERNION_ORDERS = ("xyzw", "wxyz")
#: The one tolerance of a rigid transform: ``max |R^T R - I| <= RIGID_TOL`` (elementwise) and
#: ``|last row - [0, 0, 0, 1]| <= 1e-9``. 1e-6: a rotation made in float64 and chained a
#: few thousand times stays far inside, a pose read with 6 decimals too; what is outside
#: is not a rotation the pipeline made.
RIGID_TOL = 1e-6
_ROW_TOL = 1e-9


def as_transform(T, name: str = "transform", strict_check: bool = True) -> np.ndarray:
    """Validate and copy a rigid transform or a stack of them: the one validator of the package.

    Parameters
    ----------
    T : array_like, (4, 4) or (n, 4, 4)
        Homogeneous rigid transform(s), metres.
    name : str
        Used in the error message (with ``[i]`` for the first bad one of a stack).
    strict_check : bool
        True (default): finite values, a last row ``[0, 0, 0, 1]`` and a proper rotation
        block (orthonormal within :data:`RIGID_TOL`, determinant > 0). False, the fast
        path for poses checked where they were made or read: the shape and finite values
        only.

    Returns
    -------
    (4, 4) or (n, 4, 4) float64 ndarray, a new array.

    Raises
    ------
    HandeyeError
        What is wrong and where.
    """
    a = np.array(T, dtype=float)
    if a.shape[-2:] != (4, 4) or a.ndim not in (2, 3):
        raise HandeyeError(f"{name}: expected a 4x4 transform or (n, 4, 4) transforms, got shape {a.shape}")
    flat = a.reshape(-1, 4, 4)
    bad = ~np.all(np.isfinite(flat), axis=(1, 2))
    why = "non-finite values"
    if strict_check and not np.any(bad):
        bad = np.any(np.abs(flat[:, 3] - [0.0, 0.0, 0.0, 1.0]) > _ROW_TOL, axis=1)
        why = "last row is not [0, 0, 0, 1]"
        if not np.any(bad):
            R = flat[:, :3, :3]
            bad = (np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) > RIGID_TOL) | (
                np.linalg.det(R) <= 0)
            why = "rotation block is not a proper rotation"
    if np.any(bad):
        where = f"[{int(np.flatnonzero(bad)[0])}]" if a.ndim == 3 else ""
        raise HandeyeError(f"{name}{where}: {why}")
    return a


def make_transform(rotation, translation) -> np.ndarray:
    """Build a 4x4 transform from a (3, 3) rotation matrix and a (3,) translation (metres)."""
    R = np.asarray(rotation, dtype=float)
    t = np.asarray(translation, dtype=float).reshape(-1)
    if R.shape != (3, 3):
        raise HandeyeError(f"rotation: expected shape (3, 3), got {R.shape}")
    if t.shape != (3,):
        raise HandeyeError(f"translation: expected 3 values, got {t.shape}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert(T) -> np.ndarray:
    """Inverse of a rigid transform: ``a2b`` -> ``b2a``. Works on (4, 4) or (n, 4, 4)."""
    a = np.asarray(T, dtype=float)
    if a.shape[-2:] != (4, 4):
        raise HandeyeError(f"expected (..., 4, 4) transforms, got shape {a.shape}")
    R = a[..., :3, :3]
    t = a[..., :3, 3]
    out = np.zeros_like(a)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def pose_vector_to_matrix(pose) -> np.ndarray:
    """UR pose vector ``(x, y, z, rx, ry, rz)`` to a 4x4 transform; (6,) -> (4, 4), (n, 6) -> (n, 4, 4)."""
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (6,) or p.ndim > 2:
        raise HandeyeError(f"pose vector: expected (6,) or (n, 6) values, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise HandeyeError("pose vector: non-finite values")
    flat = p.reshape(-1, 6)
    out = np.tile(np.eye(4), (flat.shape[0], 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(flat[:, 3:]).as_matrix()
    out[:, :3, 3] = flat[:, :3]
    return out[0] if p.ndim == 1 else out


def matrix_to_pose_vector(T) -> np.ndarray:
    """4x4 transform to a UR pose vector ``(x, y, z, rx, ry, rz)``; rotation angle in [0, pi]."""
    a = np.asarray(T, dtype=float)
    if a.shape[-2:] != (4, 4) or a.ndim > 3:
        raise HandeyeError(f"expected (4, 4) or (n, 4, 4) transforms, got shape {a.shape}")
    flat = a.reshape(-1, 4, 4)
    out = np.empty((flat.shape[0], 6))
    out[:, :3] = flat[:, :3, 3]
    out[:, 3:] = Rotation.from_matrix(flat[:, :3, :3]).as_rotvec()
    return out[0] if a.ndim == 2 else out


def matrix_to_quaternion_xyzw(T) -> np.ndarray:
    """Rotation of a (4, 4) transform or a (3, 3) matrix as a unit quaternion ``(x, y, z, w)``, ``w >= 0``."""
    a = np.asarray(T, dtype=float)
    R = a[:3, :3] if a.shape == (4, 4) else a
    if R.shape != (3, 3):
        raise HandeyeError(f"expected a (4, 4) transform or (3, 3) rotation, got shape {a.shape}")
    q = Rotation.from_matrix(R).as_quat()  # SciPy: scalar-last
    return -q if q[3] < 0 else q


def motion(pose_i, pose_j) -> np.ndarray:
    """Relative motion ``inv(pose_i) @ pose_j`` between two stations.

    With ``pose = gripper2base`` (Q) this is the paper's gripper motion
    A = Q_i^-1 Q_j; with ``pose = cam2marker`` (P) the camera motion
    B = P_i^-1 P_j. Then A X = X B with X = ``cam2gripper``.
    Accepts (4, 4) or broadcastable (n, 4, 4) stacks.
    """
    return invert(pose_i) @ np.asarray(pose_j, dtype=float)


def rotation_angle(T) -> float | np.ndarray:
    """Rotation angle in [0, pi] radians of a (..., 4, 4) transform or (..., 3, 3) rotation."""
    a = np.asarray(T, dtype=float)
    R = a[..., :3, :3]
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    # arccos is ill-conditioned near 0 and pi: use the rotation vector norm instead.
    flat = R.reshape(-1, 3, 3)
    ang = np.linalg.norm(Rotation.from_matrix(flat).as_rotvec(), axis=-1)
    ang = ang.reshape(c.shape)
    return float(ang) if ang.ndim == 0 else ang


def rotation_axis(T) -> np.ndarray:
    """Unit rotation axis k (right-handed, for an angle in [0, pi]) of a transform or rotation.

    Returns zeros for the identity rotation, whose axis is undefined.
    Accepts (..., 4, 4) or (..., 3, 3); returns (..., 3).
    """
    a = np.asarray(T, dtype=float)
    R = a[..., :3, :3]
    flat = R.reshape(-1, 3, 3)
    rv = Rotation.from_matrix(flat).as_rotvec()
    n = np.linalg.norm(rv, axis=-1, keepdims=True)
    k = np.divide(rv, n, out=np.zeros_like(rv), where=n > 1e-15)
    return k.reshape(R.shape[:-2] + (3,))


def angle_axis_unchecked(R) -> tuple[float, tuple]:
    """Fast :func:`rotation_angle` and :func:`rotation_axis` of one rotation, for hot loops (no checks).

    ``R`` is a rotation given as three rows (nested lists or tuples, or the
    first three rows of a transform): pure Python, a few microseconds. The
    angle is ``atan2(||skew||, trace - 1)`` (accurate everywhere, unlike
    ``arccos``); the axis is the skew part, or near pi (where it vanishes) the
    dominant column of ``(R + R^T) / 2 - cos(theta) I``, signed like the skew
    part. Returns ``(theta, (kx, ky, kz))``, zeros for the identity.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (row[:3] for row in R[:3])
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    s2 = math.sqrt(vx * vx + vy * vy + vz * vz)          # 2 sin(theta)
    c = 0.5 * (r00 + r11 + r22 - 1.0)                    # cos(theta)
    theta = math.atan2(0.5 * s2, c)
    if theta < 1e-12:
        return theta, (0.0, 0.0, 0.0)
    if s2 > 1e-6:                                        # sin(theta) > 5e-7: the skew part is accurate
        return theta, (vx / s2, vy / s2, vz / s2)
    S = ((r00 - c, 0.5 * (r01 + r10), 0.5 * (r02 + r20)),   # k k^T (1 - cos) near pi
         (0.5 * (r01 + r10), r11 - c, 0.5 * (r12 + r21)),
         (0.5 * (r02 + r20), 0.5 * (r12 + r21), r22 - c))
    m = max(range(3), key=lambda i: S[i][i])
    col = (S[0][m], S[1][m], S[2][m])
    n = math.sqrt(col[0] ** 2 + col[1] ** 2 + col[2] ** 2)
    sign = -1.0 if col[0] * vx + col[1] * vy + col[2] * vz < 0 else 1.0
    return theta, (sign * col[0] / n, sign * col[1] / n, sign * col[2] / n)


def axes_sin_cos_unchecked(k1, k2) -> tuple[float, float]:
    """``(||k1 x k2||, k1 . k2)`` of two unit 3-vectors, pure Python (no checks; zeros give (0, 0)).

    The directed angle between the axes is ``atan2(sin, cos)``;
    the angle between the *lines* of two rotation axes is ``atan2(sin, |cos|)``.
    """
    a0, a1, a2 = k1
    b0, b1, b2 = k2
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a0 * b0 + a1 * b1 + a2 * b2


def rotation_error_deg(T_est, T_true) -> float:
    """Angle in degrees of the rotation ``R_est^T R_true`` between two transforms or rotations."""
    A = np.asarray(T_est, dtype=float)[:3, :3]
    B = np.asarray(T_true, dtype=float)[:3, :3]
    return float(np.degrees(rotation_angle(A.T @ B)))


def translation_error(T_est, T_true) -> float:
    """Euclidean distance in metres between the translations of two transforms."""
    A = np.asarray(T_est, dtype=float)
    B = np.asarray(T_true, dtype=float)
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def project_to_rotation(A) -> np.ndarray:
    """Nearest rotation matrix (Frobenius norm) to a (3, 3) or (n, 3, 3) matrix, by SVD.

    The one SO(3) projection of the package: Andreff's vec(R_X), the fused
    estimator's linear start, re-orthonormalised noisy or rounded rotations.
    """
    a = np.asarray(A, dtype=float)
    U, _, Vt = np.linalg.svd(a)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def rigid_violation_unchecked(rows) -> str | None:
    """Why a (4, 4) transform given as nested lists is not rigid, or None (pure Python: a few microseconds).

    :func:`as_transform`'s strict check of one transform for per-station hot loops, the
    same rule: finite values, last row ``[0, 0, 0, 1]``, orthonormal columns within
    :data:`RIGID_TOL` and a positive determinant.
    """
    r0, r1, r2, r3 = rows
    # one sum: NaN or inf anywhere makes it non-finite (so does an overflow, of values no pose holds)
    if not math.isfinite(sum(r0) + sum(r1) + sum(r2) + sum(r3)):
        return "non-finite values"
    if max(abs(r3[0]), abs(r3[1]), abs(r3[2]), abs(r3[3] - 1.0)) > _ROW_TOL:
        return "last row is not [0, 0, 0, 1]"
    (a, b, c, _), (d, e, f, _), (g, h, i, _) = r0, r1, r2
    tol = RIGID_TOL
    if (abs(a * a + d * d + g * g - 1.0) > tol or abs(b * b + e * e + h * h - 1.0) > tol
            or abs(c * c + f * f + i * i - 1.0) > tol or abs(a * b + d * e + g * h) > tol
            or abs(a * c + d * f + g * i) > tol or abs(b * c + e * f + h * i) > tol):
        return "rotation block is not a proper rotation"
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) <= 0:
        return "rotation block is not a proper rotation"
    return None


def relative_angle_unchecked(r1, r2) -> float:
    """Rotation angle in [0, pi] of ``R1^T R2`` for rotations given as rows (pure Python, no checks).

    ``atan2(||skew||, trace - 1)`` of the product, accurate at every angle
    (``arccos`` of the trace loses half the digits near 0 and near pi).
    """
    m = [[r1[0][i] * r2[0][j] + r1[1][i] * r2[1][j] + r1[2][i] * r2[2][j] for j in range(3)] for i in range(3)]
    return angle_axis_unchecked(m)[0]


def skew_stack(v) -> np.ndarray:
    """The cross-product matrices ``[v_i]x`` (n, 3, 3) of vectors v (n, 3): ``[v]x w = v x w``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S
