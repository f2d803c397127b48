"""Live capture: stereo cameras through ``cv2.VideoCapture``, a robot feed, and the frame loop.

``handeye record`` and ``handeye calibrate`` share this loop. It yields one
:class:`CapturedFrame` per stereo frame with the frame time in the robot's
clock, the gripper pose at that time and the robot rows to log before it.

Cameras
    A source is a device index (``0``), an image-sequence pattern
    (``frames/%06d_left.png``, read with ``cv2.CAP_IMAGES``; OpenCV 5.1 reads
    8-bit and 16-bit single-channel PNG sequences unchanged, checked by
    ``tests/handeye/test_record.py``), or anything else ``cv2.VideoCapture``
    opens (a video file, a GStreamer pipeline). Colour frames are converted to
    grey. Both cameras are ``grab()``-ed before either is ``retrieve()``-d, which
    keeps the two exposures as close as the drivers allow; hardware-triggered
    cameras are better still.

Modes
    ``stopgo``: a frame is taken once the robot has been still (every pose
    within ``still_tol_mm`` / ``still_tol_deg`` of the newest, and the robot
    not reporting motion) for ``still_time`` seconds; its time and pose are
    those of the newest robot sample, logged as one robot row with the frame's
    ``t``. The next frame waits until the robot has moved away by more than
    twice the tolerance and come to rest again.

    ``continuous``: frames are taken as fast as the cameras give them (at most
    ``rate`` per second); the robot is logged at its own rate and a frame's
    time is the robot clock at the moment the frame was received, interpolated
    between the receipt times of the robot samples before and after it, minus
    ``camera_latency``.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import bisect
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CapturedFrame",
    "LoopConfig",
    "RobotFeed",
    "StereoCameras",
    "StopFlag",
    "capture_frames",
    "open_camera",
]


# ---------------------------------------------------------------------------
# cameras
# ---------------------------------------------------------------------------
def open_camera(src: str, name: str = "camera"):
    """Open one camera source as ``cv2.VideoCapture``.

    Parameters
    ----------
    src : str
        Device index (``"0"``), image-sequence pattern with a ``%d``-style
        field, or any source string ``cv2.VideoCapture`` accepts.
    name : str
        Used in the error message (``"left camera"``).

    Raises
    ------
    OSError
        The source cannot be opened.
    """
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    src = str(src)
    if src.isdigit():
        cap = cv2.VideoCapture(int(src))
    elif "%" in src:
        cap = cv2.VideoCapture(src, cv2.CAP_IMAGES)
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    else:
        cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise OSError(f"{name} {src!r}: cannot open (expected a device index, an image "
                      "pattern such as frames/%06d_left.png, or a video source)")
    return cap


def _to_grey(img, name: str) -> np.ndarray:
    import cv2

    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2 or a.dtype not in (np.uint8, np.uint16):
        raise OSError(f"{name}: frame is not a single-channel 8- or 16-bit image "
                      f"(dtype {a.dtype}, shape {a.shape})")
    return np.ascontiguousarray(a)


class StereoCameras:
    """Two ``cv2.VideoCapture`` sources read as one stereo pair.

    Parameters
    ----------
    left, right : str
        Camera sources (see :func:`open_camera`).
    discard : int
        Frames to grab and drop before each stop-and-go capture, so that a
        device's buffer does not hand out a frame taken while moving. Use 0
        for image sequences (every image is a frame to keep).
    """

    def __init__(self, left: str, right: str, *, discard: int = 0) -> None:
        self.left_src, self.right_src = str(left), str(right)
        self.discard = int(discard)
        self._left = open_camera(left, "left camera")
        try:
            self._right = open_camera(right, "right camera")
        except OSError:
            self._left.release()
            raise
        self.frames_read = 0

    def read(self, *, flush: bool = False):
        """Return ``(left, right, received)`` or None when a source has no more frames.

        ``received`` is ``time.monotonic()`` right after both grabs.
        """
        if flush:
            for _ in range(self.discard):
                self._left.grab()
                self._right.grab()
        ok_l = self._left.grab()
        ok_r = self._right.grab()
        received = time.monotonic()
        if not (ok_l and ok_r):
            return None
        ok_l, left = self._left.retrieve()
        ok_r, right = self._right.retrieve()
        if not (ok_l and ok_r) or left is None or right is None:
            return None
        self.frames_read += 1
        return _to_grey(left, "left camera"), _to_grey(right, "right camera"), received

    def close(self) -> None:
        self._left.release()
        self._right.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------
# robot feed
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Stamped:
    received: float  # time.monotonic() when the sample was first seen
    t: float  # robot clock
    gripper2base: np.ndarray
    moving: bool | None
    ok: bool


class RobotFeed:
    """Poll a ``robot.sources.RobotSource`` in a thread and keep its distinct samples.

    A sample is new when its ``t`` or its pose differs from the previous one.
    An error of the source (e.g. ``TimeoutError``) stops the feed and is
    raised again by :meth:`check`.
    """

    def __init__(self, source, *, timeout: float = 2.0, poll: float = 0.002, keep: int = 20_000):
        self._source = source
        self._timeout = float(timeout)
        self._poll = float(poll)
        self._samples: deque[_Stamped] = deque(maxlen=keep)
        self._cond = threading.Condition()
        self._stop = False
        self.error: BaseException | None = None
        self.samples_seen = 0
        self.samples_not_ok = 0
        self.last_read = -np.inf  #: time.monotonic() of the last successful read (new or not)
        self._thread = threading.Thread(target=self._run, name="robot-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = None
        try:
            while not self._stop:
                s = self._source.read(timeout=self._timeout)
                self.last_read = time.monotonic()
                pose = np.asarray(s.gripper2base, dtype=float)
                if last is not None and s.t == last.t and np.array_equal(pose, last.gripper2base):
                    time.sleep(self._poll)
                    continue
                if last is not None and s.t < last.t:
                    time.sleep(self._poll)
                    continue
                received = getattr(s, "received", None)
                st = _Stamped(time.monotonic() if received is None else float(received),
                              float(s.t), pose, s.moving, bool(s.ok))
                with self._cond:
                    self._samples.append(st)
                    self.samples_seen += 1
                    self.samples_not_ok += not st.ok
                    self._cond.notify_all()
                last = st
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            with self._cond:
                self.error = exc
                self._cond.notify_all()

    def check(self) -> None:
        """Raise the error that stopped the feed, if any."""
        if self.error is not None:
            raise self.error

    def ended(self) -> bool:
        """True when a replayed log has no more samples (a normal end, not an error)."""
        from robot.sources import EndOfStream

        return isinstance(self.error, EndOfStream)

    def snapshot(self) -> list[_Stamped]:
        with self._cond:
            return list(self._samples)

    def wait(self, predicate, timeout: float) -> bool:
        """Wait until ``predicate(samples)`` holds or ``timeout`` passes (or the feed fails)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.error is not None:
                    return False
                if self._samples and predicate(self._samples):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=self._timeout + 1.0)
        try:
            self._source.close()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass


