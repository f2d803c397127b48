"""URScript programs of robot stations: the one writer of ``handeye plan --urscript``.

A program is one ``def NAME(): ... end`` with, per station, a linear move
``movel(p[x, y, z, rx, ry, rz], a=ACCEL, v=SPEED)`` (the TCP pose as UR writes
it: metres, rotation vector in radians; ``a`` in m/s^2, ``v`` in m/s) and a
``sleep(STILL)`` (seconds) for the cameras to take still frames. The user
loads it on the pendant and runs it there: nothing here moves a robot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError

__all__ = ["urscript_program", "write_urscript"]


def _positive(value, what: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise HandeyeError(f"{what}: expected a positive number, got {value!r}")
    return v


def _num(x: float) -> str:
    """A number as URScript reads it: fixed point (no exponent), 9 decimals (nanometres, nanoradians)."""
    text = f"{float(x):.9f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def urscript_program(gripper2base, *, speed: float, accel: float, still_time: float, name: str = "handeye_plan",
                     comment: str = "") -> str:
    """The text of a URScript program visiting each pose (n, 4, 4) with ``movel`` and stopping at each.

    Parameters
    ----------
    gripper2base : (n, 4, 4) float, metres
    speed : float, m/s (``movel``'s ``v``)
    accel : float, m/s^2 (``movel``'s ``a``)
    still_time : float, seconds of ``sleep`` at each station
    name : str, the program's name (an identifier)
    comment : str, one line written as a comment at the top
    """
    from irhandeye.calib.transforms import matrix_to_pose_vector

    v = _positive(speed, "--speed")
    a = _positive(accel, "--accel")
    s = _positive(still_time, "--still-time")
    if not name.isidentifier():
        raise HandeyeError(f"URScript program name: expected an identifier, got {name!r}")
    poses = matrix_to_pose_vector(np.asarray(gripper2base, dtype=float).reshape(-1, 4, 4))
    lines = [f"def {name}():"]
    if comment:
        lines.append(f"  # {' '.join(comment.split())}")
    for k, p in enumerate(poses, start=1):
        lines.append(f"  # station {k}")
        lines.append(f"  movel(p[{', '.join(_num(x) for x in p)}], a={_num(a)}, v={_num(v)})")
        lines.append(f"  sleep({_num(s)})")
    lines.append("end")
    return "\n".join(lines) + "\n"


def write_urscript(path, gripper2base, *, speed: float, accel: float, still_time: float,
                   comment: str = "", what: str = "--urscript") -> Path:
    """Write :func:`urscript_program` to ``path`` atomically; return the path."""
    from irhandeye.formats.files import write_text_atomic

    text = urscript_program(gripper2base, speed=speed, accel=accel, still_time=still_time, comment=comment)
    return write_text_atomic(path, text, what)
