"""Pose files: the per-frame pose CSV (the track format) with its reader and writer, and the other
pose layouts ``solve`` reads.

Formats: ``shared/spec/session-format.md`` ("Per-frame marker poses",
"Calibration from pose pairs"). The pose CSV has the header
``t,ok,x,y,z,rx,ry,rz[,residual_m]`` (more columns allowed after these):
``x..rz`` is P_i = ``cam2marker`` as translation (metres) and rotation vector
(radians). Rows with ``ok = 0`` carry no pose: they are not used and are not
damaged. A damaged row (wrong width, a value that is not a finite number, an
``ok`` other than 0 or 1) is skipped, counted and named in one warning line.
Rows out of time order are sorted by ``t`` (one warning line): a file is a
batch.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import csv
import io
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.formats.files import atomic_write, read_input_text
from irhandeye.calib.transforms import pose_vector_to_matrix

__all__ = [
    "POSE_COLUMNS",
    "POSE_LAYOUTS",
    "QUATERNION_COLUMNS",
    "QUATERNION_ORDERS",
    "ROBOT_VECTOR_COLUMNS",
    "MAX_ABS_TRANSLATION",
    "MAX_ROTATION_VECTOR",
    "MAX_ABS_TIME",
    "time_unit_hint",
    "skipped_detail",
    "QUATERNION_NORM_TOL",
    "PoseFile",
    "PoseLog",
    "detect_pose_layout",
    "read_tum_text",
    "read_csv_rows",
    "read_matrix_text",
    "read_pose_file",
    "read_poses_csv",
    "read_quaternion_csv",
    "write_track_csv",
    "TRACK_HEADER",
]

#: Required leading columns of the pose CSV, in this order.
POSE_COLUMNS = ("t", "ok", "x", "y", "z", "rx", "ry", "rz")
#: The header ``handeye track`` writes.
TRACK_HEADER = POSE_COLUMNS + ("residual_m",)


@dataclass(frozen=True)
class PoseLog:
    """What :func:`read_poses_csv` read.

    Attributes
    ----------
    t : (n,) float ndarray
        Times of the rows with a pose, seconds, non-decreasing.
    cam2marker : (n, 4, 4) float ndarray
        P_i, metres.
    rows_skipped : int
        Damaged rows skipped (each one named in ``warnings``).
    warnings : tuple of str
        One line per skipped row.
    rows_without_marker : int
        Rows with ``ok = 0`` (not used, not damaged).
    rows_duplicate : int
        Rows with a pose whose ``t`` an earlier pose row already has: skipped, the first kept
        (one line in ``warnings`` names them all).
    lines : (n,) int ndarray or None
        Line number (from 1) of each pose in the file.
    """

    t: np.ndarray
    cam2marker: np.ndarray
    rows_skipped: int
    warnings: tuple[str, ...]
    rows_without_marker: int = 0
    rows_duplicate: int = 0
    lines: np.ndarray | None = field(default=None, repr=False)


def _default_warn(line: str) -> None:
    print(line, file=sys.stderr)


def read_csv_rows(path, what: str, columns, *, header_text: str | None = None,
                  warn: Callable[[str], None] | None = None):
    """Rows of a CSV file whose header starts with ``columns``: the reading both session CSV readers share.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file holds, for the messages ("pose", "robot").
    columns : tuple of str
        Required leading header columns (more may follow).
    header_text : str, optional
        The header as the error message shows it (default ``",".join(columns)``).
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).

    Returns
    -------
    rows : iterator of (int, list of str)
        Line number and fields of each non-blank data row of the header's width, in file order
        (a row of another width is skipped as the iteration reaches it).
    skip : callable(lineno, why)
        Records and warns one skipped row (rows of another width already are).
    warnings : list of str
        The skipped rows' lines so far, appended to by ``skip``.

    Raises
    ------
    ValueError
        Missing or unreadable file, or a header not starting with ``columns``.
    """
    warn = _default_warn if warn is None else warn
    path = Path(path)
    text = read_input_text(path, f"{what} CSV")  # a FIFO, /dev/zero, Latin-1, UTF-16, binary: one line
    try:
        lines = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise HandeyeError(f"{path}: not a {what} CSV ({exc})") from None
    expected = header_text or ",".join(columns)
    if not lines:
        raise HandeyeError(f"{path}: expected header {expected}, got an empty file")
    header = [h.strip() for h in lines[0]]
    if tuple(header[:len(columns)]) != tuple(columns):
        got = ",".join(header) if header else "an empty line"
        raise HandeyeError(f"{path}: expected header {expected}, got {got[:80]}")
    width = len(header)
    warnings: list[str] = []

    def skip(lineno: int, why: str) -> None:
        msg = f"{path}: line {lineno}: skipped {what} row: {why}"
        warnings.append(msg)
        warn(msg)

    def rows():
        for lineno, fields in enumerate(lines[1:], start=2):
            if not fields or all(not f.strip() for f in fields):
                continue  # blank line
            if len(fields) != width:
                skip(lineno, f"expected {width} fields, got {len(fields)}")
                continue
            yield lineno, fields

    return rows(), skip, warnings


def read_poses_csv(path, *, warn: Callable[[str], None] | None = None) -> PoseLog:
    """Read a per-frame pose CSV (``handeye track`` output, or any tracker's).

    Parameters
    ----------
    path : str or Path
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).

    Returns
    -------
    PoseLog

    Raises
    ------
    ValueError
        Missing or unreadable file, or a header other than ``t,ok,x,y,z,rx,ry,rz[,...]``.
    """
    rows, skip, warnings = read_csv_rows(path, "pose", POSE_COLUMNS,
                                         header_text=",".join(POSE_COLUMNS) + "[,residual_m]", warn=warn)
    t_list: list[float] = []
    poses: list[list[float]] = []
    line_list: list[int] = []
    duplicates: list[int] = []
    no_marker = 0
    for lineno, fields in rows:
        try:
            t = float(fields[0])
        except ValueError:
            t = math.nan
        if not math.isfinite(t) or abs(t) > MAX_ABS_TIME:
            skip(lineno, f"t: expected a finite number of seconds (|t| <= {MAX_ABS_TIME:g}), got {fields[0][:30]!r}"
                 f"{time_unit_hint(t) if math.isfinite(t) else ''}")
            continue
        ok_field = fields[1].strip()
        try:
            ok_value = float(ok_field)
        except ValueError:
            ok_value = math.nan
        if ok_value not in (0.0, 1.0):
            skip(lineno, f"ok: expected 0 or 1, got {ok_field[:30]!r}")
            continue
        if ok_value == 0.0:
            no_marker += 1
            continue
        try:
            values = [float(v) for v in fields[2:8]]
        except ValueError:
            values = [math.nan]
        if not all(math.isfinite(v) for v in values):
            skip(lineno, f"expected 6 finite numbers x,y,z,rx,ry,rz, got {','.join(fields[2:8])[:60]!r}")
            continue
        absurd = _absurd_translation(values[:3])
        if not absurd and math.hypot(*values[3:6]) > MAX_ROTATION_VECTOR:
            absurd = (f"rotation vector of {math.hypot(*values[3:6]):.3g} rad is absurd "
                      f"(more than {MAX_ROTATION_VECTOR:.3g}: 4 pi)")
        if absurd:
            skip(lineno, absurd)
            continue
        t_list.append(t)
        poses.append(values)
        line_list.append(lineno)

    rows_skipped = len(warnings)
    keep = _time_order(t_list, line_list, duplicates, path, "pose", warnings, warn or _default_warn)
    t_list = [t_list[k] for k in keep]
    poses = [poses[k] for k in keep]
    line_list = [line_list[k] for k in keep]
    if duplicates:
        shown = ", ".join(str(k) for k in duplicates[:10]) + (", ..." if len(duplicates) > 10 else "")
        msg = (f"{path}: skipped {len(duplicates)} pose row(s) whose t an earlier row already has (the first kept): "
               f"line(s) {shown}")
        warnings.append(msg)
        (warn or _default_warn)(msg)
    P = pose_vector_to_matrix(np.array(poses)) if poses else np.zeros((0, 4, 4))
    return PoseLog(t=np.array(t_list, dtype=float), cam2marker=P.reshape(-1, 4, 4), rows_skipped=rows_skipped,
                   warnings=tuple(warnings), rows_without_marker=no_marker, rows_duplicate=len(duplicates),
                   lines=np.array(line_list, dtype=int))


# --------------------------------------------------------------------------- other pose layouts
#
# The layouts a pose file of `handeye solve` can have (session format, "Calibration from pose
# pairs"). Each reader returns the poses as written: no direction or unit is assumed (what
# they mean is calib.conventions' business). One reader per layout, one dispatcher.

#: Layouts :func:`detect_pose_layout` recognises: the track CSV, robot.csv, a quaternion CSV, 4x4 matrix
#: text, and lines of ``t x y z qx qy qz qw`` without a header (the TUM trajectory format, which ETH's
#: hand_eye_calibration also writes, comma-separated).
POSE_LAYOUTS = ("track", "robot", "quaternion", "matrix", "tum")
#: Orders of the four quaternion numbers of a header-less ``"tum"`` line: scalar-last (TUM, ROS, SciPy)
#: or scalar-first (Eigen, MATLAB, EuRoC). A quaternion CSV's header names its columns instead.
QUATERNION_ORDERS = ("xyzw", "wxyz")
#: Columns a quaternion CSV must name (any order, more allowed); ``qx..qw`` scalar-last.
QUATERNION_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
#: Other spellings of :data:`QUATERNION_COLUMNS` in a header (matched after lower-casing and removing
#: spaces and underscores, so ``q_x`` and ``QX`` are ``qx``): ``timestamp`` and ``time`` for ``t``,
#: ``tx, ty, tz`` for ``x, y, z`` (the TUM header).
QUATERNION_ALIASES = {"timestamp": "t", "time": "t", "tx": "x", "ty": "y", "tz": "z"}
#: Leading columns of robot.csv (``robot.replay.ROBOT_COLUMNS``; calib does not import robot).
ROBOT_VECTOR_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
#: A row whose translation is longer than this (in the file's units, metres or millimetres) is
#: damaged: no robot or tracker reaches 1000 km, so such a value is a corrupted field.
MAX_ABS_TRANSLATION = 1e6
#: A rotation vector longer than 4 pi (two full turns) is a corrupted field, not an orientation
#: (robot.replay.ROW_LIMITS uses the same bound for robot.csv).
MAX_ROTATION_VECTOR = 4.0 * math.pi
#: Largest |t| (seconds) of a pose or robot row: a controller's time since boot or a Unix time stay far below.
MAX_ABS_TIME = 1e10
#: Largest | |q| - 1 | of a quaternion row: quaternions written with 3 decimals stay well inside,
#: a corrupted component does not. Rows inside are normalised (SciPy), rows outside are damaged.
QUATERNION_NORM_TOL = 1e-2
#: Largest |R^T R - I| (elementwise) and |last row - [0, 0, 0, 1]| of a matrix row: 4x4 matrices
#: written with 4 decimals stay inside. Rows inside get the nearest rotation (SVD).
MATRIX_RIGID_TOL = 1e-3


def skipped_detail(warnings, path) -> str:
    """For an error that no usable row is left: '; the first skipped: line N: why' ('' if none was skipped)."""
    first = next((w for w in warnings if ": skipped " in w), None)
    return "" if first is None else f"; the first skipped: {first.removeprefix(f'{path}: ')}"


def time_unit_hint(t: float) -> str:
    """For a |t| beyond :data:`MAX_ABS_TIME`: the unit it looks like, as a clause for a message ('' if none).

    A Unix time of today is 1.7e9 s, so 1.7e12, 1.7e15 and 1.7e18 are the same instant in
    milliseconds, microseconds and nanoseconds (a ROS or logger export).
    """
    a = abs(float(t))
    for lo, unit, factor in ((1e17, "nanoseconds", "1e9"), (1e14, "microseconds", "1e6"),
                             (1e11, "milliseconds", "1e3")):
        if lo <= a < lo * 1e3:
            return f" ({unit}? times must be seconds: divide by {factor})"
    return ""


@dataclass(frozen=True)
class PoseFile:
    """What :func:`read_pose_file` read: timestamped rigid poses as written in the file.

    Attributes
    ----------
    t : (n,) float ndarray
        Times, seconds, strictly increasing (line index for the matrix layout).
    poses : (n, 4, 4) float ndarray
        The poses, in the file's direction and translation unit.
    layout : str
        One of :data:`POSE_LAYOUTS`.
    lines : (n,) int ndarray
        Line number (from 1) of each pose in the file.
    rows_skipped : int
        Damaged rows skipped (each one named in ``warnings``).
    rows_without_pose : int
        Rows with ``ok = 0`` (not used, not damaged).
    rows_duplicate : int
        Rows whose ``t`` an earlier row already had: skipped, the first kept (one line in
        ``warnings`` names them all). ``n + rows_skipped + rows_without_pose + rows_duplicate``
        is the number of data rows.
    warnings : tuple of str
    """

    t: np.ndarray
    poses: np.ndarray
    layout: str
    lines: np.ndarray
    rows_skipped: int
    rows_without_pose: int
    rows_duplicate: int
    warnings: tuple[str, ...]


def _absurd_translation(xyz) -> str:
    """Why a finite translation is absurd (longer than :data:`MAX_ABS_TRANSLATION`), or ''."""
    norm = math.hypot(*(float(v) for v in xyz))  # no overflow for 1e160
    if norm > MAX_ABS_TRANSLATION:
        return f"translation {norm:.3g} is absurd (more than {MAX_ABS_TRANSLATION:g} in the file's units)"
    return ""


def _read_text(path, what: str) -> str:
    """The file as text (UTF-8, an optional BOM), or one line naming the file."""
    return read_input_text(Path(path), f"{what} file")


def _first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return line
    return ""


def _floats(tokens) -> list[float] | None:
    try:
        return [float(v) for v in tokens]
    except ValueError:
        return None


_SEPARATORS = re.compile(r"[\s,]+")


def _quaternion_header(fields) -> list[str]:
    """A quaternion CSV's column names as :data:`QUATERNION_COLUMNS` spells them (see :data:`QUATERNION_ALIASES`)."""
    names = [re.sub(r"[\s_]+", "", f).lower().lstrip("#") for f in fields]
    return [QUATERNION_ALIASES.get(n, n) for n in names]