# ---------------------------------------------------------------------------
# the frame loop
# ---------------------------------------------------------------------------
class StopFlag:
    """A flag set by a signal handler (Ctrl-C) or a callback; the loop checks it."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = ""

    def set(self, reason: str = "stopped") -> None:
        if not self._event.is_set():
            self.reason = reason
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


@dataclass(frozen=True)
class LoopConfig:
    """Capture settings (defaults suit a UR arm at 125 Hz and 30 fps cameras)."""

    mode: str = "stopgo"
    still_time: float = 0.5  #: seconds the robot must be still before a stop-and-go frame
    still_tol_mm: float = 0.2  #: translation within which the robot counts as still
    still_tol_deg: float = 0.05  #: rotation within which the robot counts as still
    rate: float = 30.0  #: continuous mode: at most this many frames per second
    camera_latency: float = 0.0  #: seconds between exposure and receipt of a frame
    max_frames: int | None = None
    robot_wait: float = 5.0  #: seconds to wait for the first robot sample

    def __post_init__(self):
        if self.mode not in ("stopgo", "continuous"):
            raise HandeyeError(f"--mode: expected stopgo or continuous, got {self.mode!r}")
        for name in ("still_time", "still_tol_mm", "still_tol_deg", "rate"):
            if not getattr(self, name) > 0:
                raise HandeyeError(f"--{name.replace('_', '-')}: expected a positive number, "
                                 f"got {getattr(self, name)!r}")
        if self.max_frames is not None and self.max_frames < 1:
            raise HandeyeError(f"--max-frames: expected a positive integer, got {self.max_frames}")


@dataclass(frozen=True)
class CapturedFrame:
    """One stereo frame with its robot context.

    Attributes
    ----------
    index : int
        0, 1, ... in capture order.
    t : float
        Frame time, seconds, robot clock.
    left, right : (h, w) uint8 or uint16 ndarray
    gripper2base : (4, 4) ndarray
        Gripper pose at ``t`` (the still pose, or interpolated).
    robot_rows : tuple of (t, (4, 4) ndarray)
        Robot samples to log before this frame (all new ones since the last frame).
    """

    index: int
    t: float
    left: np.ndarray
    right: np.ndarray
    gripper2base: np.ndarray
    robot_rows: tuple = field(default=())


def _pose_delta(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between two poses."""
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3])) * 1000.0
    c = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return dt, float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _still_for(samples, cfg: LoopConfig, now: float) -> float:
    """How long (seconds) the robot has been still up to its newest sample.

    The streak is measured both in the robot clock and by receipt times up to
    ``now``, the last time the source answered (so a starved thread never
    counts as stillness); the larger is used (a replayed log may not advance
    its clock while holding a pose).
    """
    newest = samples[-1]
    if not newest.ok or newest.moving:
        return 0.0
    first = newest
    for s in reversed(samples):
        if not s.ok or s.moving:
            break
        dt, dr = _pose_delta(s.gripper2base, newest.gripper2base)
        if dt > cfg.still_tol_mm or dr > cfg.still_tol_deg:
            break
        first = s
        if newest.t - first.t >= cfg.still_time:  # long enough: no need to look further back
            break
    return max(newest.t - first.t, now - first.received)


