"""The calibration result JSON (``handeye-result/1``): its constant, its one writer and its one reader.

Format: ``shared/spec/session-format.md``, "Calibration result". The result
dict itself is made in one place, :meth:`handeye.solving.StreamSolver.result`,
for ``replay``, ``solve`` and ``calibrate`` alike; this module turns it into a
file and back. Non-finite numbers are written as ``null`` (JSON has no NaN);
the file is replaced atomically (``calib.files.atomic_write``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import write_text_atomic

__all__ = ["FORMAT", "write_result", "read_result", "jsonable"]

#: The ``format`` key of every result file.
FORMAT = "handeye-result/1"


def jsonable(obj):
    """Plain JSON types: arrays to lists, numpy scalars to Python, non-finite floats to null."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"result JSON: cannot write a value of type {type(obj).__name__}")


def write_result(path, result: dict, what: str = "--out") -> Path:
    """Write a result dict as JSON, atomically; return the path written.

    Raises
    ------
    HandeyeError
        ``path`` cannot be written (see ``calib.files.check_output_path``).
    """
    text = json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n"
    return write_text_atomic(path, text, what)


def read_result(path) -> dict:
    """Read and check a result JSON; one-line ``HandeyeError`` naming the file otherwise."""
    from irhandeye.formats.files import read_input_bytes

    p = Path(path)
    raw = read_input_bytes(p, "result file")  # a FIFO, a device, a directory: one line, no hang
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise HandeyeError(f"{p}: not UTF-8 text (byte {exc.start}): expected a {FORMAT} JSON file") from None
    try:
        res = json.loads(text)
    except json.JSONDecodeError as exc:
        raise HandeyeError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise HandeyeError(f"{p}: JSON nested too deeply") from None
    if not isinstance(res, dict) or res.get("format") != FORMAT:
        raise HandeyeError(f"{p}: expected a {FORMAT} JSON object")
    for key in ("history", "fused_history", "stations_dropped"):
        if not isinstance(res.get(key, []), list):
            raise HandeyeError(f"{p}: {key} must be a list")
    if not isinstance(res.get("fused", {}) or {}, dict):
        raise HandeyeError(f"{p}: fused must be an object")
    return res