def detect_pose_layout(path, what: str = "pose") -> str:
    """The layout of a pose file, from its content: one of :data:`POSE_LAYOUTS`.

    ``"matrix"``: the first line that is not blank or a ``#`` comment holds 16 numbers;
    ``"tum"``: it holds 8 (``t x y z qx qy qz qw``, spaces or commas).
    Otherwise the first line is a CSV header: ``t,ok,x,y,z,rx,ry,rz,...`` is ``"track"``,
    ``t,x,y,z,rx,ry,rz,...`` is ``"robot"``, a header naming all of
    :data:`QUATERNION_COLUMNS` (any order, :data:`QUATERNION_ALIASES` allowed) is ``"quaternion"``.

    Raises
    ------
    HandeyeError
        Missing or unreadable file, not UTF-8, empty, or no layout recognised.
    """
    text = _read_text(path, what)
    line = _first_line(text)
    if not line:
        raise HandeyeError(f"{path}: expected a {what} file, got an empty file")
    tokens = [v for v in _SEPARATORS.split(line.strip()) if v]
    if len(tokens) == 16 and _floats(tokens) is not None:
        return "matrix"
    if len(tokens) == 8 and _floats(tokens) is not None:
        return "tum"
    header = [h.strip() for h in next(csv.reader([line]))]
    if tuple(header[:len(POSE_COLUMNS)]) == POSE_COLUMNS:
        return "track"
    if tuple(header[:len(ROBOT_VECTOR_COLUMNS)]) == ROBOT_VECTOR_COLUMNS:
        return "robot"
    if set(QUATERNION_COLUMNS) <= set(_quaternion_header(header)):
        return "quaternion"
    if _floats(tokens) is not None:
        got = f"a line of {len(tokens)} numbers"
    else:
        got = f"header {line.strip()[:80]}"
    native = ROBOT_VECTOR_COLUMNS if what == "robot" else POSE_COLUMNS
    raise HandeyeError(f"{path}: expected header {','.join(native)} (or t,x,y,z,qx,qy,qz,qw in any order, or "
                       f"lines of 16 numbers: row-major 4x4 matrices, or lines of 8: t x y z qx qy qz qw) in a "
                       f"{what} file; got {got}")


