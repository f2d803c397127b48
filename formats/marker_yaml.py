"""``marker.yaml``: the LED layout of the IR marker, with its reader and writer.

```yaml
name: any text
points:            # n >= 4 LEDs, marker frame, metres
  - [0.000, 0.000, 0.000]
  - [0.050, 0.000, 0.000]
```
The reader checks the file (a mapping with ``points``) and returns what it
holds; ``vision.marker.load_marker`` checks the layout (``make_marker``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import load_yaml, write_text_atomic

__all__ = ["MarkerYaml", "read_marker_yaml", "write_marker_yaml"]


@dataclass(frozen=True)
class MarkerYaml:
    """What :func:`read_marker_yaml` read.

    Attributes
    ----------
    points : object
        ``points`` as the YAML holds it (a list of ``[x, y, z]`` in metres, not yet checked).
    name : str
        ``name``, or '' where the file has none.
    """

    points: object
    name: str


def read_marker_yaml(path) -> MarkerYaml:
    """Read ``marker.yaml`` (PyYAML, :func:`formats.files.load_yaml`).

    Raises
    ------
    HandeyeError
        One line naming the file: missing, unparseable, not a mapping, no ``points``.
    """
    path = Path(path)
    src = str(path)
    data = load_yaml(path, "marker file")
    if not isinstance(data, dict):
        raise HandeyeError(f"{src}: expected a mapping with 'points', got {type(data).__name__}")
    if "points" not in data:
        raise HandeyeError(f"{src}: missing points")
    return MarkerYaml(points=data["points"], name=data.get("name") or "")


def write_marker_yaml(path, points, name: str = "", *, comments=()) -> Path:
    """Write ``marker.yaml``: ``name`` and ``points`` ((n, 3) float, metres, written exactly), atomically,
    after ``comments`` (lines of text, each written as one ``# ...`` line at the top).

    The values are written as given: ``vision.marker.write_marker_yaml`` checks them first.
    """
    path = Path(path)
    lines = [f"# {' '.join(str(c).split())}" for c in comments]
    lines += [f"name: {_yaml_str(name)}", "points:"]
    for x, y, z in np.asarray(points, dtype=float):
        lines.append(f"  - [{float(x)!r}, {float(y)!r}, {float(z)!r}]")  # repr: exact round trip
    write_text_atomic(path, "\n".join(lines) + "\n", "marker file")
    return path


def _yaml_str(s: str) -> str:
    import yaml

    return yaml.safe_dump(str(s), default_flow_style=True, width=1000).strip().removesuffix("...").strip()
