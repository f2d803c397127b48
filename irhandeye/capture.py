"""The live capture loop shared by ``handeye record`` and ``handeye calibrate``.

It reads a :class:`handeye.robot_feed.RobotFeed` and a
:class:`handeye.cameras.StereoCameras` and yields one :class:`CapturedFrame`
per stereo frame with the frame time in the robot's clock, the gripper pose at
that time and the robot rows to log before it.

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

import bisect
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import relative_angle_unchecked
from irhandeye.cameras import DamagedFrame
from irhandeye.robot.track import PoseTrack

__all__ = ["CapturedFrame", "LoopConfig", "StopFlag", "capture_frames"]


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


#: Continuous mode, live cameras: a consumer holding a frame longer than this many frame periods
#: (``1 / --rate``) is said: the camera frames of that time are lost (the grabber thread's; without
#: it a driver's kept frames would arrive late, each stamped on arrival).
HELD_UP_PERIODS = 3.0

#: Ranges of the capture settings, (low, high, unit, what the bound stands for). Beyond them a value
#: is a typo or a unit slip, not a setting: a robot that must stand still for an hour before each
#: frame, a 0.1-second exposure-to-receipt latency written as 100, a camera above 1000 frames/s.
LOOP_LIMITS = {
    "still_time": (0.0, 60.0, "s", "seconds the robot must stand still"),
    "still_tol_mm": (0.0, 100.0, "mm", "millimetres"),
    "still_tol_deg": (0.0, 90.0, "deg", "degrees"),
    "rate": (0.0, 1000.0, "Hz", "frames per second"),
    "camera_latency": (0.0, 10.0, "s", "seconds from exposure to receipt"),
}


@dataclass(frozen=True)
class LoopConfig:
    """Capture settings (defaults suit a UR arm at 125 Hz and 30 fps cameras; ranges in :data:`LOOP_LIMITS`)."""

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
        for name, (low, high, unit, what) in LOOP_LIMITS.items():
            value = getattr(self, name)
            low_ok = value >= low if name == "camera_latency" else value > low
            if not (low_ok and value <= high):  # also refuses nan and inf
                interval = f"[{low:g}, {high:g}]" if name == "camera_latency" else f"({low:g}, {high:g}]"
                raise HandeyeError(f"--{name.replace('_', '-')}: expected {what} in {interval} {unit}, "
                                   f"got {value!r}")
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
    """Translation (mm) and rotation (deg) between two poses (the loop runs it at every new sample:
    the pure-Python angle of calib.transforms, accurate near 0 where arccos is not)."""
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3])) * 1000.0
    return dt, math.degrees(relative_angle_unchecked(a[:3, :3].tolist(), b[:3, :3].tolist()))


def _still_for(samples, cfg: LoopConfig, now: float) -> float:
    """How long (seconds) the robot has been still up to its newest sample.

    The streak is measured both in the robot clock and by receipt times up to
    ``now``, the last time the source answered (so a starved thread never
    counts as stillness); the larger is used (a replayed log may not advance
    its clock while holding a pose). The streak runs back from the newest
    sample while the samples are ok, not moving and within ``still_tol_mm`` /
    ``still_tol_deg`` of it, and no further back than the first sample
    ``still_time`` older than it (enough to decide). The loop asks at every new
    sample: the samples of that span are compared at once (a 500 Hz controller
    sends 250 in 0.5 s, one every 2 ms; one by one they took 10 ms).
    """
    newest = samples[-1]
    if not newest.ok or newest.moving:
        return 0.0
    start = max(bisect.bisect_right(samples, newest.t - cfg.still_time, key=lambda s: s.t) - 1, 0)
    tail = samples[start:]
    T = np.stack([s.gripper2base for s in tail])
    dt = 1000.0 * np.linalg.norm(T[:, :3, 3] - newest.gripper2base[:3, 3], axis=1)
    M = np.swapaxes(T[:, :3, :3], 1, 2) @ newest.gripper2base[:3, :3]  # R_s^T R_newest
    v = np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1)
    dr = np.degrees(np.arctan2(0.5 * np.linalg.norm(v, axis=1), 0.5 * (np.trace(M, axis1=1, axis2=2) - 1.0)))
    bad = (dt > cfg.still_tol_mm) | (dr > cfg.still_tol_deg)
    bad |= np.array([not s.ok or bool(s.moving) for s in tail])
    j = np.flatnonzero(bad)
    first = tail[int(j[-1]) + 1 if j.size else 0]
    return max(newest.t - first.t, now - first.received)


def capture_frames(feed, cameras, cfg: LoopConfig, stop: StopFlag,
                   *, progress=None):
    """Yield :class:`CapturedFrame` until ``stop``, ``max_frames`` or the cameras end.

    ``feed`` is a :class:`handeye.robot_feed.RobotFeed` (started here), ``cameras`` a
    :class:`handeye.cameras.StereoCameras`. When the cameras end, ``stop`` is
    set to "cameras ended: " and which camera ended where. A damaged frame
    (:class:`handeye.cameras.DamagedFrame`) is reported through ``progress``
    and skipped (in stop-and-go it is that station's frame); the cameras count it.

    The end of a replayed robot log (``sim://``) is a normal end (``stop`` is
    set to "robot log ended"); any other error of the robot feed is raised (an
    ``OSError`` such as ``TimeoutError`` for a silent robot). ``progress(str)``
    gets status lines.
    """
    say = progress or (lambda line: None)
    feed.start()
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


def _cameras_ended(cameras, stop: StopFlag, say) -> None:
    why = getattr(cameras, "end_reason", "") or f"no more frames after {cameras.frames_read}"
    say(f"cameras ended: {why}")
    stop.set(f"cameras ended: {why}")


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
        try:
            got = cameras.read(flush=True)
        except DamagedFrame as exc:
            # this station's frame is lost; the next image goes with the next station
            say(str(exc))
            last_pose = newest.gripper2base
            continue
        if got is None:
            _cameras_ended(cameras, stop, say)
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
    if not _first_sample(feed, cfg, stop):
        return
    index = 0
    last_t = -np.inf
    logged_t = -np.inf
    period = 1.0 / cfg.rate
    next_time = time.monotonic()
    held_up, held_up_said = 0, -np.inf
    while not stop and (cfg.max_frames is None or index < cfg.max_frames):
        feed.check()
        delay = next_time - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        next_time = max(next_time + period, time.monotonic())
        try:
            got = cameras.read()
        except DamagedFrame as exc:
            say(str(exc))
            continue
        if got is None:
            _cameras_ended(cameras, stop, say)
            return
        left, right, received = got
        received -= cfg.camera_latency
        # wait for a robot sample received after the frame, to bracket it
        if not feed.wait(lambda s, r=received: s[-1].received > r, 1.0):
            feed.check()
            say("robot: no sample after the frame: frame dropped")
            continue
        # the feed keeps up to 20,000 samples, in the order of both clocks: each frame looks up
        # its own span (a pass over all of them, three times a frame, took ~5 ms at 30 frames/s)
        samples = feed.snapshot()
        k = bisect.bisect_right(samples, received, key=lambda s: s.received)
        if k == 0:
            say("frame older than the robot feed: dropped")
            continue
        s0, s1 = samples[k - 1], samples[k]
        w = (received - s0.received) / max(s1.received - s0.received, 1e-12)
        t = s0.t + w * (s1.t - s0.t)
        rows = [s for s in samples[bisect.bisect_right(samples, logged_t, key=lambda s: s.t):] if s.ok]
        if t <= last_t or not (s0.ok and s1.ok):
            continue
        near = samples[bisect.bisect_left(samples, s0.t - 1.0, key=lambda s: s.t):
                       bisect.bisect_right(samples, s1.t + 1.0, key=lambda s: s.t)]
        usable = [s for s in near if s.ok]
        try:
            track = PoseTrack(np.array([s.t for s in usable]),
                              np.array([s.gripper2base for s in usable]))
            pose = track.pose_at(t)
        except ValueError:
            say("robot: no pose at the frame time: frame dropped")
            continue
        handed = time.monotonic()
        yield CapturedFrame(index, t, left, right, pose,
                            tuple((s.t, s.gripper2base.copy()) for s in rows))
        held = time.monotonic() - handed  # the consumer's time: writing the frame (and tracking it, live)
        if held > HELD_UP_PERIODS * period and getattr(cameras, "live", False):
            held_up += 1
            if time.monotonic() - held_up_said > 10.0:
                lost = ("the camera frames of that time are not used" if getattr(cameras, "grabbing", False)
                        else "the frames a device kept meanwhile arrive stamped late")
                say(f"the loop was held up {held:.2f} s after frame {index + 1} ({held_up} time"
                    f"{'s' if held_up > 1 else ''} so far; a slow write or frame processing): {lost}; "
                    "use --no-fsync, a faster disk or a lower --rate")
                held_up_said = time.monotonic()
        if rows:
            logged_t = rows[-1].t
        index += 1
        last_t = t
