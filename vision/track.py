"""Run the vision pipeline over a session: one pose row per frame pair.

Damaged frames (missing or unreadable image, not a single-channel 8/16-bit
PNG, the wrong size, a bit depth other than the session's) are skipped with
one warning line each and counted; rows of ``frames.csv`` that the session
reader left out count as skipped too. The output is the spec's track CSV,
``t,ok,x,y,z,rx,ry,rz,residual_m``.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["TrackRow", "TrackLog", "read_frame_image", "track_session"]
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True, eq=False)
class TrackRow:
    """One frame pair: ``cam2marker`` (4, 4) or None, residual in metres, reason when not ok."""

    t: float
    ok: bool
    cam2marker: np.ndarray | None
    residual_m: float
    reason: str = ""


@dataclass(frozen=True, eq=False)
class TrackLog:
    """Result of :func:`track_session`.

    Attributes
    ----------
    rows : tuple of TrackRow, one per frame pair that could be read.
    frames_skipped : int, damaged frames (and damaged ``frames.csv`` rows).
    warnings : tuple of str, one line per skipped frame.
    """

    rows: tuple
    frames_skipped: int
    warnings: tuple

    @property
    def frames_ok(self) -> int:
        return sum(1 for r in self.rows if r.ok)


def read_frame_image(path) -> np.ndarray:
    """Read one IR frame as ``cv2.imread(path, cv2.IMREAD_UNCHANGED)`` would.

    Raises
    ------
    ValueError
        Missing or unreadable file, or not a single-channel 8/16-bit image.
    """
    import cv2

    path = Path(path)
    try:
        data = np.fromfile(os.fspath(path), dtype=np.uint8)
    except FileNotFoundError:
        raise HandeyeError(f"{path}: missing image") from None
    except OSError as exc:
        raise HandeyeError(f"{path}: unreadable image ({exc.strerror or exc})") from None
    head = data[:26].tobytes()
    if head[:8] == _PNG_SIGNATURE and len(head) >= 26 and head[12:16] == b"IHDR":
        depth, colour = head[24], head[25]
        if colour not in (0,):
            raise HandeyeError(f"{path}: expected a single-channel (grey) PNG, got colour type {colour}")
        if depth not in (8, 16):
            raise HandeyeError(f"{path}: wrong bit depth {depth}, expected 8 or 16")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise HandeyeError(f"{path}: unreadable image")
    if img.ndim != 2:
        raise HandeyeError(f"{path}: expected a single-channel image, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise HandeyeError(f"{path}: wrong bit depth ({img.dtype}), expected 8 or 16-bit")
    return img


def _default_warn(line: str) -> None:
    print(line, file=sys.stderr)


def track_session(session, *, progress=None, warn=None, config=None, tracker=None) -> TrackLog:
    """Estimate ``cam2marker`` for every frame pair of a session.

    Parameters
    ----------
    session : vision.session.Session
    progress : callable(done: int, total: int, row: TrackRow | None), optional
        Called after each frame pair (row None for a skipped frame).
    warn : callable(str), optional
        Receives one line per skipped frame (default: print to stderr).
    config : vision.pipeline.PipelineConfig, optional
        For a tracker made here (compiled backend).
    tracker : vision.pipeline.MarkerTracker, optional
        The tracker to use (``vision.pipeline.prepare_pipeline``'s), instead of a new one.

    Returns
    -------
    TrackLog
    """
    from vision.pipeline import MarkerTracker

    warn = warn or _default_warn
    if tracker is None:
        tracker = MarkerTracker(session.rig, session.marker, config)
    warnings = list(session.warnings)
    for line in session.warnings:
        warn(line)
    skipped = int(session.frame_rows_skipped)
    rows = []
    depth = None
    total = len(session.frames)
    for i, f in enumerate(session.frames):
        row = None
        try:
            left = read_frame_image(f.left)
            right = read_frame_image(f.right)
            tracker.check_image(left, str(f.left))
            tracker.check_image(right, str(f.right))
            if left.dtype != right.dtype:
                raise HandeyeError(f"{f.right}: wrong bit depth ({right.dtype}, left image is {left.dtype})")
            if depth is None:
                depth = left.dtype
            elif left.dtype != depth:
                raise HandeyeError(f"{f.left}: wrong bit depth ({left.dtype}, the session's frames are {depth})")
        except ValueError as exc:
            skipped += 1
            line = f"frame t={f.t:g} skipped: {exc}"
            warnings.append(line)
            warn(line)
        else:
            r = tracker.process(left, right)
            row = TrackRow(f.t, r.ok, r.cam2marker, r.residual_m, r.reason)
            rows.append(row)
        if progress is not None:
            progress(i + 1, total, row)
    return TrackLog(tuple(rows), skipped, tuple(warnings))
