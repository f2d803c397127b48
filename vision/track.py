"""Run the vision pipeline over a session: one pose row per frame pair.

Damaged frames (missing or unreadable image, not a regular file, not a PNG,
not a single-channel 8/16-bit PNG, the wrong size or an absurd one, a bit
depth other than the session's) are skipped with one warning line each and
counted, checked from the PNG header before decoding where it can be; rows of ``frames.csv`` that the session
reader left out count as skipped too. The output is the spec's track CSV,
``t,ok,x,y,z,rx,ry,rz,residual_m`` and the covariance of each pose: the fit's
(``vision.pose.pose_covariance``) times the centres' noise variance, pooled over
the session's fit residuals.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import contextlib
import dataclasses
import os
import stat
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["TrackRow", "TrackLog", "read_frame_image", "read_frame_pairs", "default_jobs", "native_stderr_silenced",
           "track_session", "MAX_PIXELS", "read_image_bytes", "decode_image"]
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True, eq=False)
class TrackRow:
    """One frame pair: ``cam2marker`` (4, 4) or None, residual in metres, reason when not ok, and
    the (6, 6) covariance of ``cam2marker`` or None (``vision.pose.pose_covariance``'s order and
    frame, rad and m)."""

    t: float
    ok: bool
    cam2marker: np.ndarray | None
    residual_m: float
    reason: str = ""
    covariance: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TrackLog:
    """Result of :func:`track_session`.

    Attributes
    ----------
    rows : tuple of TrackRow, one per frame pair that could be read.
    frames_skipped : int, damaged frames (and damaged ``frames.csv`` rows).
    warnings : tuple of str, one line per skipped frame.
    layout_mismatch : str
        Where many frames lost the marker because its layout does not fit the
        images: the one line that says so (``vision.marker_learning.diagnose_layout``).
    cameras_swapped : str
        Where many frames lost the marker and find it with the left and right
        images exchanged (``vision.pipeline.swapped_views``): the one line that
        says so and names the fix. The layout is then not diagnosed.
    """

    rows: tuple
    frames_skipped: int
    warnings: tuple
    layout_mismatch: str = ""
    cameras_swapped: str = ""

    @property
    def mismatch(self) -> str:
        """What the images contradict (the cameras' order, else the layout), or ""."""
        return self.cameras_swapped or self.layout_mismatch

    @property
    def frames_ok(self) -> int:
        return sum(1 for r in self.rows if r.ok)


#: Largest image a frame may be, pixels: a valid PNG header can announce 2^62.
MAX_PIXELS = 1 << 30
#: Largest image file read, bytes (a 1280x1024 16-bit PNG is under 3 MB).
MAX_FILE_BYTES = 1 << 29
_JPEG_SIGNATURE = b"\xff\xd8\xff"


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "FIFO"), (stat.S_ISDIR, "directory"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device"), (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def decode_image(raw: bytes, flags: int):
    """``cv2.imdecode`` of an image file's bytes with ``flags`` (``cv2.IMREAD_*``): the image, or None
    where OpenCV cannot read it (it returns None or raises, by version and format)."""
    import cv2

    try:
        return cv2.imdecode(np.frombuffer(raw, np.uint8), flags)
    except cv2.error:
        return None


def read_image_bytes(path) -> bytes:
    """An image file's bytes; a FIFO, device or directory is refused without blocking on it
    (opened non-blocking, then ``fstat``), and so is a file over :data:`MAX_FILE_BYTES`.

    The one reader of image files: the session's frames here and the live
    image-sequence camera (``irhandeye.cameras``) alike. Raises ``HandeyeError``
    naming the file.
    """
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise HandeyeError(f"{path}: missing image") from None
    except OSError as exc:
        raise HandeyeError(f"{path}: unreadable image ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise HandeyeError(f"{path}: not a regular file (a {_file_kind(st.st_mode)}), expected a PNG image")
        if st.st_size > MAX_FILE_BYTES:
            raise HandeyeError(f"{path}: {st.st_size} bytes, too large for a frame (at most {MAX_FILE_BYTES})")
        chunks, n = [], 0
        while True:
            b = os.read(fd, max(st.st_size - n, 0) + 65536)
            if not b:
                break
            chunks.append(b)
            n += len(b)
            if n > MAX_FILE_BYTES:
                raise HandeyeError(f"{path}: more than {MAX_FILE_BYTES} bytes, too large for a frame")
        return b"".join(chunks)
    except OSError as exc:
        raise HandeyeError(f"{path}: unreadable image ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def read_frame_image(path, expected_size=None) -> np.ndarray:
    """Read one IR frame as ``cv2.imread(path, cv2.IMREAD_UNCHANGED)`` would, after checking
    what can be checked before decoding.

    The file must be a regular file (a FIFO among the images would block a
    plain read forever) holding a PNG (the session format's: JPEG data in a
    ``.png`` is lossy and refused, with its name) whose header announces a
    single-channel 8/16-bit image of at most :data:`MAX_PIXELS` pixels, and of
    ``expected_size`` when given: decoding never starts on a frame that would
    be refused after it, or that would not fit in memory.

    Parameters
    ----------
    path : path-like
    expected_size : (width, height), optional
        The rig's image size.

    Raises
    ------
    HandeyeError
        Missing, unreadable or non-regular file, not a PNG, a header out of
        bounds or of the wrong size, or not a single-channel 8/16-bit image.
    """
    import cv2

    path = Path(path)
    raw = read_image_bytes(path)
    head = raw[:26]
    if head[:8] != _PNG_SIGNATURE:
        if head[:3] == _JPEG_SIGNATURE:
            raise HandeyeError(f"{path}: JPEG data, expected a PNG image (lossy compression moves the blob centres)")
        raise HandeyeError(f"{path}: unreadable image (not a PNG)")
    if len(head) < 26 or head[12:16] != b"IHDR":
        raise HandeyeError(f"{path}: unreadable image (no PNG header)")
    width, height = struct.unpack(">II", head[16:24])
    depth, colour = head[24], head[25]
    if colour not in (0,):
        raise HandeyeError(f"{path}: expected a single-channel (grey) PNG, got colour type {colour}")
    if depth not in (8, 16):
        raise HandeyeError(f"{path}: wrong bit depth {depth}, expected 8 or 16")
    if expected_size is not None and (width, height) != tuple(expected_size):
        w, h = expected_size
        raise HandeyeError(f"{path}: expected {w}x{h} pixels, got {width}x{height}")
    if width * height > MAX_PIXELS or width == 0 or height == 0:
        raise HandeyeError(f"{path}: a {width}x{height} image, expected at most {MAX_PIXELS} pixels")
    img = decode_image(raw, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise HandeyeError(f"{path}: unreadable image")
    if img.ndim != 2:
        raise HandeyeError(f"{path}: expected a single-channel image, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise HandeyeError(f"{path}: wrong bit depth ({img.dtype}), expected 8 or 16-bit")
    return img


def default_jobs() -> int:
    """Decoding threads by default: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def read_frame_pairs(frames, *, jobs: int | None = None, expected_size=None):
    """Decode the images of ``frames`` in parallel, in order, with a bounded read-ahead.

    ``cv2.imdecode`` releases the GIL, so ``jobs`` threads decode side by side
    while the caller tracks; at most ``2 * jobs`` pairs are decoded ahead of
    the one the caller holds (bounded memory). ``jobs=1`` reads in the
    caller's thread.

    Parameters
    ----------
    frames : sequence of vision.session.Frame
    jobs : int, optional
        Decoding threads (default :func:`default_jobs`).
    expected_size : (width, height), optional
        As :func:`read_frame_image`.

    Yields
    ------
    (frame, left, right, error) : the images, or None and the HandeyeError of
    the first image that could not be read.
    """
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise HandeyeError(f"--jobs: expected a positive number of decoding threads, got {jobs}")

    def read(f):
        try:
            return f, read_frame_image(f.left, expected_size), read_frame_image(f.right, expected_size), None
        except HandeyeError as exc:
            return f, None, None, exc

    if jobs == 1:
        for f in frames:
            yield read(f)
        return
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    it = iter(frames)
    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="decode") as pool:
        pending = deque()
        try:
            for f in it:
                pending.append(pool.submit(read, f))
                if len(pending) >= 2 * jobs:
                    break
            while pending:
                out = pending.popleft().result()
                for f in it:
                    pending.append(pool.submit(read, f))
                    break
                yield out
        finally:
            for fut in pending:
                fut.cancel()


@contextlib.contextmanager
def native_stderr_silenced():
    """Keep native libraries' own lines off standard error: OpenCV's log silenced, and what
    writes to file descriptor 2 directly (libpng's "libpng error: ..." for a damaged PNG)
    sent to the null device, while Python's ``sys.stderr`` keeps writing to the real
    standard error. A damaged frame is named once, by our warning."""
    try:
        import cv2

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except (ImportError, AttributeError):
        pass
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        on_fd2 = sys.stderr.fileno() == 2
    except (OSError, ValueError, AttributeError):  # replaced (a test's capture): not on fd 2 anyway
        on_fd2 = False
    null = os.open(os.devnull, os.O_WRONLY)
    old = sys.stderr
    stream = None
    try:
        if on_fd2:
            stream = os.fdopen(os.dup(saved), "w", buffering=1, encoding=getattr(old, "encoding", None) or "utf-8",
                               errors="backslashreplace")
            sys.stderr = stream
        os.dup2(null, 2)
        yield
    finally:
        try:
            if stream is not None:
                stream.flush()
        finally:
            sys.stderr = old
            os.dup2(saved, 2)
            os.close(saved)
            os.close(null)
            if stream is not None:
                stream.close()


def _default_warn(line: str) -> None:
    print(line, file=sys.stderr)


def track_session(session, *, progress=None, warn=None, config=None, tracker=None, jobs: int | None = None,
                  quiet_native: bool = False, marker_file: str = "marker.yaml", initial: str | None = None,
                  rig_file: str | None = None) -> TrackLog:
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
    jobs : int, optional
        Decoding threads (:func:`read_frame_pairs`; default all cores).
    quiet_native : bool
        Silence native libraries' own stderr lines meanwhile (:func:`native_stderr_silenced`;
        the command line does).
    marker_file : str
        The layout's file, as :attr:`TrackLog.layout_mismatch` names it.
    initial, rig_file : str, optional
        The layout and rig given in place of the session's own, which the
        commands :attr:`TrackLog.layout_mismatch` suggests use
        (``vision.marker_learning.diagnose_layout``).

    Returns
    -------
    TrackLog
    """
    from irhandeye.vision.pipeline import MarkerTracker

    warn = warn or _default_warn
    if tracker is None:
        tracker = MarkerTracker(session.rig, session.marker, config)
    warnings = list(session.warnings)
    for line in session.warnings:
        warn(line)
    skipped = int(session.frame_rows_skipped)
    rows, read = [], []
    unit = []  # (row, covariance per px^2, LEDs, reprojection rms) of the frames with a pose
    depth = None
    total = len(session.frames)
    quiet = native_stderr_silenced() if quiet_native else contextlib.nullcontext()
    with quiet:
        pairs = read_frame_pairs(session.frames, jobs=jobs, expected_size=tuple(session.rig.image_size))
        for i, (f, left, right, error) in enumerate(pairs):
            row = None
            try:
                if error is not None:
                    raise error
                tracker.check_image(left, str(f.left))
                tracker.check_image(right, str(f.right))
                if left.dtype != right.dtype:
                    raise HandeyeError(f"{f.right}: wrong bit depth ({right.dtype}, left image is {left.dtype})")
                if depth is None:
                    depth = left.dtype
                elif left.dtype != depth:
                    raise HandeyeError(f"{f.left}: wrong bit depth ({left.dtype}, the session's frames are {depth})")
            except HandeyeError as exc:
                skipped += 1
                line = f"frame t={f.t:g} skipped: {exc}"
                warnings.append(line)
                warn(line)
            else:
                r = tracker.process(left, right)
                row = TrackRow(f.t, r.ok, r.cam2marker, r.residual_m, r.reason)
                rows.append(row)
                read.append(f)
                if r.ok:
                    unit.append((len(rows) - 1, r.covariance_px2, r.n_leds, r.reprojection_rms_px))
            if progress is not None:
                progress(i + 1, total, row)
    # the centres' noise, pooled over the session's fits (4 k - 6 degrees of freedom each)
    dof = sum(4 * k - 6 for _, _, k, _ in unit)
    if dof > 0:
        var = sum(4 * k * rms ** 2 for _, _, k, rms in unit) / dof
        for i, cov, _, _ in unit:
            if cov is not None:
                rows[i] = dataclasses.replace(rows[i], covariance=var * cov)
    mismatch = swapped = ""
    lost = [f for f, r in zip(read, rows) if not r.ok]
    found = [(f, r.residual_m) for f, r in zip(read, rows) if r.ok]
    args = (tracker, session.path, marker_file, jobs, quiet_native, initial, rig_file)
    if len(lost) >= MISMATCH_MIN_FRAMES and len(lost) >= MISMATCH_FRACTION * len(rows):
        swapped = _cameras_swapped(lost, tracker, session.path, jobs, quiet_native)
        if not swapped:
            mismatch = _layout_mismatch(lost, "without the marker", *args)
    if not (mismatch or swapped) and len(found) >= MISMATCH_MIN_FRAMES and \
            float(np.median([res for _, res in found])) > MISMATCH_RESIDUAL_M:
        mismatch = _layout_mismatch([f for f, _ in found], "with the marker", *args)
    return TrackLog(tuple(rows), skipped, tuple(warnings), mismatch, swapped)


def _diagnosed_pairs(frames, tracker, jobs):
    """The decoded pairs of at most ``DIAGNOSE_FRAMES`` of ``frames``, evenly spread."""
    from irhandeye.vision.marker_learning import DIAGNOSE_FRAMES

    if len(frames) > DIAGNOSE_FRAMES:
        frames = [frames[int(k)] for k in np.linspace(0, len(frames) - 1, DIAGNOSE_FRAMES)]
    return read_frame_pairs(frames, jobs=jobs, expected_size=tuple(tracker.rig.image_size))


def _cameras_swapped(frames, tracker, session_path, jobs, quiet_native) -> str:
    """One line where most ``frames`` (without the marker) find it with the two images exchanged, or ""."""
    from irhandeye.vision.pipeline import swapped_views, swapped_views_line

    quiet = native_stderr_silenced() if quiet_native else contextlib.nullcontext()
    with quiet:
        found, examined = swapped_views(_diagnosed_pairs(frames, tracker, jobs), tracker)
    if found < MISMATCH_MIN_FRAMES or found < 0.5 * examined:
        return ""
    return swapped_views_line(found, examined, f"exchange the left and right columns of "
                              f"{Path(session_path) / 'frames.csv'} (recording: exchange --left and --right)")


def _layout_mismatch(frames, which, tracker, session_path, marker_file, jobs, quiet_native, initial,
                     rig_file) -> str:
    """``vision.marker_learning.diagnose_layout`` on at most ``DIAGNOSE_FRAMES`` of ``frames``, evenly spread."""
    from irhandeye.vision.marker_learning import diagnose_layout

    quiet = native_stderr_silenced() if quiet_native else contextlib.nullcontext()
    with quiet:
        pairs = _diagnosed_pairs(frames, tracker, jobs)
        return diagnose_layout(pairs, tracker.rig, tracker.marker, session_path=session_path,
                               marker_file=marker_file, which=which, initial=initial, rig_file=rig_file)


#: :func:`track_session` asks whether the layout fits the images where at least this many frames,
#: and this fraction of the frames read, lost the marker ...
MISMATCH_MIN_FRAMES = 3
MISMATCH_FRACTION = 0.25
#: ... or where the frames with the marker fit it by a median residual above this, metres (rendered
#: sessions: 0.04-0.05 mm with the true layout, 0.5 mm with every LED moved by 0.3 mm).
MISMATCH_RESIDUAL_M = 0.15e-3
