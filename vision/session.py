"""Reader (and small writers) of the recorded session format, version 1.

See ``session-format.md``: ``SESSION/`` holds ``session.yaml``, ``rig.yaml``,
``marker.yaml``, ``robot.csv``, ``frames.csv``, the images and optionally
``truth.yaml``. :func:`load_session` validates everything but the images and
the robot rows (the frames are checked when they are read, the robot log by
``robot.replay.read_robot_csv``): a damaged session raises ``ValueError`` with
one line naming the file; a damaged ``frames.csv`` row is skipped, counted in
``frame_rows_skipped`` and described in ``warnings``.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError
import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.formats.files import read_input_text, write_text_atomic
from irhandeye.vision.marker import MarkerModel, load_marker
from irhandeye.vision.rig import StereoRig, load_rig

__all__ = [
    "FORMAT",
    "FrameRef",
    "Session",
    "load_session",
    "read_frames_csv",
    "FRAMES_COLUMNS",
    "SETUPS",
    "session_yaml_text",
    "write_session_yaml",
    "frames_csv_line",
    "write_frames_csv",
    "write_truth_yaml",
]

FORMAT = "handeye-session/1"
#: The header of frames.csv.
FRAMES_COLUMNS = ("t", "left", "right")
#: The setups ``session.yaml`` may name.
SETUPS = ("eye-in-hand", "eye-to-hand")


@dataclass(frozen=True)
class FrameRef:
    """One stereo frame pair: time (s) and the absolute paths of both images."""

    t: float
    left: Path
    right: Path


@dataclass(frozen=True, eq=False)
class Session:
    """A loaded session directory.

    Attributes
    ----------
    path : Path
        The session directory.
    description : str
    rectified : bool
        ``frames_rectified`` of ``session.yaml``.
    rig : StereoRig
    marker : MarkerModel
    frames : tuple of FrameRef, increasing ``t``.
    frame_rows_skipped : int
        Rows of ``frames.csv`` that were damaged and left out.
    robot_csv : Path
    truth : dict or None
        ``{"cam2gripper": (4, 4), "marker2base": (4, 4)}`` from ``truth.yaml``
        (eye-to-hand: ``cam2base`` and ``marker2gripper``), plus
        ``time_offset_s``, seconds, when it gives one.
    warnings : tuple of str
        One line per skipped ``frames.csv`` row.
    setup : str
        ``eye-in-hand`` (the camera rides on the gripper) or ``eye-to-hand``
        (the camera is static, the marker rides on the gripper).
    """

    path: Path
    description: str
    rectified: bool
    rig: StereoRig
    marker: MarkerModel
    frames: tuple
    frame_rows_skipped: int
    robot_csv: Path
    truth: dict | None
    warnings: tuple = ()
    setup: str = "eye-in-hand"

    def input_files(self) -> list:
        """Every file of the session a command reads (the five session files, truth.yaml, the images)."""
        names = ("session.yaml", "rig.yaml", "marker.yaml", "robot.csv", "frames.csv", "truth.yaml")
        return [self.path / n for n in names] + [p for f in self.frames for p in (f.left, f.right)]


def _read_yaml(path: Path):
    from irhandeye.formats.files import load_yaml

    return load_yaml(path, "YAML file")


def _csv_rows(path, text: str):
    """The rows of CSV ``text``, a damaged row (an unclosed quote, an endless field) named in one line."""
    reader = csv.reader(io.StringIO(text, newline=""))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise HandeyeError(f"{path}: line {reader.line_num}: not CSV ({exc})") from None
        yield row


def read_frames_csv(path, root=None) -> tuple[tuple, int, tuple]:
    """Read ``frames.csv``.

    Parameters
    ----------
    path : str or Path
    root : Path, optional
        Directory the image paths are relative to (default: the file's directory).

    Returns
    -------
    (frames, rows_skipped, warnings) : tuple of FrameRef, int, tuple of str.

    Raises
    ------
    ValueError
        Missing file or a header without ``t,left,right``.
    """
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    text = read_input_text(path, "frames CSV")  # a BOM (a spreadsheet's) is not part of "t"
    frames, warnings = [], []
    skipped = 0
    reader = _csv_rows(path, text)
    header = next(reader, None)
    names = [h.strip() for h in header] if header else []
    if tuple(names[:3]) != FRAMES_COLUMNS:
        raise HandeyeError(f"{path}: expected header t,left,right, got {','.join(names) or 'an empty file'}")
    last_t = -math.inf
    for line_no, row in enumerate(reader, start=2):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        why = None
        if len(row) != len(names):
            why = f"{len(row)} columns, {len(names)} expected"
        else:
            try:
                t = float(row[0])
            except ValueError:
                t = math.nan
            if not math.isfinite(t):
                why = f"t is not a finite number ({row[0][:30]!r})"
            elif t <= last_t:
                why = f"t={t:g} does not increase (previous {last_t:g})"
            elif not row[1].strip() or not row[2].strip():
                why = "empty image path"
        if why:
            skipped += 1
            warnings.append(f"{path}:{line_no}: frame row skipped: {why}")
            continue
        last_t = t
        frames.append(FrameRef(t=t, left=root / row[1].strip(), right=root / row[2].strip()))
    return tuple(frames), skipped, tuple(warnings)


#: Largest translation (metres) of a true transform: a robot cell, not the solar system.
MAX_TRUTH_TRANSLATION_M = 1e3


#: The two unknowns truth.yaml gives, per setup.
TRUTH_KEYS = {"eye-in-hand": ("cam2gripper", "marker2base"), "eye-to-hand": ("cam2base", "marker2gripper")}


def _truth(path: Path, setup: str = "eye-in-hand") -> dict | None:
    if not path.exists() and not path.is_symlink():  # a dangling link is a damaged file, not no file
        return None
    from irhandeye.calib.transforms import as_transform

    keys = TRUTH_KEYS[setup]
    data = _read_yaml(path)
    if not isinstance(data, dict):
        raise HandeyeError(f"{path}: expected a mapping with {keys[0]} and {keys[1]}")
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


def load_session(path) -> Session:
    """Load and validate a session directory (or its ``session.yaml``).

    Raises
    ------
    ValueError
        One line naming the damaged file: a required file missing or
        unparseable, a wrong ``format``, a marker with fewer than 4 points, a
        rig without ``K1``, ...
    """
    path = Path(path)
    if path.is_file() and path.name == "session.yaml":
        path = path.parent
    if not path.is_dir():
        raise HandeyeError(f"{path}: session directory not found")
    meta_path = path / "session.yaml"
    meta = _read_yaml(meta_path)
    if not isinstance(meta, dict):
        raise HandeyeError(f"{meta_path}: expected a mapping with format: {FORMAT}")
    fmt = meta.get("format")
    if fmt != FORMAT:
        raise HandeyeError(f"{meta_path}: format must be {FORMAT!r}, got {fmt!r}")
    rectified = meta.get("frames_rectified", False)
    if not isinstance(rectified, bool):
        raise HandeyeError(f"{meta_path}: frames_rectified must be true or false, got {rectified!r}")
    setup = meta.get("setup", "eye-in-hand")
    if setup not in SETUPS:
        raise HandeyeError(f"{meta_path}: setup must be one of {', '.join(SETUPS)}, got {setup!r}")
    description = meta.get("description") or ""
    rig = load_rig(path / "rig.yaml", rectified=rectified)
    marker = load_marker(path / "marker.yaml")
    robot_csv = path / "robot.csv"
    if not robot_csv.is_file():
        raise HandeyeError(f"{robot_csv}: file not found")
    frames, skipped, warnings = read_frames_csv(path / "frames.csv", root=path)
    truth = _truth(path / "truth.yaml", setup)
    return Session(
        path=path, description=str(description), rectified=rectified, rig=rig, marker=marker,
        frames=frames, frame_rows_skipped=skipped, robot_csv=robot_csv, truth=truth, warnings=warnings,
        setup=setup,
    )


# ---------------------------------------------------------------------------
# writers (used by the renderer and the recorder)
# ---------------------------------------------------------------------------
def session_yaml_text(*, rectified: bool = False, description: str = "", setup: str = "eye-in-hand",
                      metadata: dict | None = None) -> str:
    """The text of a ``session.yaml``: the format line, ``frames_rectified``, ``setup``, ``description``,
    then ``metadata``'s keys (scalars; they may not replace those four)."""
    import yaml

    if setup not in SETUPS:
        raise HandeyeError(f"setup: expected one of {', '.join(SETUPS)}, got {setup!r}")
    data = {"format": FORMAT, "frames_rectified": bool(rectified), "setup": setup, "description": str(description)}
    for key, value in (metadata or {}).items():
        if key in data:
            raise HandeyeError(f"session.yaml: metadata may not set {key!r}")
        data[str(key)] = value if isinstance(value, (bool, int, float)) or value is None else str(value)
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


def write_session_yaml(path, *, rectified: bool = False, description: str = "", setup: str = "eye-in-hand",
                       metadata: dict | None = None) -> Path:
    """Write ``session.yaml`` atomically (``path`` is the file or the session directory)."""
    path = Path(path)
    if path.is_dir():
        path = path / "session.yaml"
    return write_text_atomic(path, session_yaml_text(rectified=rectified, description=description, setup=setup,
                                                     metadata=metadata), "session.yaml")


def frames_csv_line(t: float, left: str, right: str) -> str:
    """One ``frames.csv`` row with its newline (``t`` at full double precision)."""
    if any(c in str(name) for name in (left, right) for c in ',"\n\r'):
        raise HandeyeError(f"frames.csv: image names may not hold commas, quotes or newlines: {left!r}, {right!r}")
    return f"{float(t)!r},{left},{right}\n"


def write_frames_csv(path, rows) -> Path:
    """Write ``frames.csv`` from ``(t, left, right)`` rows (paths relative to the session), atomically."""
    text = ",".join(FRAMES_COLUMNS) + "\n" + "".join(frames_csv_line(t, left, right) for t, left, right in rows)
    return write_text_atomic(path, text, "frames.csv")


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
