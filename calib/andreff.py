"""Andreff's linear hand-eye solver for A X = X B (Andreff, Horaud, Espiau 2001).

For motion pairs ``(A_k, B_k)`` with ``A_k X = X B_k`` and ``X = cam2gripper``:

* rotation: ``R_a R_x = R_x R_b`` is ``R_a R_x R_b^T = R_x``. With the
  **row-major** vectorisation that ``numpy.reshape`` uses,
  ``vec(M X N) = (M kron N^T) vec(X)``, so
  ``(I9 - R_a kron R_b) vec(R_x) = 0``. (With the column-major ``vec`` of the
  literature the same matrix is ``I9 - R_b kron R_a``.) ``vec(R_x)`` is the
  null vector of the stacked matrices, found as the eigenvector of the
  smallest eigenvalue of the 9x9 normal matrix
  ``sum_k (I9 - K_k)^T (I9 - K_k) = sum_k (2 I9 - K_k - K_k^T)`` (``K_k`` is
  orthogonal), rescaled, sign-fixed (``det > 0``) and projected onto SO(3) by
  SVD.
* translation: ``R_a t_x + t_a = R_x t_b + t_x`` is
  ``(R_a - I3) t_x = R_x t_b - t_a``, solved by linear least squares.

OpenCV's ``CALIB_HAND_EYE_ANDREFF`` solves rotation and translation in one
12-unknown system; on noise-free data both give the exact X, so they agree to
rounding (see ``tests/calib/test_andreff.py``).
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass

import numpy as np

from irhandeye.calib.transforms import project_to_rotation

__all__ = ["AndreffSolution", "andreff_solution"]

#: Relative size of the second-smallest eigenvalue of the rotation normal matrix
#: (to its largest possible value 4 n) below which the rotation is undetermined.
ROTATION_RANK_TOL = 1e-10
#: Relative size of the smallest singular value of the stacked ``(R_a - I)``
#: (to the largest) below which the translation is undetermined.
TRANSLATION_RANK_TOL = 1e-8


@dataclass(frozen=True)
class AndreffSolution:
    """Andreff's solution with the diagnostics that tell whether the data determine it.

    Attributes
    ----------
    cam2gripper : (4, 4) float ndarray
        X, metres.
    eigenvalues : (9,) float ndarray
        Ascending eigenvalues of the rotation normal matrix; ``eigenvalues[0]``
        is the (noise) residual, ``eigenvalues[1]`` measures how well the
        rotation is determined (0 for rotations about one axis).
    translation_singular_values : (3,) float ndarray
        Descending singular values of the stacked ``(R_a - I3)``.
    n_pairs : int
        Number of motion pairs.
    """

    cam2gripper: np.ndarray
    eigenvalues: np.ndarray
    translation_singular_values: np.ndarray
    n_pairs: int

    @property
    def rotation_snr(self) -> float:
        """``sqrt(lambda_2 / lambda_1)``: how far the rotation solution stands above the noise (inf if exact)."""
        l1, l2 = float(self.eigenvalues[0]), float(self.eigenvalues[1])
        if l1 <= 0.0:
            return float("inf") if l2 > 0.0 else 0.0
        return float(np.sqrt(max(l2, 0.0) / l1))

    def degenerate_reason(self) -> str | None:
        """Why the data do not determine X, or None when they do."""
        scale = 4.0 * self.n_pairs
        if self.eigenvalues[1] <= ROTATION_RANK_TOL * scale:
            if self.eigenvalues[-1] <= ROTATION_RANK_TOL * scale:
                return "no rotation in the motions (pure translations or no motion)"
            return "rotations about a single axis"
        s = self.translation_singular_values
        if s[0] <= 0.0 or s[-1] <= TRANSLATION_RANK_TOL * s[0]:
            return "translation undetermined (rotations about a single axis)"
        return None


def _det3(m) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _as_motion_stack(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise HandeyeError(f"{name}: expected (n, 4, 4) motions, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise HandeyeError(f"{name}: non-finite values")
    return arr


def andreff_solution(gripper_motions, cam_motions) -> AndreffSolution:
    """Solve A_k X = X B_k by Andreff's linear method, with diagnostics.

    Parameters
    ----------
    gripper_motions : (n, 4, 4) array_like
        A_k = inv(Q_i) Q_j, gripper motions (metres), n >= 2.
    cam_motions : (n, 4, 4) array_like
        B_k = inv(P_i) P_j, the matching camera motions (metres).

    Returns
    -------
    AndreffSolution
        Never raises on degenerate data: check ``degenerate_reason()``.
    """
    A = _as_motion_stack(gripper_motions, "gripper_motions")
    B = _as_motion_stack(cam_motions, "cam_motions")
    if A.shape != B.shape:
        raise HandeyeError(f"gripper_motions {A.shape} and cam_motions {B.shape} differ in shape")
    n = A.shape[0]
    if n < 2:
        raise HandeyeError(f"Andreff's method needs at least 2 motion pairs, got {n}")
    Ra, Rb = A[:, :3, :3], B[:, :3, :3]
    # sum_k Ra[k] kron Rb[k] (row-major): K[3a+b, 3c+d] = sum_k Ra[k, a, c] Rb[k, b, d], as one matrix
    # product over k of the flattened rotations, then the (a, c, b, d) -> (a, b, c, d) reordering.
    K = (Ra.reshape(n, 9).T @ Rb.reshape(n, 9)).reshape(3, 3, 3, 3).transpose(0, 2, 1, 3).reshape(9, 9)
    normal = 2.0 * n * np.eye(9) - K - K.T
    w, V = np.linalg.eigh(normal)
    v = V[:, 0].reshape(3, 3) * np.sqrt(3.0)
    if _det3(v) < 0:
        v = -v
    Rx = project_to_rotation(v)

    C = (Ra - np.eye(3)).reshape(3 * n, 3)
    d = (B[:, :3, 3] @ Rx.T - A[:, :3, 3]).reshape(3 * n)
    tx, _, _, sv = np.linalg.lstsq(C, d, rcond=None)
    X = np.eye(4)
    X[:3, :3] = Rx
    X[:3, 3] = tx
    return AndreffSolution(cam2gripper=X, eigenvalues=np.clip(w, 0.0, None),
                           translation_singular_values=sv, n_pairs=n)