def _time_order(t, lines, duplicates, path, what, warnings, warn) -> list[int]:
    """Indices of the rows to keep, in time order: a file is a batch, its row order does not matter.

    Rows out of time order are sorted by ``t`` (stable: of equal times the first in the file
    comes first), with one warning line; rows whose ``t`` an earlier row already has are
    left out (the first kept) and their line numbers appended to ``duplicates``.
    """
    order = sorted(range(len(t)), key=lambda k: t[k])
    if order != list(range(len(t))):
        first = next(lines[k] for i, k in enumerate(order) if k != i)
        msg = (f"{path}: {what} rows not in time order (from line {first}): sorted by t")
        warnings.append(msg)
        warn(msg)
    keep = []
    for k in order:
        if keep and t[k] == t[keep[-1]]:
            duplicates.append(lines[k])
            continue
        keep.append(k)
    duplicates.sort()
    return keep


class _Collector:
    """The rows a reader keeps, and the ones it skips: one rule for every layout.

    Damaged rows are named one line each; rows are put in time order and rows whose ``t`` was
    already seen are skipped (the first kept) and named together in one line at the end
    (:func:`_time_order`).
    """

    def __init__(self, path, what: str, warn):
        self.path = Path(path)
        self.what = what
        self.warn = _default_warn if warn is None else warn
        self.t: list[float] = []
        self.poses: list[np.ndarray] = []
        self.lines: list[int] = []
        self.warnings: list[str] = []
        self.skipped = 0
        self.without_pose = 0
        self.duplicates: list[int] = []

    def skip(self, lineno: int, why: str) -> None:
        msg = f"{self.path}: line {lineno}: skipped {self.what} row: {why}"
        self.skipped += 1
        self.warnings.append(msg)
        self.warn(msg)

    def time(self, lineno: int, t: float) -> bool:
        """Check a row's ``t``: True if the row may be used (finite seconds within :data:`MAX_ABS_TIME`)."""
        if not math.isfinite(t):
            self.skip(lineno, f"t: expected a finite number, got {t!r}")
            return False
        if abs(t) > MAX_ABS_TIME:
            self.skip(lineno, f"t: expected seconds (|t| <= {MAX_ABS_TIME:g}), got {t:.6g}{time_unit_hint(t)}")
            return False
        return True

    def add(self, lineno: int, t: float, pose: np.ndarray) -> None:
        self.t.append(t)
        self.poses.append(pose)
        self.lines.append(lineno)

    def result(self, layout: str) -> PoseFile:
        keep = _time_order(self.t, self.lines, self.duplicates, self.path, self.what, self.warnings, self.warn)
        self.t = [self.t[k] for k in keep]
        self.poses = [self.poses[k] for k in keep]
        self.lines = [self.lines[k] for k in keep]
        if self.duplicates:
            shown = ", ".join(str(k) for k in self.duplicates[:10]) + (", ..." if len(self.duplicates) > 10 else "")
            msg = (f"{self.path}: skipped {len(self.duplicates)} {self.what} row(s) whose t an earlier row already "
                   f"has (the first kept): line(s) {shown}")
            self.warnings.append(msg)
            self.warn(msg)
        poses = np.array(self.poses, dtype=float).reshape(-1, 4, 4)
        return PoseFile(t=np.array(self.t, dtype=float), poses=poses, layout=layout,
                        lines=np.array(self.lines, dtype=int), rows_skipped=self.skipped,
                        rows_without_pose=self.without_pose, rows_duplicate=len(self.duplicates),
                        warnings=tuple(self.warnings))