def capture_frames(feed: RobotFeed, cameras: StereoCameras, cfg: LoopConfig, stop: StopFlag,
                   *, progress=None):
    """Yield :class:`CapturedFrame` until ``stop``, ``max_frames`` or the cameras end.

    The end of a replayed robot log (``sim://``) is a normal end (``stop`` is
    set to "robot log ended"); any other error of the robot feed is raised (an
    ``OSError`` such as ``TimeoutError`` for a silent robot). ``progress(str)``
    gets status lines.
    """
    say = progress or (lambda line: None)
    if cfg.mode == "stopgo":
        frames = _stopgo(feed, cameras, cfg, stop, say)
    else:
        frames = _continuous(feed, cameras, cfg, stop, say)
    try:
        yield from frames
    except Exception:
        if feed.ended():
            say("robot log ended")
            stop.set("robot log ended")
            return
        raise


def _first_sample(feed, cfg, stop) -> bool:
    if not feed.wait(lambda s: True, cfg.robot_wait):
        feed.check()
        if stop:
            return False
        raise TimeoutError(f"robot: no sample within {cfg.robot_wait} s")
    return True


def _stopgo(feed, cameras, cfg, stop, say):
    if not _first_sample(feed, cfg, stop):
        return
    index = 0
    last_t = -np.inf
    last_pose = None
    last_logged = -np.inf
    while not stop and (cfg.max_frames is None or index < cfg.max_frames):
        feed.check()
        samples = feed.snapshot()
        newest = samples[-1]
        if last_pose is not None:
            dt, dr = _pose_delta(newest.gripper2base, last_pose)
            if dt <= 2 * cfg.still_tol_mm and dr <= 2 * cfg.still_tol_deg:
                feed.wait(lambda s, n=newest: s[-1] is not n, 0.05)
                continue  # still at the station already captured
            last_pose = None
        still = _still_for(samples, cfg, feed.last_read)
        if still < cfg.still_time:
            if time.monotonic() - last_logged > 2.0:
                say(f"waiting for the robot to stop (still {still:.2f} of {cfg.still_time} s)")
                last_logged = time.monotonic()
            feed.wait(lambda s, n=newest: s[-1] is not n, 0.02)
            continue
        got = cameras.read(flush=True)
        if got is None:
            say(f"cameras: no more frames after {cameras.frames_read}")
            return
        left, right, _ = got
        after = feed.snapshot()[-1]
        dt, dr = _pose_delta(after.gripper2base, newest.gripper2base)
        if dt > cfg.still_tol_mm or dr > cfg.still_tol_deg or not after.ok or after.moving:
            say("robot moved during the capture: frame dropped")
            continue
        t = newest.t
        if t <= last_t:
            t = float(np.nextafter(last_t, np.inf))
        yield CapturedFrame(index, t, left, right, newest.gripper2base.copy(),
                            ((t, newest.gripper2base.copy()),))
        index += 1
        last_t = t
        last_pose = newest.gripper2base


