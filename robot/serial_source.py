r"""Robot controllers that print their TCP pose as text on a serial line (``pyserial``).

Line protocol
-------------
One pose per line, ASCII, ended by ``\n`` (``\r\n`` and ``\r`` work too)::

    P x y z a b c[*CK]
    P t x y z a b c[*CK]        (with stamp=1)

* ``P`` is the tag (option ``tag``, default ``P``; ``tag=`` for none). Fields
  are separated by spaces, tabs or commas.
* ``t`` (only with ``stamp=1``): the controller's time of the pose, seconds.
  Without it a sample's ``t`` is the host's ``time.monotonic()`` when the
  line arrived.
* ``x y z``: TCP position in the robot base frame, in ``units`` (``mm`` or
  ``m``, default ``mm``).
* ``a b c``: TCP orientation in the base frame, in ``angles`` (``deg`` or
  ``rad``, default ``deg``), as ``rotation``:

  - ``rotvec``: a rotation vector (axis times angle), Universal Robots' form;
  - ``euler:SEQ``: Euler angles for ``scipy.spatial.transform.Rotation.from_euler(SEQ, [a, b, c])``,
    upper-case SEQ intrinsic (``euler:ZYX`` with (A, B, C) is KUKA's A, B, C), lower-case
    extrinsic (``euler:xyz`` with (a, b, c) is roll, pitch, yaw about the fixed axes).

* ``*CK`` (optional): NMEA-style checksum, two hex digits, the XOR of every
  byte between the start of the line (after an optional ``$``) and ``*``.
  A line with a wrong checksum is skipped; ``checksum=required`` also skips
  lines without one.

Polled or streamed: with ``poll=REQUEST`` (e.g. ``poll=P?``) every
:meth:`SerialSource.read` first sends ``REQUEST`` plus ``eol`` (``lf``, ``cr``
or ``crlf``; default ``lf``; ``\r``, ``\n`` escapes are understood) and waits
for the answer; without it the controller streams and ``read`` returns the
newest complete line. Anything else on the line (garbage, a line cut short,
a pose beyond ``max_reach`` metres, which is what a pose in millimetres read
as metres looks like, an angle beyond 2 pi rad) is skipped and counted
(:attr:`SerialSource.lines_skipped`), with one warning line on stderr for
each of the first few. A line that stays silent for the read's timeout
raises :class:`TimeoutError`.

URL: ``serial:///dev/ttyUSB0?baud=115200&units=mm&angles=deg&rotation=euler:ZYX&poll=P%3F``
(``serial://COM3?...`` on Windows; any ``pyserial`` URL such as ``socket://host:port``
also works as the port).
"""

from __future__ import annotations

import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.robot.base import MAX_DRAIN, MotionDetector, RobotSample, RobotSource

__all__ = ["LineFormat", "SerialSource", "nmea_checksum", "parse_pose_line"]

_MAX_WARNINGS = 5
_EOLS = {"lf": b"\n", "cr": b"\r", "crlf": b"\r\n"}
_SPLIT = re.compile(r"[\s,]+")


def nmea_checksum(body: str) -> str:
    """Two upper-case hex digits: XOR of the bytes of ``body`` (the text between ``$`` and ``*``)."""
    ck = 0
    for b in body.encode("ascii", errors="replace"):
        ck ^= b
    return f"{ck:02X}"


