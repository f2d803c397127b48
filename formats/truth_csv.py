"""The per-frame truth of a rendered session, ``truth_frames.csv`` and ``truth_blobs.csv``, with their reader and writers.

Format (written by ``handeye render`` beside the session, not read by the
calibration): ``truth_frames.csv``, header ``t,x,y,z,rx,ry,rz``, one row per
frame, the true ``cam2marker`` (metres, rotation vector in radians) at the
frame's stamp ``t`` (seconds); ``truth_blobs.csv``, header
``t,cam,led,stray,u,v,visible``, one row per LED or stray spot of each view,
its true pixel centre ``u, v``. Numbers are written in full (``repr``), so the
same render writes the same bytes.
"""

from __future__ import annotations

import csv

import numpy as np

from irhandeye.calib.transforms import matrix_to_pose_vector, pose_vector_to_matrix
from irhandeye.formats.files import atomic_write

__all__ = ["TRUTH_FRAMES_COLUMNS", "TRUTH_BLOBS_COLUMNS", "write_truth_frames_csv", "read_truth_frames_csv",
           "write_truth_blobs_csv"]

#: The header of truth_frames.csv.
TRUTH_FRAMES_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
#: The header of truth_blobs.csv.
TRUTH_BLOBS_COLUMNS = ("t", "cam", "led", "stray", "u", "v", "visible")


def _write_csv(path, header, rows) -> None:
    with atomic_write(path, "session file", newline="") as fh:
        wr = csv.writer(fh, lineterminator="\n")
        wr.writerow(header)
        wr.writerows(rows)


def write_truth_frames_csv(path, t, cam2marker) -> None:
    """Write ``truth_frames.csv``: ``t`` (m,) seconds and the true ``cam2marker`` (m, 4, 4), metres."""
    _write_csv(path, TRUTH_FRAMES_COLUMNS,
               ([repr(float(tk)), *(repr(float(v)) for v in matrix_to_pose_vector(P))] for tk, P in zip(t, cam2marker)))


def read_truth_frames_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``truth_frames.csv``: ``(t (m,) seconds, cam2marker (m, 4, 4) metres)``."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return data[:, 0], pose_vector_to_matrix(data[:, 1:7])


def write_truth_blobs_csv(path, rows) -> None:
    """Write ``truth_blobs.csv``: rows ``(t, cam "left"|"right", led, stray, u, v, visible)``, u and v in pixels."""
    _write_csv(path, TRUTH_BLOBS_COLUMNS,
               ([repr(float(t)), cam, led, stray, f"{u:.6f}", f"{v:.6f}", vis] for t, cam, led, stray, u, v, vis in rows))
