"""What the rows of every pose and robot file share: their bounds, the one line per skipped row, time order.

The readers of the track CSV, robot.csv, the quaternion CSV, the TUM lines and
the matrix text (session format, "Per-frame marker poses", "robot.csv",
"Calibration from pose pairs") skip a damaged row, name it in one warning line
and use the rest; rows out of time order are sorted by ``t`` (a file is a
batch) and a row whose ``t`` an earlier row already has is skipped, the first
kept. The rules of that, and the bounds beyond which a finite value is a
corrupted field, are here, once.
"""

from __future__ import annotations

import csv
import io
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import read_input_text

__all__ = ["MAX_ABS_TRANSLATION", "MAX_ROTATION_VECTOR", "MAX_ABS_TIME", "PoseFile", "PoseRows", "read_csv_rows",
           "skipped_detail", "time_unit_hint", "time_order", "absurd_translation", "read_pose_text",
           "lines_of_numbers", "floats", "default_warn", "SEPARATORS"]


#: A row whose translation is longer than this (in the file's units, metres or millimetres) is
#: damaged: no robot or tracker reaches 1000 km, so such a value is a corrupted field.
MAX_ABS_TRANSLATION = 1e6
#: A rotation vector longer than 4 pi (two full turns) is a corrupted field, not an orientation
#: (of a pose row and, in ``robot_csv.ROW_LIMITS``, of a robot row).
MAX_ROTATION_VECTOR = 4.0 * math.pi
#: Largest |t| (seconds) of a pose or robot row: a controller's time since boot or a Unix time stay far below.
MAX_ABS_TIME = 1e10


def default_warn(line: str) -> None:
    """Where a skipped row's line goes when the caller gives no ``warn``: stderr."""
    print(line, file=sys.stderr)


def read_csv_rows(path, what: str, columns, *, header_text: str | None = None,
                  warn: Callable[[str], None] | None = None, header_out: list | None = None):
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
    header_out : list, optional
        Receives the header's column names.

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
    warn = default_warn if warn is None else warn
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
    if header_out is not None:
        header_out[:] = header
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
    """What a pose file reader (``pose_file.read_pose_file`` and each layout's) read: rigid poses as written.

    Attributes
    ----------
    t : (n,) float ndarray
        Times, seconds, strictly increasing (line index for the matrix layout).
    poses : (n, 4, 4) float ndarray
        The poses, in the file's direction and translation unit.
    layout : str
        One of ``pose_file.POSE_LAYOUTS``.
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
    covariance : (n, 6, 6) float ndarray or None
        Each pose's covariance where the layout carries one (the track CSV's ``cov_*`` columns;
        nan where its row has none), else None.
    """

    t: np.ndarray
    poses: np.ndarray
    layout: str
    lines: np.ndarray
    rows_skipped: int
    rows_without_pose: int
    rows_duplicate: int
    warnings: tuple[str, ...]
    covariance: np.ndarray | None = None


def absurd_translation(xyz) -> str:
    """Why a finite translation is absurd (longer than :data:`MAX_ABS_TRANSLATION`), or ''."""
    norm = math.hypot(*(float(v) for v in xyz))  # no overflow for 1e160
    if norm > MAX_ABS_TRANSLATION:
        return f"translation {norm:.3g} is absurd (more than {MAX_ABS_TRANSLATION:g} in the file's units)"
    return ""


def read_pose_text(path, what: str) -> str:
    """The file as text (UTF-8, an optional BOM), or one line naming the file."""
    return read_input_text(Path(path), f"{what} file")


def floats(tokens) -> list[float] | None:
    try:
        return [float(v) for v in tokens]
    except ValueError:
        return None


SEPARATORS = re.compile(r"[\s,]+")


def time_order(t, lines, duplicates, path, what, warnings, warn) -> list[int]:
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


class PoseRows:
    """The rows a reader keeps, and the ones it skips: one rule for every layout.

    Damaged rows are named one line each; rows are put in time order and rows whose ``t`` was
    already seen are skipped (the first kept) and named together in one line at the end
    (:func:`time_order`).
    """

    def __init__(self, path, what: str, warn):
        self.path = Path(path)
        self.what = what
        self.warn = default_warn if warn is None else warn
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
        keep = time_order(self.t, self.lines, self.duplicates, self.path, self.what, self.warnings, self.warn)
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


def lines_of_numbers(text: str, count: int, meaning: str, out: PoseRows):
    """(index from 0, line number from 1, tokens) of each line of a header-less text file.

    Blank lines and ``#`` comments are passed over (they keep their number); a line without
    ``count`` tokens (spaces or commas) is skipped, named through ``out``.
    """
    for k, line in enumerate(text.splitlines()):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = [v for v in SEPARATORS.split(line.strip()) if v]
        if len(tokens) != count:
            out.skip(k + 1, f"expected {count} numbers {meaning}, got {len(tokens)}")
            continue
        yield k, k + 1, tokens
