"""TUM trajectory lines: ``t x y z qx qy qz qw`` without a header, spaces or commas.

One of the pose layouts ``handeye solve`` reads (session format, "Calibration
from pose pairs"); ETH's hand_eye_calibration writes the same order as CSV. The
order of the four quaternion numbers is not in the file: it is given
(``calib.transforms.QUATERNION_ORDERS``), scalar-last by default.
"""

from __future__ import annotations

import math
from typing import Callable

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import QUATERNION_ORDERS
from irhandeye.formats.quaternion_csv import add_quaternion_row
from irhandeye.formats.rows import PoseFile, PoseRows, floats, lines_of_numbers, read_pose_text

__all__ = ["read_tum_text"]


def read_tum_text(path, *, what: str = "pose", warn: Callable[[str], None] | None = None,
                  order: str = "xyzw") -> PoseFile:
    """Read lines of ``t x y z qx qy qz qw`` without a header: the TUM trajectory format.

    Separated by spaces or commas (ETH's hand_eye_calibration writes this order as CSV); blank
    lines and ``#`` comments are skipped. The quaternion is scalar-last (Hamilton) by default;
    ``order="wxyz"`` reads ``t x y z qw qx qy qz`` (scalar-first, as EuRoC's files and Eigen
    write it). The checks are the quaternion CSV's: a row that is not 8 finite numbers, whose
    quaternion is off unit norm by more than :data:`.quaternion_csv.QUATERNION_NORM_TOL` or whose translation
    is absurd is damaged.

    Returns
    -------
    PoseFile
        ``layout = "tum"``; ``poses`` as written (direction and unit of the file).
    """
    if order not in QUATERNION_ORDERS:
        raise HandeyeError(f"quaternion order: expected one of {', '.join(QUATERNION_ORDERS)}, got {order!r}")
    scalar_first = order == "wxyz"
    meaning = "t x y z qw qx qy qz" if scalar_first else "t x y z qx qy qz qw"
    out = PoseRows(path, what, warn)
    for _, lineno, tokens in lines_of_numbers(read_pose_text(path, what), 8, meaning, out):
        t = (floats(tokens[:1]) or [math.nan])[0]
        if not math.isfinite(t):
            out.skip(lineno, f"t: expected a finite number, got {tokens[0][:30]!r}")
            continue
        fields = tokens[1:4] + tokens[5:8] + tokens[4:5] if scalar_first else tokens[1:]
        add_quaternion_row(out, lineno, t, fields)
    return out.result("tum")
