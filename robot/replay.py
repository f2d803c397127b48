"""Read a session's ``robot.csv`` into a :class:`~robot.track.PoseTrack`.

The file's format, its checks of every row and its writer are
:mod:`irhandeye.formats.robot_csv`; here its rows become a track of
``gripper2base`` poses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from irhandeye.calib.transforms import pose_vector_to_matrix
from irhandeye.formats.robot_csv import read_robot_rows
from irhandeye.robot.track import PoseTrack

__all__ = ["RobotLog", "read_robot_csv"]


@dataclass(frozen=True)
class RobotLog:
    """What :func:`read_robot_csv` read.

    Attributes
    ----------
    track : PoseTrack
        The usable rows as a track of ``gripper2base`` poses.
    rows_read : int
        Data rows used (``== len(track)``).
    rows_skipped : int
        Data rows skipped as damaged (each one named in ``warnings``).
    warnings : tuple of str
        One line per skipped row.
    pose_vectors : (n, 6) float or None
        The used rows' ``x, y, z, rx, ry, rz`` exactly as written in the file.
    """

    track: PoseTrack
    rows_read: int
    rows_skipped: int
    warnings: tuple[str, ...]
    pose_vectors: np.ndarray | None = field(default=None, repr=False)


def read_robot_csv(path, *, warn: Callable[[str], None] | None = None, max_gap: float = 0.5) -> RobotLog:
    """Read ``robot.csv`` (:func:`formats.robot_csv.read_robot_rows`) as a pose track.

    Parameters
    ----------
    path, warn
        As for ``read_robot_rows``.
    max_gap : float, seconds
        Passed to :class:`PoseTrack`.

    Returns
    -------
    RobotLog

    Raises
    ------
    ValueError
        Missing or unreadable file, wrong header, fewer than 2 usable rows.
    """
    rows = read_robot_rows(path, warn=warn)
    track = PoseTrack(rows.t, pose_vector_to_matrix(rows.pose_vectors), max_gap=max_gap)
    return RobotLog(track=track, rows_read=len(rows.t), rows_skipped=rows.rows_skipped, warnings=rows.warnings,
                    pose_vectors=rows.pose_vectors)
