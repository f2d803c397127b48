"""``sim://path/to/robot.csv[?speed=1&loop=0]``: a session's ``robot.csv`` replayed as a live source.

Rows come out in real time (``speed`` times faster; ``speed=inf``: one row
per read, at once); a sample's ``t`` is the CSV's ``t``. At the end of the
log :meth:`SimSource.read` raises :class:`~robot.base.EndOfStream` (or, with
``loop``, starts again with ``t`` shifted by one period).
"""

from __future__ import annotations

import math
import time

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.robot.base import EndOfStream, MotionDetector, RobotSample, RobotSource
from irhandeye.robot.replay import read_robot_csv

__all__ = ["SimSource"]


class SimSource(RobotSource):
    """Replay ``robot.csv`` as a live source (``sim://``).

    Parameters
    ----------
    path : str or Path
    speed : float
        Replay speed (1: real time; ``math.inf``: every read returns the next row at once).
    loop : bool
        Start again at the end, ``t`` shifted by the log's duration (plus one median step).
    timeout : float, seconds
        Default for :meth:`read`.
    """

    def __init__(self, path, *, speed: float = 1.0, loop: bool = False, timeout: float = 2.0, url: str | None = None):
        if not speed > 0:
            raise HandeyeError(f"{url or path}: speed must be > 0, got {speed!r}")
        self.url = url or f"sim://{path}"
        log = read_robot_csv(path)
        self._t = log.track.t
        self._poses = log.track.gripper2base
        steps = np.diff(self._t)
        self._period = float(self._t[-1] - self._t[0]) + (float(np.median(steps[steps > 0])) if np.any(steps > 0) else 1.0)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.timeout = float(timeout)
        self._next = 0  # index (over all loops) of the next row to return
        self._start: float | None = None
        self._motion = MotionDetector()
        self.rows_skipped = log.rows_skipped

    def _row_time(self, k: int) -> float:
        n = self._t.size
        cycle, i = divmod(k, n)
        return float(self._t[i]) + cycle * self._period

    def read(self, timeout: float | None = None) -> RobotSample:
        timeout = self.timeout if timeout is None else float(timeout)
        n = self._t.size
        if not self.loop and self._next >= n:
            raise EndOfStream(f"{self.url}: end of the robot log (t={self._t[-1]:.3f} s)")
        now = time.monotonic()
        if self._start is None:
            self._start = now
        t0 = float(self._t[0])
        if math.isinf(self.speed):
            k = self._next
        else:
            due = self._start + (self._row_time(self._next) - t0) / self.speed
            if due > now:
                if due - now > timeout:
                    time.sleep(max(timeout, 0.0))
                    raise TimeoutError(f"{self.url}: no robot sample within {timeout:g} s "
                                       f"(next row t={self._row_time(self._next):.3f} s)")
                time.sleep(due - now)
                now = time.monotonic()
            # The newest row that is due now.
            clock = t0 + (now - self._start) * self.speed
            k = self._next
            while (self.loop or k + 1 < n) and self._row_time(k + 1) <= clock:
                k += 1
        self._next = k + 1
        t = self._row_time(k)
        pose = self._poses[k % n].copy()
        return RobotSample(t=t, gripper2base=pose, moving=self._motion.update(t, pose), ok=True,
                           received=time.monotonic())

    def close(self) -> None:
        pass
