"""The track CSV: the per-frame ``cam2marker`` poses ``handeye track`` writes, with its reader and writer.

Format: ``shared/spec/session-format.md`` ("Per-frame marker poses"). The
header is ``t,ok,x,y,z,rx,ry,rz[,residual_m]`` (more columns allowed after
these): ``x..rz`` is P_i = ``cam2marker`` as translation (metres) and rotation
vector (radians). Rows with ``ok = 0`` carry no pose: they are not used and are
not damaged. A damaged row (wrong width, a value that is not a finite number, an
``ok`` other than 0 or 1) is skipped, counted and named in one warning line.
Rows out of time order are sorted by ``t`` (one warning line): a file is a
batch.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from irhandeye.calib.transforms import matrix_to_pose_vector, pose_vector_to_matrix
from irhandeye.formats.files import atomic_write
from irhandeye.formats.rows import (MAX_ABS_TIME, MAX_ROTATION_VECTOR, absurd_translation, default_warn,
                                    read_csv_rows, time_order, time_unit_hint)

__all__ = ["POSE_COLUMNS", "TRACK_HEADER", "COVARIANCE_COLUMNS", "PoseLog", "read_poses_csv", "write_track_csv"]


#: Required leading columns of the pose CSV, in this order.
POSE_COLUMNS = ("t", "ok", "x", "y", "z", "rx", "ry", "rz")
#: The header ``handeye track`` writes.
TRACK_HEADER = POSE_COLUMNS + ("residual_m",)
#: Optional columns of the track CSV after these: the upper triangle, row by row, of each pose's
#: (6, 6) covariance of (rotation vector rad, translation m), both in the marker frame
#: (``vision.pose.pose_covariance``); empty where a row has none.
COVARIANCE_COLUMNS = tuple(f"cov_{i}{j}" for i in range(6) for j in range(i, 6))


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
    covariance : (n, 6, 6) float ndarray or None
        Each pose's covariance (:data:`COVARIANCE_COLUMNS`), nan where its row has none; None
        when the file has no such columns.
    """

    t: np.ndarray
    cam2marker: np.ndarray
    rows_skipped: int
    warnings: tuple[str, ...]
    rows_without_marker: int = 0
    rows_duplicate: int = 0
    lines: np.ndarray | None = field(default=None, repr=False)
    covariance: np.ndarray | None = field(default=None, repr=False)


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
    header: list[str] = []
    rows, skip, warnings = read_csv_rows(path, "pose", POSE_COLUMNS,
                                         header_text=",".join(POSE_COLUMNS) + "[,residual_m]", warn=warn,
                                         header_out=header)
    cov_at = [header.index(c) for c in COVARIANCE_COLUMNS] if set(COVARIANCE_COLUMNS) <= set(header) else None
    covs: list[np.ndarray] = []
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
        absurd = absurd_translation(values[:3])
        if not absurd and math.hypot(*values[3:6]) > MAX_ROTATION_VECTOR:
            absurd = (f"rotation vector of {math.hypot(*values[3:6]):.3g} rad is absurd "
                      f"(more than {MAX_ROTATION_VECTOR:.3g}: 4 pi)")
        if absurd:
            skip(lineno, absurd)
            continue
        t_list.append(t)
        poses.append(values)
        line_list.append(lineno)
        if cov_at is not None:
            covs.append(_covariance(fields, cov_at))

    rows_skipped = len(warnings)
    keep = time_order(t_list, line_list, duplicates, path, "pose", warnings, warn or default_warn)
    t_list = [t_list[k] for k in keep]
    poses = [poses[k] for k in keep]
    line_list = [line_list[k] for k in keep]
    cov = np.array([covs[k] for k in keep]).reshape(-1, 6, 6) if cov_at is not None else None
    if duplicates:
        shown = ", ".join(str(k) for k in duplicates[:10]) + (", ..." if len(duplicates) > 10 else "")
        msg = (f"{path}: skipped {len(duplicates)} pose row(s) whose t an earlier row already has (the first kept): "
               f"line(s) {shown}")
        warnings.append(msg)
        (warn or default_warn)(msg)
    P = pose_vector_to_matrix(np.array(poses)) if poses else np.zeros((0, 4, 4))
    return PoseLog(t=np.array(t_list, dtype=float), cam2marker=P.reshape(-1, 4, 4), rows_skipped=rows_skipped,
                   warnings=tuple(warnings), rows_without_marker=no_marker, rows_duplicate=len(duplicates),
                   lines=np.array(line_list, dtype=int), covariance=cov)


def _covariance(fields, at) -> np.ndarray:
    """A row's (6, 6) covariance from its upper-triangle fields at ``at``; nan unless all 21 are
    finite numbers."""
    try:
        v = [float(fields[i]) for i in at]
    except ValueError:
        return np.full((6, 6), np.nan)
    C = np.zeros((6, 6))
    C[np.triu_indices(6)] = v
    C = C + np.triu(C, 1).T
    return C if np.all(np.isfinite(C)) else np.full((6, 6), np.nan)


def write_track_csv(path, rows, what: str = "--out") -> Path:
    """Write the track CSV ``t,ok,x,y,z,rx,ry,rz,residual_m`` (pose columns empty where not ok),
    and :data:`COVARIANCE_COLUMNS` when a row has a ``covariance``.

    Parameters
    ----------
    path : str or Path
    rows : iterable of objects with ``t``, ``ok``, ``cam2marker`` ((4, 4) or None) and ``residual_m``,
        and optionally ``covariance`` ((6, 6) or None). One per frame pair (``vision.track.TrackRow``).

    Written atomically (``formats.files.atomic_write``).
    """
    rows = list(rows)
    with_cov = any(getattr(r, "covariance", None) is not None for r in rows)
    upper = np.triu_indices(6)
    with atomic_write(path, what, newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(TRACK_HEADER + (COVARIANCE_COLUMNS if with_cov else ()))
        for r in rows:
            cov = getattr(r, "covariance", None) if with_cov else None
            extra = [f"{x:.6g}" for x in np.asarray(cov)[upper]] if cov is not None and r.ok else \
                [""] * (len(COVARIANCE_COLUMNS) if with_cov else 0)
            if r.ok and r.cam2marker is not None:
                v = matrix_to_pose_vector(r.cam2marker)
                w.writerow([repr(float(r.t)), 1, *(f"{x:.9g}" for x in v), f"{r.residual_m:.6g}", *extra])
            else:
                w.writerow([repr(float(r.t)), 0, "", "", "", "", "", "", "", *extra])
    return Path(path)
