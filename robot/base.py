"""What every live robot source hands out, and the interface they share.

- :class:`RobotSample`: one timestamped ``gripper2base`` pose (with ``moving``
  and ``ok`` flags).
- :class:`RobotSource`: ``read(timeout=None) -> RobotSample`` (the newest
  sample not yet returned; it waits for one and raises :class:`TimeoutError`
  with one clear line when none arrives in time), ``close()``, and a context
  manager.
- :class:`EndOfStream`: a replayed log has no more samples.
- :class:`MotionDetector`: whether the TCP moves, from the recent samples.

The sources themselves live one per module (:mod:`robot.ur`,
:mod:`robot.serial_source`, :mod:`robot.sim_source`) and import only this
one from ``robot``; :func:`robot.sources.open_source` opens them by URL.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from irhandeye.calib.transforms import relative_angle_unchecked

__all__ = ["MAX_DRAIN", "EndOfStream", "MotionDetector", "RobotSample", "RobotSource"]

#: Seconds a source's ``read`` spends at most taking in the samples queued since the last read, once
#: it holds one: a host too busy to keep up with its controller (samples arrive faster than it reads
#: them) still hands out the newest it took, instead of reading on without end.
MAX_DRAIN = 0.05


class EndOfStream(TimeoutError):
    """A replayed log has no more samples (no sample will ever arrive)."""


@dataclass(frozen=True)
class RobotSample:
    """One robot sample.

    Attributes
    ----------
    t : float, seconds
        Time of the sample in the source's clock (see the URL forms above).
    gripper2base : (4, 4) float
        TCP pose in the robot base frame, metres.
    moving : bool or None
        Whether the TCP moved over the last ~0.1 s (None: not known yet).
    ok : bool
        False when the sample must not be used (e.g. the arm is
        protective-stopped); ``reason`` says why.
    reason : str
        Empty when ``ok``.
    received : float or None
        ``time.monotonic()`` when the host received the sample.
    """

    t: float
    gripper2base: np.ndarray = field(repr=False)
    moving: bool | None = None
    ok: bool = True
    reason: str = ""
    received: float | None = None


class MotionDetector:
    """Says whether the TCP is moving, from the samples of the last ``window`` seconds.

    Moving means a linear speed above ``speed`` (m/s) or an angular speed
    above ``angular_speed`` (rad/s) between the newest sample and the oldest
    or the newest of the samples at least half a ``window`` older (the newest
    sample before the window counts too, if it is at most ``max_age`` old:
    samples may come late on a busy host). Defaults: 2 mm/s and 0.2 deg/s
    over 0.1 s, above the pose noise of a standing UR arm (about 0.01 mm).
    None: no sample old enough.
    """

    def __init__(self, window: float = 0.1, speed: float = 0.002, angular_speed: float = math.radians(0.2),
                 max_age: float = 1.0):
        self.window = float(window)
        self.speed = float(speed)
        self.angular_speed = float(angular_speed)
        self.max_age = float(max_age)
        # (t, position, rotation rows): plain lists, so that one update costs tens of microseconds (a
        # source runs it on each sample it hands out, up to 500 a second; for an arm at rest, against
        # each sample of the window with SciPy's Rotation, it took 2 ms at 125 Hz and 9 ms at 500 Hz,
        # and a host that fell behind its controller stayed behind: benchmarks/bench_motion.py)
        self._hist: deque[tuple[float, list, list]] = deque()

    def update(self, t: float, gripper2base: np.ndarray) -> bool | None:
        h = self._hist
        if h and t < h[-1][0]:
            h.clear()  # time went back: start again
        a = np.asarray(gripper2base, dtype=float)
        p, r = a[:3, 3].tolist(), a[:3, :3].tolist()
        h.append((t, p, r))
        # Keep the window and the newest sample before it.
        while len(h) >= 2 and t - h[1][0] >= self.window:
            h.popleft()
        lo, hi = 0.5 * self.window, max(self.max_age, self.window)
        olds = [s for s in h if lo <= t - s[0] <= hi]
        if not olds:
            return None
        for t0, p0, r0 in (olds[0], olds[-1]) if len(olds) > 1 else olds:  # the oldest and the newest
            dt = t - t0
            if math.dist(p, p0) / dt > self.speed or relative_angle_unchecked(r0, r) / dt > self.angular_speed:
                return True
        return False


class RobotSource:
    """Base of the sources: context manager around ``read`` and ``close``."""

    url: str = ""

    def read(self, timeout: float | None = None) -> RobotSample:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