def _continuous(feed, cameras, cfg, stop, say):
    from robot.track import PoseTrack

    if not _first_sample(feed, cfg, stop):
        return
    index = 0
    last_t = -np.inf
    logged_t = -np.inf
    period = 1.0 / cfg.rate
    next_time = time.monotonic()
    while not stop and (cfg.max_frames is None or index < cfg.max_frames):
        feed.check()
        delay = next_time - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        next_time = max(next_time + period, time.monotonic())
        got = cameras.read()
        if got is None:
            say(f"cameras: no more frames after {cameras.frames_read}")
            return
        left, right, received = got
        received -= cfg.camera_latency
        # wait for a robot sample received after the frame, to bracket it
        if not feed.wait(lambda s, r=received: s[-1].received > r, 1.0):
            feed.check()
            say("robot: no sample after the frame: frame dropped")
            continue
        samples = feed.snapshot()
        rec = [s.received for s in samples]
        k = bisect.bisect_right(rec, received)
        if k == 0:
            say("frame older than the robot feed: dropped")
            continue
        s0, s1 = samples[k - 1], samples[k]
        w = (received - s0.received) / max(s1.received - s0.received, 1e-12)
        t = s0.t + w * (s1.t - s0.t)
        rows = [s for s in samples if s.t > logged_t and s.ok]
        if t <= last_t or not (s0.ok and s1.ok):
            continue
        usable = [s for s in samples if s.ok and s0.t - 1.0 <= s.t <= s1.t + 1.0]
        try:
            track = PoseTrack(np.array([s.t for s in usable]),
                              np.array([s.gripper2base for s in usable]))
            pose = track.pose_at(t)
        except ValueError:
            say("robot: no pose at the frame time: frame dropped")
            continue
        yield CapturedFrame(index, t, left, right, pose,
                            tuple((s.t, s.gripper2base.copy()) for s in rows))
        if rows:
            logged_t = rows[-1].t
        index += 1
        last_t = t


# ---------------------------------------------------------------------------
# dry runs: a trajectory that stops at each station of a stop-and-go log
# ---------------------------------------------------------------------------
def hold_trajectory(robot_csv, *, rate: float = 125.0, first_hold: float = 1.0, hold: float = 0.5,
                    move: float = 0.06, t0: float = 100.0):
    """A robot path that stands still at each station of a stop-and-go ``robot.csv``.

    Station k's pose is held exactly (the pose vector unchanged) for ``hold``
    seconds (``first_hold`` for the first), then the arm moves to station k + 1
    in ``move`` seconds (linear translation, slerp rotation). Served by
    ``handeye robot-sim`` or replayed with ``sim://``, it drives ``handeye
    record --mode stopgo`` over the session's image sequence, one frame per
    station, in order.

    Returns
    -------
    t : (n,) float, seconds, ``t0 + k / rate``
    pose_vectors : (n, 6) float, UR pose vectors (metres, rotation vector in radians)
    """
    from scipy.spatial.transform import Rotation, Slerp

    vec = np.loadtxt(robot_csv, delimiter=",", skiprows=1, ndmin=2)[:, 1:7]
    if len(vec) < 1:
        raise HandeyeError(f"{robot_csv}: no robot rows")
    rows = []
    for k, v in enumerate(vec):
        rows += [v] * max(1, int(round((first_hold if k == 0 else hold) * rate)))
        if k + 1 < len(vec):
            n_move = int(round(move * rate))
            w = np.arange(1, n_move + 1) / (n_move + 1)
            rv = Slerp([0.0, 1.0], Rotation.from_rotvec(np.stack([v[3:], vec[k + 1][3:]])))(w).as_rotvec()
            for j in range(n_move):
                rows.append(np.concatenate([(1 - w[j]) * v[:3] + w[j] * vec[k + 1][:3], rv[j]]))
    rows = np.array(rows)
    return t0 + np.arange(len(rows)) / float(rate), rows


def write_hold_trajectory(robot_csv, out_csv, **kwargs) -> None:
    """Write :func:`hold_trajectory` of ``robot_csv`` as a ``robot.csv`` file ``out_csv``."""
    t, vec = hold_trajectory(robot_csv, **kwargs)
    np.savetxt(out_csv, np.column_stack([t, vec]), delimiter=",", header="t,x,y,z,rx,ry,rz",
               comments="", fmt="%.17g")
