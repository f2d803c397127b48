"""``truth.yaml``: the true unknowns of a rendered or simulated session, with its reader and writer.

Format (session format, "truth.yaml"): a YAML mapping with the two transforms
of the setup (eye-in-hand: ``cam2gripper`` and ``marker2base``; eye-to-hand:
``cam2base`` and ``marker2gripper``), 4x4 lists in metres, and optionally
``time_offset_s`` (seconds). Further keys are kept where they are numbers or
lists of numbers.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import as_transform
from irhandeye.formats.files import load_yaml, write_text_atomic

__all__ = ["TRUTH_KEYS", "MAX_TRUTH_TRANSLATION_M", "read_truth_yaml", "write_truth_yaml"]


#: Largest translation (metres) of a true transform: a robot cell, not the solar system.
MAX_TRUTH_TRANSLATION_M = 1e3


#: The two unknowns truth.yaml gives, per setup.
TRUTH_KEYS = {"eye-in-hand": ("cam2gripper", "marker2base"), "eye-to-hand": ("cam2base", "marker2gripper")}


def read_truth_yaml(path, setup: str = "eye-in-hand", *, keys: tuple[str, ...] | None = None,
                    must_exist: bool = False) -> dict | None:
    """Read ``truth.yaml``: the setup's two transforms, ``time_offset_s`` and the extra keys; None if no file.

    Parameters
    ----------
    path : path of the file.
    setup : ``"eye-in-hand"`` or ``"eye-to-hand"``: which two transforms it must hold.
    keys : the transforms it must hold instead (``("cam2gripper",)`` for a truth of X alone).
    must_exist : a missing file is an error (a file the user named) rather than None.

    Returns
    -------
    dict or None
        ``{name: (4, 4) float}`` for the two keys of ``TRUTH_KEYS[setup]`` (metres), a float per
        extra number (``time_offset_s``, seconds), an array per extra list of numbers; None
        where the file does not exist.

    Raises
    ------
    HandeyeError
        One line naming the file and key: not YAML, a key missing, not a rigid transform, a
        translation beyond :data:`MAX_TRUTH_TRANSLATION_M`, a ``time_offset_s`` that is not seconds.
    """
    path = Path(path)
    if not must_exist and not path.exists() and not path.is_symlink():  # a dangling link is damaged, not no file
        return None
    keys = TRUTH_KEYS[setup] if keys is None else tuple(keys)
    data = load_yaml(path, "YAML file")
    if not isinstance(data, dict):
        raise HandeyeError(f"{path}: expected a mapping with {' and '.join(keys)}")
    out = {}
    for k in keys:
        if k not in data:
            raise HandeyeError(f"{path}: missing {k}")
        try:
            out[k] = as_transform(data[k], name=f"{path}: {k}")
        except (TypeError, ValueError) as exc:
            raise HandeyeError(str(exc) if str(path) in str(exc) else f"{path}: {k}: {exc}") from None
        norm = math.hypot(*(float(v) for v in out[k][:3, 3]))
        if norm > MAX_TRUTH_TRANSLATION_M:
            raise HandeyeError(f"{path}: {k}: translation of {norm:.3g} m, expected metres within "
                               f"{MAX_TRUTH_TRANSLATION_M:g} m")
    if "time_offset_s" in data:
        v = data["time_offset_s"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e3:
            raise HandeyeError(f"{path}: time_offset_s must be a finite number of seconds, got {str(v)[:30]!r}")
    for k, v in data.items():  # extra keys are kept when they are transforms or numbers (time_offset_s)
        if k not in out and isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
        elif k not in out and isinstance(v, list):
            try:
                out[k] = np.array(v, dtype=float)
            except (TypeError, ValueError):
                pass
    return out


def write_truth_yaml(path, *, cam2gripper=None, marker2base=None, cam2base=None, marker2gripper=None,
                     time_offset_s: float | None = None) -> Path:
    """Write ``truth.yaml`` with the two transforms (exact float repr) and, if given, ``time_offset_s``.

    Eye-in-hand: ``cam2gripper`` and ``marker2base``; eye-to-hand: ``cam2base`` and ``marker2gripper``.
    """
    path = Path(path)
    lines = []
    given = [(k, v) for k, v in (("cam2gripper", cam2gripper), ("marker2base", marker2base),
                                 ("cam2base", cam2base), ("marker2gripper", marker2gripper)) if v is not None]
    if tuple(k for k, _ in given) not in TRUTH_KEYS.values():
        raise TypeError("write_truth_yaml: give cam2gripper and marker2base, or cam2base and marker2gripper")
    for name, T in given:
        T = np.asarray(T, dtype=float).reshape(4, 4)
        rows = ", ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in T)
        lines.append(f"{name}: [{rows}]")
    if time_offset_s is not None:
        lines.append(f"time_offset_s: {float(time_offset_s)!r}")
    return write_text_atomic(path, "\n".join(lines) + "\n", "truth.yaml")