@dataclass(frozen=True)
class LineFormat:
    """How a pose line reads; see the module docstring.

    Attributes
    ----------
    tag : str
    units : "mm" or "m"
    angles : "deg" or "rad"
    rotation : "rotvec" or "euler:SEQ"
    stamp : bool
    checksum : "optional" or "required"
    max_reach : float, metres
        A position farther from the base than this is refused (wrong units?).
    """

    tag: str = "P"
    units: str = "mm"
    angles: str = "deg"
    rotation: str = "rotvec"
    stamp: bool = False
    checksum: str = "optional"
    max_reach: float = 5.0

    def __post_init__(self):
        if self.units not in ("mm", "m"):
            raise HandeyeError(f"serial: units must be mm or m, got {self.units!r}")
        if self.angles not in ("deg", "rad"):
            raise HandeyeError(f"serial: angles must be deg or rad, got {self.angles!r}")
        if self.checksum not in ("optional", "required"):
            raise HandeyeError(f"serial: checksum must be optional or required, got {self.checksum!r}")
        if not self.max_reach > 0:
            raise HandeyeError(f"serial: max_reach must be > 0 m, got {self.max_reach!r}")
        if self.rotation != "rotvec":
            seq = self.euler_sequence
            if not (re.fullmatch(r"[xyz]{3}", seq) or re.fullmatch(r"[XYZ]{3}", seq)) or seq[0] == seq[1] or seq[1] == seq[2]:
                raise HandeyeError(
                    f"serial: rotation must be rotvec or euler:SEQ with SEQ three of xyz (extrinsic) or XYZ "
                    f"(intrinsic), no axis twice in a row, got {self.rotation!r}"
                )
        if any(c in self.tag for c in " \t,*"):
            raise HandeyeError(f"serial: tag must not contain spaces, commas or '*', got {self.tag!r}")

    @property
    def euler_sequence(self) -> str:
        if not self.rotation.startswith("euler:"):
            return ""
        return self.rotation[len("euler:"):]


def parse_pose_line(line: str, fmt: LineFormat) -> tuple[float | None, np.ndarray]:
    """Parse one line (without its end of line).

    Returns
    -------
    t : float or None
        The line's time stamp (``stamp=1``), else None.
    gripper2base : (4, 4) float, metres

    Raises
    ------
    ValueError
        Why the line is not a pose (used as the skip reason).
    """
    from scipy.spatial.transform import Rotation

    text = line.strip()
    if text.startswith("$"):
        text = text[1:]
    if "*" in text:
        body, _, ck = text.rpartition("*")
        if not re.fullmatch(r"[0-9A-Fa-f]{2}", ck.strip()):
            raise HandeyeError(f"malformed checksum {ck.strip()[:8]!r}")
        want = nmea_checksum(body)
        if ck.strip().upper() != want:
            raise HandeyeError(f"checksum {ck.strip().upper()} != {want}")
        text = body
    elif fmt.checksum == "required":
        raise HandeyeError("no checksum (checksum=required)")
    fields = [f for f in _SPLIT.split(text.strip()) if f]
    if fmt.tag:
        if not fields or fields[0] != fmt.tag:
            raise HandeyeError(f"does not start with {fmt.tag!r}")
        fields = fields[1:]
    need = 7 if fmt.stamp else 6
    if len(fields) != need:
        raise HandeyeError(f"expected {need} numbers, got {len(fields)}")
    try:
        values = [float(f) for f in fields]
    except ValueError:
        raise HandeyeError("non-numeric field") from None
    if not all(math.isfinite(v) for v in values):
        raise HandeyeError("non-finite value")
    t = values[0] if fmt.stamp else None
    x, y, z, a, b, c = values[1:] if fmt.stamp else values
    scale = 1e-3 if fmt.units == "mm" else 1.0
    p = np.array([x, y, z]) * scale
    reach = float(np.linalg.norm(p))
    if reach > fmt.max_reach:
        raise HandeyeError(f"position {reach:.4g} m from the base is beyond max_reach={fmt.max_reach:g} m "
                         f"(wrong units? units={fmt.units})")
    ang = np.array([a, b, c])
    if fmt.angles == "deg":
        ang = np.radians(ang)
    elif np.max(np.abs(ang)) > 2 * math.pi + 1e-9:
        raise HandeyeError(f"angle {np.max(np.abs([a, b, c])):.4g} rad beyond 2 pi (wrong units? angles=rad)")
    if fmt.rotation == "rotvec":
        R = Rotation.from_rotvec(ang)
    else:
        R = Rotation.from_euler(fmt.euler_sequence, ang)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = p
    return t, T