def read_quaternion_csv(path, *, what: str = "pose", warn: Callable[[str], None] | None = None) -> PoseFile:
    """Read a CSV of poses as translation and quaternion: header naming ``t,x,y,z,qx,qy,qz,qw`` in any order.

    Quaternions are scalar-last ``(x, y, z, w)`` (SciPy's and ROS's order) and converted once,
    by ``scipy.spatial.transform.Rotation.from_quat`` (which normalises). A quaternion whose norm
    is off 1 by more than :data:`QUATERNION_NORM_TOL` is a damaged row. An ``ok`` column, if
    present, works as in the track CSV (0: no pose). Other columns are ignored; column names
    are matched without regard to case.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file holds, for the messages ("pose", "robot").
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).

    Returns
    -------
    PoseFile
        ``layout = "quaternion"``; ``poses`` as written (direction and unit of the file).
    """
    text = _read_text(path, what)
    rows = list(csv.reader(text.splitlines()))
    head = next((k for k, r in enumerate(rows) if r and any(f.strip() for f in r)), None)
    if head is None:
        raise HandeyeError(f"{path}: expected a {what} CSV with header t,x,y,z,qx,qy,qz,qw, got an empty file")
    header = _quaternion_header(rows[head])
    missing = [c for c in QUATERNION_COLUMNS if c not in header]
    if missing:
        raise HandeyeError(f"{path}: expected a {what} CSV whose header names t,x,y,z,qx,qy,qz,qw (any order), "
                           f"got {','.join(header)[:80]} (missing {','.join(missing)})")
    col = {c: header.index(c) for c in QUATERNION_COLUMNS}
    ok_col = header.index("ok") if "ok" in header else None
    width = len(header)
    out = _Collector(path, what, warn)
    for lineno, fields in enumerate(rows[head + 1:], start=head + 2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != width:
            out.skip(lineno, f"expected {width} fields, got {len(fields)}")
            continue
        t_field = fields[col["t"]].strip()
        t = (_floats([t_field]) or [math.nan])[0]
        if not math.isfinite(t):
            out.skip(lineno, f"t: expected a finite number, got {t_field[:30]!r}")
            continue
        if ok_col is not None:
            ok_field = fields[ok_col].strip()
            ok = (_floats([ok_field]) or [math.nan])[0]
            if ok not in (0.0, 1.0):
                out.skip(lineno, f"ok: expected 0 or 1, got {ok_field[:30]!r}")
                continue
            if ok == 0.0:
                out.without_pose += 1
                continue
        _add_quaternion_row(out, lineno, t, [fields[col[c]] for c in QUATERNION_COLUMNS[1:]])
    return out.result("quaternion")


def _add_quaternion_row(out: _Collector, lineno: int, t: float, fields) -> None:
    """Check one row's ``x, y, z, qx, qy, qz, qw`` (text fields) and add its pose, or skip it naming why."""
    values = _floats(fields)
    if values is None or not all(math.isfinite(v) for v in values):
        got = ",".join(f.strip() for f in fields)
        out.skip(lineno, f"expected 7 finite numbers x,y,z,qx,qy,qz,qw, got {got[:60]!r}")
        return
    absurd = _absurd_translation(values[:3])
    if absurd:
        out.skip(lineno, absurd)
        return
    norm = math.hypot(*values[3:])
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        out.skip(lineno, f"quaternion norm {norm:.6g}: expected a unit quaternion (within {QUATERNION_NORM_TOL:g})")
        return
    if not out.time(lineno, t):
        return
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:]).as_matrix()
    T[:3, 3] = values[:3]
    out.add(lineno, t, T)


