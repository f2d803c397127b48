"""``frames.csv``: the stereo frames of a session, their times and image files, with its reader and writer.

Format (session format, "frames.csv"): header ``t,left,right``, then one row per
frame pair, ``t`` in seconds (increasing), the image paths relative to the
session directory. A damaged row is skipped, counted and named in one line.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import read_input_text, write_text_atomic

__all__ = ["FRAMES_COLUMNS", "FrameRef", "read_frames_csv", "frames_csv_line", "write_frames_csv"]


#: The header of frames.csv.
FRAMES_COLUMNS = ("t", "left", "right")


@dataclass(frozen=True)
class FrameRef:
    """One stereo frame pair: time (s) and the absolute paths of both images."""

    t: float
    left: Path
    right: Path


def _csv_rows(path, text: str):
    """The rows of CSV ``text``, a damaged row (an unclosed quote, an endless field) named in one line."""
    reader = csv.reader(io.StringIO(text, newline=""))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise HandeyeError(f"{path}: line {reader.line_num}: not CSV ({exc})") from None
        yield row


def read_frames_csv(path, root=None) -> tuple[tuple, int, tuple]:
    """Read ``frames.csv``.

    Parameters
    ----------
    path : str or Path
    root : Path, optional
        Directory the image paths are relative to (default: the file's directory).

    Returns
    -------
    (frames, rows_skipped, warnings) : tuple of FrameRef, int, tuple of str.

    Raises
    ------
    ValueError
        Missing file or a header without ``t,left,right``.
    """
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    text = read_input_text(path, "frames CSV")  # a BOM (a spreadsheet's) is not part of "t"
    frames, warnings = [], []
    skipped = 0
    reader = _csv_rows(path, text)
    header = next(reader, None)
    names = [h.strip() for h in header] if header else []
    if tuple(names[:3]) != FRAMES_COLUMNS:
        raise HandeyeError(f"{path}: expected header t,left,right, got {','.join(names) or 'an empty file'}")
    last_t = -math.inf
    for line_no, row in enumerate(reader, start=2):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        why = None
        if len(row) != len(names):
            why = f"{len(row)} columns, {len(names)} expected"
        else:
            try:
                t = float(row[0])
            except ValueError:
                t = math.nan
            if not math.isfinite(t):
                why = f"t is not a finite number ({row[0][:30]!r})"
            elif t <= last_t:
                why = f"t={t:g} does not increase (previous {last_t:g})"
            elif not row[1].strip() or not row[2].strip():
                why = "empty image path"
        if why:
            skipped += 1
            warnings.append(f"{path}:{line_no}: frame row skipped: {why}")
            continue
        last_t = t
        frames.append(FrameRef(t=t, left=root / row[1].strip(), right=root / row[2].strip()))
    return tuple(frames), skipped, tuple(warnings)


def frames_csv_line(t: float, left: str, right: str) -> str:
    """One ``frames.csv`` row with its newline (``t`` at full double precision)."""
    if any(c in str(name) for name in (left, right) for c in ',"\n\r'):
        raise HandeyeError(f"frames.csv: image names may not hold commas, quotes or newlines: {left!r}, {right!r}")
    return f"{float(t)!r},{left},{right}\n"


def write_frames_csv(path, rows) -> Path:
    """Write ``frames.csv`` from ``(t, left, right)`` rows (paths relative to the session), atomically."""
    text = ",".join(FRAMES_COLUMNS) + "\n" + "".join(frames_csv_line(t, left, right) for t, left, right in rows)
    return write_text_atomic(path, text, "frames.csv")
