"""Live sources of ``gripper2base`` samples, opened by URL.

URL forms
    ``ur://HOST[:30004][?frequency=125&reconnect=1]``
        A Universal Robots controller over RTDE (``ur_rtde``), see :mod:`robot.ur`.
        ``t`` is the controller's ``timestamp`` (seconds since it booted).
    ``serial:///dev/ttyUSB0?baud=115200&units=mm&angles=deg&rotation=rotvec&poll=P?``
        A controller that prints its TCP pose as text on a serial line, see
        :mod:`robot.serial_source` (line protocol and every option there).
        ``t`` is the pose's own time stamp if the line has one, else the
        host's ``time.monotonic()`` when the line arrived.
    ``sim://path/to/robot.csv[?speed=1&loop=0]``
        Replays a session's ``robot.csv`` in real time (``speed`` times
        faster; ``speed=inf``: one row per read, at once). ``t`` is the CSV's ``t``.

Every source has ``read(timeout=None) -> RobotSample`` (the newest sample not
yet returned; it waits for one and raises :class:`TimeoutError` with one clear
line when none arrives in time), ``close()``, and is a context manager.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

import numpy as np

__all__ = [
    "EndOfStream",
    "MotionDetector",
    "RobotSample",
    "RobotSource",
    "SimSource",
    "open_source",
]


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
    above ``angular_speed`` (rad/s) between the newest sample and any sample
    at least half a ``window`` older (the newest sample before the window
    counts too, if it is at most ``max_age`` old: samples may come late on a
    busy host). Defaults: 2 mm/s and 0.2 deg/s over 0.1 s, above the pose
    noise of a standing UR arm (about 0.01 mm). None: no sample old enough.
    """

    def __init__(self, window: float = 0.1, speed: float = 0.002, angular_speed: float = math.radians(0.2),
                 max_age: float = 1.0):
        self.window = float(window)
        self.speed = float(speed)
        self.angular_speed = float(angular_speed)
        self.max_age = float(max_age)
        self._hist: deque[tuple[float, np.ndarray]] = deque()

    def update(self, t: float, gripper2base: np.ndarray) -> bool | None:
        from calib.transforms import rotation_angle

        h = self._hist
        if h and t < h[-1][0]:
            h.clear()  # time went back: start again
        h.append((t, gripper2base))
        # Keep the window and the newest sample before it.
        while len(h) >= 2 and t - h[1][0] >= self.window:
            h.popleft()
        olds = [(t0, p0) for t0, p0 in h if 0.5 * self.window <= t - t0 <= max(self.max_age, self.window)]
        if not olds:
            return None
        for t0, p0 in olds:
            dt = t - t0
            lin = float(np.linalg.norm(gripper2base[:3, 3] - p0[:3, 3])) / dt
            ang = float(rotation_angle(p0[:3, :3].T @ gripper2base[:3, :3])) / dt
            if lin > self.speed or ang > self.angular_speed:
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
        from robot.replay import read_robot_csv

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


# ---------------------------------------------------------------------------
# URLs
# ---------------------------------------------------------------------------
def _query(url: str, query: str, allowed: tuple[str, ...]) -> dict[str, str]:
    params = dict(parse_qsl(query, keep_blank_values=True))
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise HandeyeError(f"{url}: unknown option {unknown[0]!r} (expected {', '.join(allowed)})")
    return params


def _flag(url: str, name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise HandeyeError(f"{url}: {name} must be 0 or 1, got {value!r}")


def _number(url: str, name: str, value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise HandeyeError(f"{url}: {name} must be a number, got {value!r}") from None
    if math.isnan(x):
        raise HandeyeError(f"{url}: {name} must be a number, got {value!r}")
    return x


def open_source(url: str, *, timeout: float = 2.0) -> RobotSource:
    """Open a robot source from a URL (see the module docstring for the forms).

    Parameters
    ----------
    url : str
    timeout : float, seconds
        Longest wait to connect and the default wait of ``read``.

    Raises
    ------
    ValueError
        A malformed URL or option, naming it.
    OSError
        The robot cannot be reached or does not answer within ``timeout``
        (``TimeoutError``, ``ConnectionError``), the serial port cannot be opened.
    """
    if not isinstance(url, str) or "://" not in url:
        raise HandeyeError(f"robot URL {url!r}: expected ur://HOST, serial:///dev/PORT?... or sim://robot.csv")
    timeout = float(timeout)
    if not timeout > 0:
        raise HandeyeError(f"{url}: timeout must be > 0 s, got {timeout!r}")
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "ur":
        from robot.ur import RTDE_PORT, URSource

        q = _query(url, parts.query, ("frequency", "reconnect"))
        try:
            host, port = parts.hostname, parts.port
        except ValueError:
            raise HandeyeError(f"{url}: bad port (expected ur://HOST or ur://HOST:{RTDE_PORT})") from None
        if not host:
            raise HandeyeError(f"{url}: missing host (expected ur://HOST, e.g. ur://192.168.1.10)")
        if port is not None and port != RTDE_PORT:
            raise HandeyeError(f"{url}: ur_rtde always connects to port {RTDE_PORT}, got port {port}")
        freq = _number(url, "frequency", q.get("frequency", "125"))
        if not 0 < freq <= 500:
            raise HandeyeError(f"{url}: frequency must be in (0, 500] Hz, got {freq:g}")
        reconnect = _flag(url, "reconnect", q.get("reconnect", "1"))
        return URSource(host, frequency=freq, timeout=timeout, reconnect=reconnect, url=url)
    if scheme == "serial":
        from robot.serial_source import SerialSource

        port = unquote(parts.netloc + parts.path)
        if not port:
            raise HandeyeError(f"{url}: missing port (expected serial:///dev/ttyUSB0?... or serial://COM3?...)")
        q = dict(parse_qsl(parts.query, keep_blank_values=True))
        return SerialSource.from_options(port, q, timeout=timeout, url=url)
    if scheme == "sim":
        path = unquote(parts.netloc + parts.path)
        if not path:
            raise HandeyeError(f"{url}: missing path (expected sim://path/to/robot.csv)")
        q = _query(url, parts.query, ("speed", "loop"))
        speed = _number(url, "speed", q.get("speed", "1"))
        loop = _flag(url, "loop", q.get("loop", "0"))
        if not Path(path).is_file():
            raise HandeyeError(f"{url}: robot CSV {path} not found")
        return SimSource(path, speed=speed, loop=loop, timeout=timeout, url=url)
    raise HandeyeError(f"robot URL {url!r}: unknown scheme {parts.scheme!r} (expected ur, serial or sim)")
