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
        faster; ``speed=inf``: one row per read, at once). ``t`` is the CSV's ``t``,
        see :mod:`robot.sim_source`.

Every source is a :class:`robot.base.RobotSource`: ``read(timeout=None) ->
RobotSample`` (the newest sample not yet returned; it waits for one and raises
:class:`TimeoutError` with one clear line when none arrives in time),
``close()``, and a context manager. This module is the factory on top: it
imports the sources, none of them imports it.
"""

from __future__ import annotations

import math
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

from irhandeye.calib.errors import HandeyeError
from irhandeye.robot.base import RobotSource
from irhandeye.robot.serial_source import SerialSource
from irhandeye.robot.sim_source import SimSource
from irhandeye.robot.ur import RTDE_PORT, URSource

__all__ = ["open_source"]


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