def _unescape(text: str) -> bytes:
    return text.replace("\\r", "\r").replace("\\n", "\n").replace("\\t", "\t").encode("ascii", errors="strict")


class SerialSource(RobotSource):
    """Pose lines from a serial port; see the module docstring.

    Parameters
    ----------
    port : str or serial.Serial
        Device (``/dev/ttyUSB0``), ``pyserial`` URL, or an open ``serial.Serial``.
    fmt : LineFormat
    baud : int
    poll : bytes or None
        Request sent (followed by ``eol``) before each read; None: streamed.
    eol : bytes
    timeout : float, seconds
        Default wait of :meth:`read`.
    warn : callable(str), optional
        Receives the first few skip warnings (default: stderr).
    """

    def __init__(self, port, *, fmt: LineFormat | None = None, baud: int = 115200, poll: bytes | None = None,
                 eol: bytes = b"\n", timeout: float = 2.0, warn: Callable[[str], None] | None = None,
                 url: str | None = None):
        import serial

        self.fmt = fmt or LineFormat()
        self.timeout = float(timeout)
        if not self.timeout > 0:
            raise HandeyeError(f"{url or port}: timeout must be > 0 s, got {timeout!r}")
        self.poll = poll
        self.eol = eol
        self._warn = warn if warn is not None else (lambda line: print(line, file=sys.stderr))
        if isinstance(port, str):
            self.url = url or f"serial://{port}"
            try:
                self._ser = serial.serial_for_url(port, baudrate=int(baud), timeout=0.05)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise OSError(f"{self.url}: cannot open serial port {port}: {exc}") from None
            self._own = True
        else:
            self._ser = port
            self.url = url or f"serial://{getattr(port, 'port', '?')}"
            self._own = False
        self._buf = bytearray()
        self._motion = MotionDetector()
        self.lines_read = 0
        self.lines_skipped = 0
        self.bytes_read = 0
        self._warned = 0
        self._last_t: float | None = None

    @classmethod
    def from_options(cls, port: str, options: dict[str, str], *, timeout: float = 2.0,
                     url: str | None = None) -> "SerialSource":
        """Build from URL query options (``baud, units, angles, rotation, poll, eol, tag, stamp, checksum, max_reach``)."""
        url = url or f"serial://{port}"
        allowed = ("baud", "units", "angles", "rotation", "poll", "eol", "tag", "stamp", "checksum", "max_reach")
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise HandeyeError(f"{url}: unknown option {unknown[0]!r} (expected {', '.join(allowed)})")
        try:
            baud = int(options.get("baud", "115200"))
        except ValueError:
            raise HandeyeError(f"{url}: baud must be an integer, got {options['baud']!r}") from None
        stamp = options.get("stamp", "0").strip().lower()
        if stamp not in ("0", "1", "true", "false", "yes", "no"):
            raise HandeyeError(f"{url}: stamp must be 0 or 1, got {options['stamp']!r}")
        try:
            max_reach = float(options.get("max_reach", "5"))
        except ValueError:
            raise HandeyeError(f"{url}: max_reach must be a number of metres, got {options['max_reach']!r}") from None
        eol_name = options.get("eol", "lf").lower()
        if eol_name not in _EOLS:
            raise HandeyeError(f"{url}: eol must be lf, cr or crlf, got {options['eol']!r}")
        try:
            fmt = LineFormat(tag=options.get("tag", "P"), units=options.get("units", "mm"),
                             angles=options.get("angles", "deg"), rotation=options.get("rotation", "rotvec"),
                             stamp=stamp in ("1", "true", "yes"), checksum=options.get("checksum", "optional"),
                             max_reach=max_reach)
        except ValueError as exc:
            raise HandeyeError(f"{url}: {str(exc).removeprefix('serial: ')}") from None
        poll = None
        if options.get("poll"):
            try:
                poll = _unescape(options["poll"])
            except UnicodeEncodeError:
                raise HandeyeError(f"{url}: poll must be ASCII, got {options['poll']!r}") from None
        return cls(port, fmt=fmt, baud=baud, poll=poll, eol=_EOLS[eol_name], timeout=timeout, url=url)

    # ----------------------------------------------------------------- lines
    def _skip(self, line: bytes, why: str) -> None:
        self.lines_skipped += 1
        if self._warned < _MAX_WARNINGS:
            self._warned += 1
            shown = line[:60].decode("ascii", errors="replace")
            more = " (further skipped lines are counted, not shown)" if self._warned == _MAX_WARNINGS else ""
            self._warn(f"{self.url}: skipped line {shown!r}: {why}{more}")

    def _lines(self) -> list[bytes]:
        """Complete lines in the buffer (any of \\n, \\r\\n, \\r ends a line)."""
        out = []
        while True:
            ends = [k for k in (self._buf.find(b"\n"), self._buf.find(b"\r")) if k >= 0]
            if not ends:
                break
            i = min(ends)
            line = bytes(self._buf[:i])
            j = i + 1
            if self._buf[i] == 13 and j < len(self._buf) and self._buf[j] == 10:
                j += 1
            elif self._buf[i] == 13 and j == len(self._buf):
                break  # a lone \r at the end: wait for a possible \n
            del self._buf[:j]
            out.append(line)
        if len(self._buf) > 4096:  # no end of line in 4 kB: garbage
            self._skip(bytes(self._buf[:60]), "no end of line within 4096 bytes")
            self._buf.clear()
        return out

    def _take(self, lines: list[bytes], received: float) -> RobotSample | None:
        newest = None
        for raw in lines:
            if not raw.strip():
                continue
            self.lines_read += 1
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError:
                self._skip(raw, "not ASCII")
                continue
            try:
                t, pose = parse_pose_line(text, self.fmt)
            except ValueError as exc:
                self._skip(raw, str(exc))
                continue
            t = received if t is None else t
            if self._last_t is not None and t < self._last_t:
                self._skip(raw, f"time stamp {t} goes back (previous {self._last_t})")
                continue
            self._last_t = t
            newest = RobotSample(t=t, gripper2base=pose, moving=self._motion.update(t, pose), ok=True,
                                 received=received)
        return newest

    def read(self, timeout: float | None = None) -> RobotSample:
        """The newest pose line not yet returned (polled: the answer to a fresh request).

        Raises
        ------
        TimeoutError
            No pose line within ``timeout`` seconds.
        OSError
            The port failed (unplugged adapter).
        """
        import serial

        timeout = self.timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + max(timeout, 0.0)
        try:
            if self.poll is not None:
                self._buf.clear()
                self._ser.reset_input_buffer()
                self._ser.write(self.poll + self.eol)
                self._ser.flush()
            newest = None
            start = time.monotonic()
            while True:
                n = self._ser.in_waiting
                now = time.monotonic()
                remaining = deadline - now
                if newest is not None and (n == 0 or now - start > MAX_DRAIN):
                    return newest
                if n == 0 and remaining <= 0:
                    what = f"after the request {self.poll!r}" if self.poll is not None else "(streamed)"
                    raise TimeoutError(f"{self.url}: no pose line within {timeout:g} s {what}; "
                                       f"{self.lines_skipped} line(s) skipped so far")
                self._ser.timeout = min(max(remaining, 0.0), 0.05)
                chunk = self._ser.read(max(n, 1))
                received = time.monotonic()
                if chunk:
                    self.bytes_read += len(chunk)
                    self._buf += chunk
                    sample = self._take(self._lines(), received)
                    if sample is not None:
                        newest = sample
                        if self.poll is not None:
                            return newest
        except serial.SerialException as exc:
            raise OSError(f"{self.url}: serial port error: {exc}") from None

    def close(self) -> None:
        if self._own and self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
