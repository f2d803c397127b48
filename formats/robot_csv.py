"""``robot.csv``: the robot's ``gripper2base`` samples, with its reader and writer.

Format (session format, "robot.csv"): header ``t,x,y,z,rx,ry,rz`` (further
columns are allowed and ignored), then one row per robot sample: ``t`` in
seconds, ``x, y, z`` the TCP position in the base frame in metres and
``rx, ry, rz`` its rotation vector in radians (Universal Robots' pose vector,
``gripper2base``).

A row that is not seven finite numbers, holds a value beyond
:data:`ROW_LIMITS`, has the wrong number of fields or goes back in time is
skipped, counted and reported in one warning line; the rest of the file is
used. ``robot.replay.read_robot_csv`` makes the rows a pose track.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import matrix_to_pose_vector
from irhandeye.formats.files import atomic_write
from irhandeye.formats.rows import (MAX_ABS_TIME, MAX_ABS_TRANSLATION, MAX_ROTATION_VECTOR, read_csv_rows,
                                    skipped_detail, time_unit_hint)

__all__ = ["ROBOT_COLUMNS", "ROBOT_HEADER_LINE", "ROW_LIMITS", "RobotRows", "read_robot_rows", "robot_csv_line",
           "write_robot_csv"]


#: Required columns of robot.csv, in this order.
ROBOT_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
#: The header line every writer of robot.csv writes.
ROBOT_HEADER_LINE = ",".join(ROBOT_COLUMNS) + "\n"


@dataclass(frozen=True)
class RobotRows:
    """What :func:`read_robot_rows` read.

    Attributes
    ----------
    t : (n,) float ndarray
        Times of the used rows, seconds, non-decreasing; n >= 2.
    pose_vectors : (n, 6) float ndarray
        The used rows' ``x, y, z, rx, ry, rz`` exactly as written in the file (metres, radians).
    rows_skipped : int
        Data rows skipped as damaged (each one named in ``warnings``).
    warnings : tuple of str
        One line per skipped row.
    """

    t: np.ndarray
    pose_vectors: np.ndarray
    rows_skipped: int
    warnings: tuple[str, ...]


#: Bounds of a robot row; beyond them a finite value is a corrupted field or a unit slip, and would
#: overflow the arithmetic downstream. |t| in seconds (UNIX time is 1.7e9 s; 1e10 keeps 2 us of
#: resolution), |x, y, z| in metres (no robot reaches 1000 km: ``formats.rows.MAX_ABS_TRANSLATION``),
#: |rx, ry, rz| in radians (a rotation vector is at most pi, 2 pi for an equivalent axis-angle).
ROW_LIMITS = {"t": MAX_ABS_TIME, "translation": MAX_ABS_TRANSLATION, "rotation": MAX_ROTATION_VECTOR}


def _absurd_row(values) -> str:
    """Why a row of 7 finite numbers is out of :data:`ROW_LIMITS`, or ''."""
    t, x, y, z, rx, ry, rz = values
    if abs(t) > ROW_LIMITS["t"]:
        return f"t={t:.4g} s is beyond {ROW_LIMITS['t']:g} s{time_unit_hint(t)}"
    reach = math.hypot(x, y, z)  # hypot, not a sum of squares: no overflow
    if reach > ROW_LIMITS["translation"]:
        return f"translation of {reach:.4g} m is beyond {ROW_LIMITS['translation']:g} m"
    angle = math.hypot(rx, ry, rz)
    if angle > ROW_LIMITS["rotation"]:
        return f"rotation vector of {angle:.4g} rad is beyond 4 pi (degrees written as radians?)"
    return ""


def read_robot_rows(path, *, warn: Callable[[str], None] | None = None) -> RobotRows:
    """Read ``robot.csv``.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).

    Returns
    -------
    RobotRows
        The rows used, at least 2.

    Raises
    ------
    ValueError
        Missing or unreadable file, wrong header, fewer than 2 usable rows.
    """
    rows, skip, warnings = read_csv_rows(path, "robot", ROBOT_COLUMNS, warn=warn)
    t_list: list[float] = []
    pose_list: list[list[float]] = []
    for lineno, fields in rows:
        try:
            values = [float(v) for v in fields[:7]]
        except ValueError:
            skip(lineno, f"expected 7 finite numbers t,x,y,z,rx,ry,rz, got {','.join(fields[:7])[:60]!r}")
            continue
        if not all(math.isfinite(v) for v in values):
            skip(lineno, f"expected 7 finite numbers t,x,y,z,rx,ry,rz, got {','.join(fields[:7])[:60]!r}")
            continue
        absurd = _absurd_row(values)
        if absurd:
            skip(lineno, absurd)
            continue
        if t_list and values[0] < t_list[-1]:
            skip(lineno, f"t={values[0]!r} goes back in time (previous row t={t_list[-1]!r})")
            continue
        t_list.append(values[0])
        pose_list.append(values[1:])

    if len(t_list) < 2:
        raise HandeyeError(f"{path}: expected at least 2 usable robot rows, got {len(t_list)}"
                           f"{skipped_detail(warnings, path)}")
    return RobotRows(t=np.array(t_list), pose_vectors=np.array(pose_list), rows_skipped=len(warnings),
                     warnings=tuple(warnings))


def robot_csv_line(t: float, pose_vector) -> str:
    """One ``robot.csv`` row: ``t,x,y,z,rx,ry,rz`` at full double precision, with its newline."""
    return ",".join(repr(float(v)) for v in (t, *pose_vector)) + "\n"


def write_robot_csv(path, t, gripper2base=None, *, pose_vectors=None, what: str = "robot.csv") -> Path:
    """Write poses as ``robot.csv`` (``t,x,y,z,rx,ry,rz``, full double precision), atomically.

    Parameters
    ----------
    path : str or Path
    t : (n,) float, seconds
    gripper2base : (n, 4, 4) float, optional
        The poses as transforms; or
    pose_vectors : (n, 6) float, optional
        the poses as UR pose vectors (metres, rotation vector in radians), written as they are.

    Returns
    -------
    Path of the file written.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if (gripper2base is None) == (pose_vectors is None):
        raise TypeError("write_robot_csv: give gripper2base or pose_vectors")
    if pose_vectors is None:
        poses = matrix_to_pose_vector(np.asarray(gripper2base, dtype=float).reshape(-1, 4, 4))
    else:
        poses = np.asarray(pose_vectors, dtype=float).reshape(-1, 6)
    if poses.shape[0] != t.size:
        raise HandeyeError(f"write_robot_csv: {t.size} times but {poses.shape[0]} poses")
    with atomic_write(path, what, newline="") as f:
        f.write(ROBOT_HEADER_LINE)
        for ti, p in zip(t, poses):
            f.write(robot_csv_line(ti, p))
    return Path(path)
