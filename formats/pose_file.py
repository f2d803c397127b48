"""A pose file of ``handeye solve`` in any layout: which layout it is, and its reader.

The layouts (session format, "Calibration from pose pairs") are recognised by
content: the track CSV (:mod:`.track_csv`), robot.csv (:mod:`.robot_csv`), a
quaternion CSV (:mod:`.quaternion_csv`), 4x4 matrix text (:mod:`.matrix_text`)
and TUM lines (:mod:`.tum`). Each reader returns the poses as written: no
direction or unit is assumed (what they mean is ``calib.conventions``' business).
"""

from __future__ import annotations

import csv
from typing import Callable

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.matrix_text import read_matrix_text
from irhandeye.formats.quaternion_csv import QUATERNION_COLUMNS, quaternion_header, read_quaternion_csv
from irhandeye.formats.robot_csv import ROBOT_COLUMNS
from irhandeye.formats.rows import SEPARATORS, PoseFile, floats, read_pose_text
from irhandeye.formats.track_csv import POSE_COLUMNS, read_poses_csv
from irhandeye.formats.tum import read_tum_text

__all__ = ["POSE_LAYOUTS", "detect_pose_layout", "read_pose_file"]


#: Layouts :func:`detect_pose_layout` recognises: the track CSV, robot.csv, a quaternion CSV, 4x4 matrix
#: text, and lines of ``t x y z qx qy qz qw`` without a header (the TUM trajectory format, which ETH's
#: hand_eye_calibration also writes, comma-separated).
POSE_LAYOUTS = ("track", "robot", "quaternion", "matrix", "tum")


def _first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return line
    return ""


def detect_pose_layout(path, what: str = "pose") -> str:
    """The layout of a pose file, from its content: one of :data:`POSE_LAYOUTS`.

    ``"matrix"``: the first line that is not blank or a ``#`` comment holds 16 numbers;
    ``"tum"``: it holds 8 (``t x y z qx qy qz qw``, spaces or commas).
    Otherwise the first line is a CSV header: ``t,ok,x,y,z,rx,ry,rz,...`` is ``"track"``,
    ``t,x,y,z,rx,ry,rz,...`` is ``"robot"``, a header naming all of
    :data:`.quaternion_csv.QUATERNION_COLUMNS` (any order, its aliases allowed) is ``"quaternion"``.

    Raises
    ------
    HandeyeError
        Missing or unreadable file, not UTF-8, empty, or no layout recognised.
    """
    text = read_pose_text(path, what)
    line = _first_line(text)
    if not line:
        raise HandeyeError(f"{path}: expected a {what} file, got an empty file")
    tokens = [v for v in SEPARATORS.split(line.strip()) if v]
    if len(tokens) == 16 and floats(tokens) is not None:
        return "matrix"
    if len(tokens) == 8 and floats(tokens) is not None:
        return "tum"
    header = [h.strip() for h in next(csv.reader([line]))]
    if tuple(header[:len(POSE_COLUMNS)]) == POSE_COLUMNS:
        return "track"
    if tuple(header[:len(ROBOT_COLUMNS)]) == ROBOT_COLUMNS:
        return "robot"
    if set(QUATERNION_COLUMNS) <= set(quaternion_header(header)):
        return "quaternion"
    if floats(tokens) is not None:
        got = f"a line of {len(tokens)} numbers"
    else:
        got = f"header {line.strip()[:80]}"
    native = ROBOT_COLUMNS if what == "robot" else POSE_COLUMNS
    raise HandeyeError(f"{path}: expected header {','.join(native)} (or t,x,y,z,qx,qy,qz,qw in any order, or "
                       f"lines of 16 numbers: row-major 4x4 matrices, or lines of 8: t x y z qx qy qz qw) in a "
                       f"{what} file; got {got}")


def read_pose_file(path, *, what: str = "pose", warn: Callable[[str], None] | None = None,
                   quaternion_order: str = "xyzw") -> PoseFile:
    """Read a pose file in any layout but robot.csv's: the dispatcher of :func:`detect_pose_layout`.

    ``"track"`` goes to :func:`read_poses_csv`, ``"quaternion"`` to :func:`read_quaternion_csv`,
    ``"matrix"`` to :func:`read_matrix_text`, ``"tum"`` to :func:`read_tum_text`. The robot.csv
    layout (``t,x,y,z,rx,ry,rz``) has its own reader, ``robot.replay.read_robot_csv``, which a
    robot file in that layout goes to: asked to read one here, this raises, naming the file (with ``what="pose"`` it is likely the two files swapped). A
    track CSV given as the robot file is refused the same way.

    Parameters
    ----------
    path : str or Path
    what : str
        ``"pose"`` (camera poses) or ``"robot"``: for the messages and the layout checks.
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).
    quaternion_order : str
        Of a ``"tum"`` file (``calib.transforms.QUATERNION_ORDERS``); other layouts say what their numbers are.

    Returns
    -------
    PoseFile
    """
    layout = detect_pose_layout(path, what)
    if layout == "robot":
        hint = "; are the camera and robot files swapped?" if what == "pose" else ""
        raise HandeyeError(f"{path}: header {','.join(ROBOT_COLUMNS)} is robot.csv's layout: read it "
                           f"with robot.replay.read_robot_csv{hint}")
    if layout == "track":
        if what == "robot":
            raise HandeyeError(f"{path}: header {','.join(POSE_COLUMNS)} is the camera poses' track CSV, "
                               f"expected robot poses; are the camera and robot files swapped?")
        log = read_poses_csv(path, warn=warn)
        return PoseFile(t=log.t, poses=log.cam2marker, layout="track", lines=log.lines,
                        rows_skipped=log.rows_skipped, rows_without_pose=log.rows_without_marker,
                        rows_duplicate=log.rows_duplicate, warnings=log.warnings, covariance=log.covariance)
    if layout == "quaternion":
        return read_quaternion_csv(path, what=what, warn=warn)
    if layout == "tum":
        return read_tum_text(path, what=what, warn=warn, order=quaternion_order)
    return read_matrix_text(path, what=what, warn=warn)
