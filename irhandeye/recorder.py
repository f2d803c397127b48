"""Crash-safe writer of a recorded session (``handeye-session/1``).

A :class:`SessionRecorder` writes a session directory in the format of
``session-format.md`` as the frames arrive, so that a recording stopped at any
instant -- Ctrl-C, a crash, ``SIGKILL`` -- is a valid session that replays as
it is and has lost at most the frame that was being written:

1. At start, ``session.yaml``, ``rig.yaml`` and ``marker.yaml`` are written
   (each to a temporary name, then ``os.replace``), and ``frames.csv`` and
   ``robot.csv`` get their header lines.
2. Per frame, both PNG images are encoded and written to temporary names and
   renamed into place first; then the frame's robot rows are appended to
   ``robot.csv``, and only then its row to ``frames.csv``. Each append is one
   ``write`` system call of whole lines on a file opened with ``O_APPEND``,
   so a killed process never leaves half a row; with ``durable=True`` each
   file is also ``fsync``-ed before the next step, so the order holds even
   across a power loss.

A frame row therefore never names an image that is not complete on disk, and
never precedes the robot rows that give its pose. A robot row without its
frame, or an image without its row, is harmless: readers ignore both.

With ``background=True`` (``handeye record`` and ``calibrate --session``) step 2
runs in one writer thread, frame after frame in their order, so the capture
loop does not wait on the disk (an ``fsync`` can take 0.1-0.3 s on a busy
disk). :meth:`SessionRecorder.add_frame` checks the frame and queues it; it
waits only while the frames queued hold more than ``queue_bytes`` (then the
disk is slower than the cameras). A write error is raised by the next
``add_frame`` or by ``close``, which writes every queued frame first. A
killed process loses the frames still queued (at most ``queue_bytes`` of
them; a stop-and-go recording has rarely more than the one in flight).
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import datetime as _dt
import os
import queue
import threading
from pathlib import Path

import numpy as np

from irhandeye.formats.frames_csv import FRAMES_COLUMNS, frames_csv_line
from irhandeye.formats.robot_csv import ROBOT_HEADER_LINE, robot_csv_line
from irhandeye.formats.session_yaml import session_yaml_text

__all__ = ["SessionRecorder", "check_session_path"]


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _write_atomic(path: Path, data: bytes, *, durable: bool) -> None:
    """Write ``data`` to ``path`` through an exclusive temporary file in the same directory."""
    from irhandeye.formats.files import write_bytes_atomic

    try:
        write_bytes_atomic(path, data, "session", fsync=durable)
    except HandeyeError:
        raise
    except OSError as exc:  # a full disk: the file named (an fdopen'd write's error names none)
        raise HandeyeError(f"session: {path}: cannot write: {exc.strerror or exc}") from None


def _write_all(fd: int, data: bytes, path: Path) -> None:
    view = memoryview(data)
    try:
        while view:
            n = os.write(fd, view)
            view = view[n:]
    except OSError as exc:
        raise HandeyeError(f"session: {path}: cannot append: {exc.strerror or exc}") from None


def _check_image(img, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim != 2 or a.dtype not in (np.uint8, np.uint16):
        raise HandeyeError(
            f"{name} image: expected a single-channel uint8 or uint16 array, "
            f"got dtype {a.dtype} and shape {a.shape}"
        )
    return a


def check_session_path(path) -> Path:
    """Check that ``path`` can become a new session directory (absent, or an empty directory).

    ``record`` and ``calibrate --session`` call it before opening the robot and
    the cameras; :class:`SessionRecorder` calls it again when it starts.

    Raises
    ------
    HandeyeError
        An empty name, or a path that exists and is not an empty directory.
    """
    if path is None or not str(path).strip():
        raise HandeyeError("session: expected a directory name, got an empty one")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise HandeyeError(f"{p}: exists and is not a directory")
        if any(p.iterdir()):
            raise HandeyeError(f"{p}: session directory exists and is not empty")
    return p


class SessionRecorder:
    """Write a session directory frame by frame, safe against being killed.

    Parameters
    ----------
    path : str or Path
        Session directory to create. It may exist only if it is empty.
    rig_path, marker_path : str or Path
        ``rig.yaml`` and ``marker.yaml`` to copy into the session (byte for
        byte; validate them before, e.g. with ``vision.rig.load_rig``).
    description : str
        Free text for ``session.yaml``.
    rectified : bool
        Whether the images written are already rectified (``frames_rectified``).
    metadata : dict, optional
        Extra ``session.yaml`` keys (scalars), e.g. ``{"mode": "stopgo"}``.
    durable : bool
        ``fsync`` every file before the next step (survives a power loss, not
        only a killed process). Default True.
    background : bool
        Write the frames in a writer thread (see the module's text). Default False.
        Call :meth:`close` (or use the recorder as a context manager): it ends the thread.
    queue_bytes : int
        In the background: the image bytes queued before ``add_frame`` waits
        (at least two frames are queued). Default 256 MiB.

    Raises
    ------
    ValueError
        ``path`` exists and is not an empty directory.
    OSError
        A file cannot be read or written.
    """

    def __init__(
        self,
        path,
        *,
        rig_path,
        marker_path,
        description: str = "",
        rectified: bool = False,
        metadata: dict | None = None,
        durable: bool = True,
        background: bool = False,
        queue_bytes: int = 256 << 20,
    ) -> None:
        self.path = check_session_path(path)
        self._made_dir = not self.path.exists()
        self.durable = bool(durable)
        rig_bytes = Path(rig_path).read_bytes()
        marker_bytes = Path(marker_path).read_bytes()
        self.frames_dir = self.path / "frames"
        self.path.mkdir(exist_ok=True)
        self.frames_dir.mkdir(exist_ok=True)

        created = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        session_text = session_yaml_text(rectified=rectified, description=description,
                                         metadata={"created": created, **(metadata or {})})
        _write_atomic(self.path / "rig.yaml", rig_bytes, durable=self.durable)
        _write_atomic(self.path / "marker.yaml", marker_bytes, durable=self.durable)
        _write_atomic(self.path / "frames.csv", (",".join(FRAMES_COLUMNS) + "\n").encode(), durable=self.durable)
        _write_atomic(self.path / "robot.csv", ROBOT_HEADER_LINE.encode(), durable=self.durable)
        # session.yaml last: a directory without it is not a session yet.
        _write_atomic(self.path / "session.yaml", session_text.encode(), durable=self.durable)
        if self.durable:
            _fsync_dir(self.path)

        self._frames_fd = os.open(self.path / "frames.csv", os.O_WRONLY | os.O_APPEND)
        self._robot_fd = os.open(self.path / "robot.csv", os.O_WRONLY | os.O_APPEND)
        self._pending_robot: list[str] = []
        self._last_robot_t = -np.inf
        self._last_frame_t = -np.inf
        self.n_frames = 0
        self.n_robot_rows = 0
        self._closed = False
        self.background = bool(background)
        self._queue_bytes = int(queue_bytes)
        self._queued = 0  # frames accepted (written or queued)
        self._jobs: queue.Queue | None = None  # the writer thread's, made at the first frame
        self._writer: threading.Thread | None = None
        self._failed: BaseException | None = None

    # -- robot rows -----------------------------------------------------
    def add_robot(self, t: float, gripper2base) -> None:
        """Queue one ``robot.csv`` row; it is written with the next frame (or at close).

        Parameters
        ----------
        t : float
            Sample time, seconds, in the same clock as the frames; non-decreasing.
        gripper2base : (4, 4) array_like
            Gripper (TCP) pose in the robot base frame, metres.
        """
        from irhandeye.calib.transforms import as_transform, matrix_to_pose_vector

        self._check_open()
        t = float(t)
        if not np.isfinite(t):
            raise HandeyeError(f"robot sample: t must be finite, got {t}")
        if t < self._last_robot_t:
            raise HandeyeError(
                f"robot sample: t must be non-decreasing, got {t!r} after {self._last_robot_t!r}"
            )
        pose = matrix_to_pose_vector(as_transform(gripper2base, "gripper2base"))
        self._pending_robot.append(robot_csv_line(t, pose))
        self._last_robot_t = t

    def _flush_robot(self) -> None:
        """Write the queued robot rows now (one system call), fsync if durable."""
        self._check_open()
        self._write_robot_lines(self._take_robot_lines())

    def _write_robot_lines(self, lines: list[str]) -> None:
        if not lines:
            return
        _write_all(self._robot_fd, "".join(lines).encode(), self.path / "robot.csv")
        if self.durable:
            os.fsync(self._robot_fd)
        self.n_robot_rows += len(lines)

    # -- frames -----------------------------------------------------------
    def add_frame(self, t: float, left, right, *, robot=()) -> int:
        """Write one stereo frame (in the background: queue it): images first, then its robot rows, then its row.

        Parameters
        ----------
        t : float
            Frame time, seconds, strictly increasing, in the robot's clock.
        left, right : (h, w) uint8 or uint16 ndarray
            The two single-channel images as the cameras gave them.
        robot : iterable of (t, (4, 4) gripper2base), optional
            Robot samples to append before the frame row (in stop-and-go, the
            one sample taken while still, usually with the frame's ``t``).

        Returns
        -------
        int
            The index of the frame written or queued (0, 1, ...).
        """
        self._check_open()
        self._raise_failed()
        t = float(t)
        if not np.isfinite(t):
            raise HandeyeError(f"frame: t must be finite, got {t}")
        if t <= self._last_frame_t:
            raise HandeyeError(f"frame: t must increase, got {t!r} after {self._last_frame_t!r}")
        left = _check_image(left, "left")
        right = _check_image(right, "right")
        for t_r, pose in robot:
            self.add_robot(t_r, pose)
        index = self._queued
        self._queued += 1
        self._last_frame_t = t
        if not self.background:
            self._write_frame(index, t, left, right, self._take_robot_lines())
            return index
        if self._jobs is None:
            per_frame = max(left.nbytes + right.nbytes, 1)
            self._jobs = queue.Queue(maxsize=max(2, self._queue_bytes // per_frame))
            self._writer = threading.Thread(target=self._write_queued, name="session-writer")
            self._writer.start()
        # copies: a camera may hand out its buffers again
        self._jobs.put((index, t, left.copy(), right.copy(), self._take_robot_lines()))
        return index

    def _take_robot_lines(self) -> list[str]:
        lines = list(self._pending_robot)
        self._pending_robot.clear()
        return lines

    def _write_queued(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            if self._failed is None:
                try:
                    self._write_frame(*job)
                except BaseException as exc:  # raised in the caller's thread by the next call
                    self._failed = exc

    def _raise_failed(self) -> None:
        if self._failed is not None:
            raise self._failed

    def _write_frame(self, index: int, t: float, left, right, robot_lines) -> None:
        import cv2

        names = []
        for side, img in (("left", left), ("right", right)):
            ok, buf = cv2.imencode(".png", img)
            if not ok:  # pragma: no cover - imencode fails only on bad input
                raise OSError(f"{self.path}: cannot encode the {side} image of frame {index}")
            name = f"{index:06d}_{side}.png"
            _write_atomic(self.frames_dir / name, buf.tobytes(), durable=self.durable)
            names.append(f"frames/{name}")
        if self.durable:
            _fsync_dir(self.frames_dir)
        self._write_robot_lines(robot_lines)
        _write_all(self._frames_fd, frames_csv_line(t, names[0], names[1]).encode(), self.path / "frames.csv")
        if self.durable:
            os.fsync(self._frames_fd)
        self.n_frames += 1

    # -- life cycle -------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise HandeyeError(f"{self.path}: recorder is closed")

    def close(self) -> None:
        """Write the queued frames and robot rows and close the files (idempotent).

        Raises the error of a frame the writer thread could not write (the frames
        before it are on disk)."""
        if self._closed:
            return
        if self._writer is not None:
            self._jobs.put(None)
            self._writer.join()  # interrupted (a second Ctrl-C): the thread goes on, the files stay open
        try:
            if self._failed is None:
                self._flush_robot()
        finally:
            self._closed = True
            os.close(self._frames_fd)
            os.close(self._robot_fd)
        self._raise_failed()

    def discard(self) -> None:
        """Close and remove what the constructor wrote, before any frame (the run could not start).

        The directory itself goes too if the recorder made it. Raises ``HandeyeError`` once a frame
        or a robot row has been recorded: those are never removed.
        """
        if self._queued or self.n_robot_rows or self._pending_robot:
            raise HandeyeError(f"{self.path}: holds recorded data, not discarded")
        self.close()
        for name in ("session.yaml", "rig.yaml", "marker.yaml", "frames.csv", "robot.csv"):
            try:
                os.unlink(self.path / name)
            except FileNotFoundError:
                pass
        for d in [self.frames_dir] + ([self.path] if self._made_dir else []):
            try:
                os.rmdir(d)
            except OSError:  # not empty (someone else's file) or gone: left as it is
                pass

    def __enter__(self) -> "SessionRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
