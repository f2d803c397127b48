"""``session.yaml``: a recorded session's format line and settings, with its reader and writer.

Format (session format, "session.yaml"): a YAML mapping with ``format:
handeye-session/1``, ``frames_rectified`` (true or false), ``setup``
(``eye-in-hand`` or ``eye-to-hand``), ``description`` and any further scalar
keys (the recorder's metadata).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.setups import SETUPS
from irhandeye.formats.files import load_yaml, write_text_atomic

__all__ = ["FORMAT", "SessionYaml", "read_session_yaml", "session_yaml_text", "write_session_yaml"]


#: The ``format`` line of session.yaml.
FORMAT = "handeye-session/1"

@dataclass(frozen=True)
class SessionYaml:
    """What :func:`read_session_yaml` read.

    Attributes
    ----------
    rectified : bool
        ``frames_rectified``: the session's images are rectified already.
    setup : str
        One of :data:`SETUPS`.
    description : str
    """

    rectified: bool
    setup: str
    description: str


def read_session_yaml(path) -> SessionYaml:
    """Read and check ``session.yaml``.

    Raises
    ------
    HandeyeError
        One line naming the file: missing, not YAML, not a mapping, another ``format``, a
        ``frames_rectified`` that is not a boolean, an unknown ``setup``.
    """
    meta_path = Path(path)
    meta = load_yaml(meta_path, "YAML file")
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
    return SessionYaml(rectified=rectified, setup=setup, description=str(description))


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