def _lines_of_numbers(text: str, count: int, meaning: str, out: _Collector):
    """(index from 0, line number from 1, tokens) of each line of a header-less text file.

    Blank lines and ``#`` comments are passed over (they keep their number); a line without
    ``count`` tokens (spaces or commas) is skipped, named through ``out``.
    """
    for k, line in enumerate(text.splitlines()):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = [v for v in _SEPARATORS.split(line.strip()) if v]
        if len(tokens) != count:
            out.skip(k + 1, f"expected {count} numbers {meaning}, got {len(tokens)}")
            continue
        yield k, k + 1, tokens


def read_tum_text(path, *, what: str = "pose", warn: Callable[[str], None] | None = None,
                  order: str = "xyzw") -> PoseFile:
    """Read lines of ``t x y z qx qy qz qw`` without a header: the TUM trajectory format.

    Separated by spaces or commas (ETH's hand_eye_calibration writes this order as CSV); blank
    lines and ``#`` comments are skipped. The quaternion is scalar-last (Hamilton) by default;
    ``order="wxyz"`` reads ``t x y z qw qx qy qz`` (scalar-first, as EuRoC's files and Eigen
    write it). The checks are the quaternion CSV's: a row that is not 8 finite numbers, whose
    quaternion is off unit norm by more than :data:`QUATERNION_NORM_TOL` or whose translation
    is absurd is damaged.

    Returns
    -------
    PoseFile
        ``layout = "tum"``; ``poses`` as written (direction and unit of the file).
    """
    if order not in QUATERNION_ORDERS:
        raise HandeyeError(f"quaternion order: expected one of {', '.join(QUATERNION_ORDERS)}, got {order!r}")
    scalar_first = order == "wxyz"
    meaning = "t x y z qw qx qy qz" if scalar_first else "t x y z qx qy qz qw"
    out = _Collector(path, what, warn)
    for _, lineno, tokens in _lines_of_numbers(_read_text(path, what), 8, meaning, out):
        t = (_floats(tokens[:1]) or [math.nan])[0]
        if not math.isfinite(t):
            out.skip(lineno, f"t: expected a finite number, got {tokens[0][:30]!r}")
            continue
        fields = tokens[1:4] + tokens[5:8] + tokens[4:5] if scalar_first else tokens[1:]
        _add_quaternion_row(out, lineno, t, fields)
    return out.result("tum")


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
    out = _Collector(path, what, warn)
    for k, lineno, tokens in _lines_of_numbers(_read_text(path, what), 16, "(a row-major 4x4 matrix)", out):
        values = _floats(tokens)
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
        absurd = _absurd_translation(T[:3, 3])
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


