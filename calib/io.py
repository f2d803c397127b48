"""Files of the calibration stage: the per-frame pose CSV in, the result JSON out.

Formats: ``shared/spec/session-format.md`` ("Per-frame marker poses",
"Calibration result"). The pose CSV has the header
``t,ok,x,y,z,rx,ry,rz[,residual_m]`` (more columns allowed after these):
``x..rz`` is P_i = ``cam2marker`` as translation (metres) and rotation vector
(radians). Rows with ``ok = 0`` carry no pose: they are not used and are not
damaged. A damaged row (wrong width, a value that is not a finite number, an
``ok`` other than 0 or 1, ``t`` going back in time) is skipped, counted and
named in one warning line.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import csv
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from calib.transforms import pose_vector_to_matrix

__all__ = ["POSE_COLUMNS", "PoseLog", "read_csv_rows", "read_poses_csv", "write_result_json"]

#: Required leading columns of the pose CSV, in this order.
POSE_COLUMNS = ("t", "ok", "x", "y", "z", "rx", "ry", "rz")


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
    """

    t: np.ndarray
    cam2marker: np.ndarray
    rows_skipped: int
    warnings: tuple[str, ...]
    rows_without_marker: int = 0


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
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(csv.reader(f))
    except FileNotFoundError:
        raise HandeyeError(f"{path}: {what} CSV not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HandeyeError(f"{path}: cannot read {what} CSV: {exc}") from None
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
    no_marker = 0
    last_t = -math.inf
    for lineno, fields in rows:
        try:
            t = float(fields[0])
        except ValueError:
            t = math.nan
        if not math.isfinite(t):
            skip(lineno, f"t: expected a finite number, got {fields[0][:30]!r}")
            continue
        ok_field = fields[1].strip()
        try:
            ok_value = float(ok_field)
        except ValueError:
            ok_value = math.nan
        if ok_value not in (0.0, 1.0):
            skip(lineno, f"ok: expected 0 or 1, got {ok_field[:30]!r}")
            continue
        if t < last_t:
            skip(lineno, f"t={t!r} goes back in time (previous row t={last_t!r})")
            continue
        last_t = t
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
        t_list.append(t)
        poses.append(values)

    P = pose_vector_to_matrix(np.array(poses)) if poses else np.zeros((0, 4, 4))
    return PoseLog(t=np.array(t_list, dtype=float), cam2marker=P.reshape(-1, 4, 4), rows_skipped=len(warnings),
                   warnings=tuple(warnings), rows_without_marker=no_marker)


def _jsonable(obj):
    """Plain JSON types: arrays to lists, numpy scalars to Python, non-finite floats to null."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    raise HandeyeError(f"result JSON: cannot write a value of type {type(obj).__name__}")


def write_result_json(path, result: dict) -> Path:
    """Write the result JSON atomically: a temporary file in the same directory, then ``os.replace``.

    Non-finite numbers are written as ``null`` (JSON has no NaN). A reader
    never sees a half-written file, and an existing file is replaced only
    once the new one is complete.

    Returns
    -------
    Path of the written file.
    """
    path = Path(path)
    text = json.dumps(_jsonable(result), indent=2, allow_nan=False) + "\n"
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise HandeyeError(f"{path}: directory {directory} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
