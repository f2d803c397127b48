"""Matrix text: row-major 4x4 matrices, 16 numbers a line, no header.

One of the pose layouts ``handeye solve`` reads (session format, "Calibration
from pose pairs"). Line k of the file is station k.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from irhandeye.formats.rows import PoseFile, PoseRows, absurd_translation, floats, lines_of_numbers, read_pose_text

__all__ = ["MATRIX_RIGID_TOL", "read_matrix_text"]


#: Largest |R^T R - I| (elementwise) and |last row - [0, 0, 0, 1]| of a matrix row: 4x4 matrices
#: written with 4 decimals stay inside. Rows inside get the nearest rotation (SVD).
MATRIX_RIGID_TOL = 1e-3


def read_matrix_text(path, *, what: str = "pose", warn: Callable[[str], None] | None = None) -> PoseFile:
    """Read a text file of row-major 4x4 matrices: 16 numbers a line, separated by spaces or commas.

    No header. Line k (from 0, counting every line of the file) is station k and its ``t = k``
    seconds; blank lines and ``#`` comments carry no station but keep their number, so that
    a camera file and a robot file written line by line stay paired. A row that is not 16
    finite numbers, whose last row is not ``[0, 0, 0, 1]`` or whose rotation block is not a
    rotation (within :data:`MATRIX_RIGID_TOL`), or whose translation is absurd, is damaged.
    Rotation blocks are replaced by the nearest rotation (SVD), so that rounded matrices
    pass the strict checks downstream.

    Returns
    -------
    PoseFile
        ``layout = "matrix"``; ``poses`` as written (direction and unit of the file).
    """
    out = PoseRows(path, what, warn)
    for k, lineno, tokens in lines_of_numbers(read_pose_text(path, what), 16, "(a row-major 4x4 matrix)", out):
        values = floats(tokens)
        if values is None or not all(math.isfinite(v) for v in values):
            out.skip(lineno, f"expected 16 finite numbers, got {' '.join(tokens)[:60]!r}")
            continue
        T = np.array(values, dtype=float).reshape(4, 4)
        R = T[:3, :3]
        last = float(np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])))
        ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if last > MATRIX_RIGID_TOL or ortho > MATRIX_RIGID_TOL or np.linalg.det(R) <= 0:
            why = (f"last row {T[3].tolist()}" if last > MATRIX_RIGID_TOL else
                   f"rotation block off orthonormal by {ortho:.3g}" if ortho > MATRIX_RIGID_TOL else
                   "rotation block is a reflection (determinant < 0)")
            out.skip(lineno, f"not a rigid transform: {why}")
            continue
        absurd = absurd_translation(T[:3, 3])
        if absurd:
            out.skip(lineno, absurd)
            continue
        if not out.time(lineno, float(k)):
            continue
        U, _, Vt = np.linalg.svd(R)
        T[:3, :3] = U @ Vt
        T[3] = [0.0, 0.0, 0.0, 1.0]
        out.add(lineno, float(k), T)
    return out.result("matrix")