def read_pose_file(path, *, what: str = "pose", warn: Callable[[str], None] | None = None,
                   quaternion_order: str = "xyzw") -> PoseFile:
    """Read a pose file in any layout but robot.csv's: the dispatcher of :func:`detect_pose_layout`.

    ``"track"`` goes to :func:`read_poses_csv`, ``"quaternion"`` to :func:`read_quaternion_csv`,
    ``"matrix"`` to :func:`read_matrix_text`, ``"tum"`` to :func:`read_tum_text`. The robot.csv
    layout (``t,x,y,z,rx,ry,rz``) has its own reader, ``robot.replay.read_robot_csv``, which a
    robot file in that layout goes to (calib does not import robot): asked to read one here,
    this raises, naming the file (with ``what="pose"`` it is likely the two files swapped). A
    track CSV given as the robot file is refused the same way.

    Parameters
    ----------
    path : str or Path
    what : str
        ``"pose"`` (camera poses) or ``"robot"``: for the messages and the layout checks.
    warn : callable(str), optional
        Receives one line per skipped row (default: print it to stderr).
    quaternion_order : str
        Of a ``"tum"`` file (:data:`QUATERNION_ORDERS`); other layouts say what their numbers are.

    Returns
    -------
    PoseFile
    """
    layout = detect_pose_layout(path, what)
    if layout == "robot":
        hint = "; are the camera and robot files swapped?" if what == "pose" else ""
        raise HandeyeError(f"{path}: header {','.join(ROBOT_VECTOR_COLUMNS)} is robot.csv's layout: read it "
                           f"with robot.replay.read_robot_csv{hint}")
    if layout == "track":
        if what == "robot":
            raise HandeyeError(f"{path}: header {','.join(POSE_COLUMNS)} is the camera poses' track CSV, "
                               f"expected robot poses; are the camera and robot files swapped?")
        log = read_poses_csv(path, warn=warn)
        return PoseFile(t=log.t, poses=log.cam2marker, layout="track", lines=log.lines,
                        rows_skipped=log.rows_skipped, rows_without_pose=log.rows_without_marker,
                        rows_duplicate=log.rows_duplicate, warnings=log.warnings)
    if layout == "quaternion":
        return read_quaternion_csv(path, what=what, warn=warn)
    if layout == "tum":
        return read_tum_text(path, what=what, warn=warn, order=quaternion_order)
    return read_matrix_text(path, what=what, warn=warn)


def write_track_csv(path, rows, what: str = "--out") -> Path:
    """Write the track CSV ``t,ok,x,y,z,rx,ry,rz,residual_m`` (pose columns empty where not ok).

    Parameters
    ----------
    path : str or Path
    rows : iterable of objects with ``t``, ``ok``, ``cam2marker`` ((4, 4) or None) and ``residual_m``
        One per frame pair (``vision.track.TrackRow``).

    Written atomically (``formats.files.atomic_write``).
    """
    from irhandeye.calib.transforms import matrix_to_pose_vector

    with atomic_write(path, what, newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(TRACK_HEADER)
        for r in rows:
            if r.ok and r.cam2marker is not None:
                v = matrix_to_pose_vector(r.cam2marker)
                w.writerow([repr(float(r.t)), 1, *(f"{x:.9g}" for x in v), f"{r.residual_m:.6g}"])
            else:
                w.writerow([repr(float(r.t)), 0, "", "", "", "", "", "", ""])
    return Path(path)
