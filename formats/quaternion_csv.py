"""The quaternion CSV: a header naming ``t,x,y,z,qx,qy,qz,qw`` in any order, one pose a row.

One of the pose layouts ``handeye solve`` reads (session format, "Calibration
from pose pairs"). The reader returns the poses as written: no direction or
unit is assumed (what they mean is ``calib.conventions``' business).
"""

from __future__ import annotations

import csv
import math
import re
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.rows import PoseFile, PoseRows, absurd_translation, floats, read_pose_text

__all__ = ["QUATERNION_COLUMNS", "QUATERNION_ALIASES", "QUATERNION_NORM_TOL", "read_quaternion_csv",
           "quaternion_header", "add_quaternion_row"]


#: Columns a quaternion CSV must name (any order, more allowed); ``qx..qw`` scalar-last.
QUATERNION_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
#: Other spellings of :data:`QUATERNION_COLUMNS` in a header (matched after lower-casing and removing
#: spaces and underscores, so ``q_x`` and ``QX`` are ``qx``): ``timestamp`` and ``time`` for ``t``,
#: ``tx, ty, tz`` for ``x, y, z`` (the TUM header).
QUATERNION_ALIASES = {"timestamp": "t", "time": "t", "tx": "x", "ty": "y", "tz": "z"}


#: Largest | |q| - 1 | of a quaternion row: quaternions written with 3 decimals stay well inside,
#: a corrupted component does not. Rows inside are normalised (SciPy), rows outside are damaged.
QUATERNION_NORM_TOL = 1e-2


def quaternion_header(fields) -> list[str]:
    """A quaternion CSV's column names as :data:`QUATERNION_COLUMNS` spells them (see :data:`QUATERNION_ALIASES`)."""
    names = [re.sub(r"[\s_]+", "", f).lower().lstrip("#") for f in fields]
    return [QUATERNION_ALIASES.get(n, n) for n in names]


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
    text = read_pose_text(path, what)
    rows = list(csv.reader(text.splitlines()))
    head = next((k for k, r in enumerate(rows) if r and any(f.strip() for f in r)), None)
    if head is None:
        raise HandeyeError(f"{path}: expected a {what} CSV with header t,x,y,z,qx,qy,qz,qw, got an empty file")
    header = quaternion_header(rows[head])
    missing = [c for c in QUATERNION_COLUMNS if c not in header]
    if missing:
        raise HandeyeError(f"{path}: expected a {what} CSV whose header names t,x,y,z,qx,qy,qz,qw (any order), "
                           f"got {','.join(header)[:80]} (missing {','.join(missing)})")
    col = {c: header.index(c) for c in QUATERNION_COLUMNS}
    ok_col = header.index("ok") if "ok" in header else None
    width = len(header)
    out = PoseRows(path, what, warn)
    for lineno, fields in enumerate(rows[head + 1:], start=head + 2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != width:
            out.skip(lineno, f"expected {width} fields, got {len(fields)}")
            continue
        t_field = fields[col["t"]].strip()
        t = (floats([t_field]) or [math.nan])[0]
        if not math.isfinite(t):
            out.skip(lineno, f"t: expected a finite number, got {t_field[:30]!r}")
            continue
        if ok_col is not None:
            ok_field = fields[ok_col].strip()
            ok = (floats([ok_field]) or [math.nan])[0]
            if ok not in (0.0, 1.0):
                out.skip(lineno, f"ok: expected 0 or 1, got {ok_field[:30]!r}")
                continue
            if ok == 0.0:
                out.without_pose += 1
                continue
        add_quaternion_row(out, lineno, t, [fields[col[c]] for c in QUATERNION_COLUMNS[1:]])
    return out.result("quaternion")


def add_quaternion_row(out: PoseRows, lineno: int, t: float, fields) -> None:
    """Check one row's ``x, y, z, qx, qy, qz, qw`` (text fields) and add its pose, or skip it naming why."""
    values = floats(fields)
    if values is None or not all(math.isfinite(v) for v in values):
        got = ",".join(f.strip() for f in fields)
        out.skip(lineno, f"expected 7 finite numbers x,y,z,qx,qy,qz,qw, got {got[:60]!r}")
        return
    absurd = absurd_translation(values[:3])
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
