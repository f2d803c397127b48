"""IR marker model: LED positions in the marker frame, read from ``marker.yaml`` (:mod:`formats.marker_yaml`).

At least 4 LEDs, in metres. The pairwise distances must be distinct (by :data:`MIN_DISTANCE_GAP_M`), so
that triangulated points can be matched to the model by distances alone.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.formats import marker_yaml

__all__ = ["MarkerModel", "make_marker", "load_marker", "write_marker_yaml", "MIN_DISTANCE_GAP_M"]

#: Smallest accepted difference between two pairwise LED distances, metres.
#: The session format asks for "a few millimetres"; 1 mm is the hard floor
#: below which triangulation noise at a metre (~0.5 mm) makes matches ambiguous.
MIN_DISTANCE_GAP_M = 1e-3
#: Smallest accepted distance between two LEDs, metres.
MIN_SEPARATION_M = 5e-3
#: Most LEDs a marker may have (the identification tries subsets of them).
MAX_LEDS = 64


@dataclass(frozen=True, eq=False)
class MarkerModel:
    """LED layout of the IR marker.

    Attributes
    ----------
    name : str
    points : (n, 3) float, metres, marker frame; n >= 4, read-only.
    """

    name: str
    points: np.ndarray

    def __post_init__(self):
        p = np.array(self.points, dtype=float)
        p.setflags(write=False)
        object.__setattr__(self, "points", p)
        d = p[:, None, :] - p[None, :, :]
        d = np.sqrt((d * d).sum(-1))
        d.setflags(write=False)
        object.__setattr__(self, "_distances", d)

    @property
    def n(self) -> int:
        """Number of LEDs."""
        return len(self.points)

    @property
    def distances(self) -> np.ndarray:
        """(n, n) pairwise distances, metres (read-only)."""
        return self._distances

    @property
    def coplanar(self) -> bool:
        """True when all LEDs lie in one plane (within 0.1 mm)."""
        c = self.points - self.points.mean(0)
        return bool(np.linalg.svd(c, compute_uv=False)[2] < 1e-4)


def make_marker(points, name: str = "", source: str = "marker") -> MarkerModel:
    """Validate an LED layout.

    Parameters
    ----------
    points : (n, 3) array_like, metres.
    name : str
    source : str
        File name used in error messages.

    Raises
    ------
    ValueError
        Fewer than 4 points, wrong shape, non-finite values, LEDs closer than
        5 mm, collinear LEDs, or two pairwise distances closer than 1 mm.
    """
    if isinstance(points, (list, tuple)):  # from a file: check the structure before numpy walks it
        if len(points) > MAX_LEDS:
            raise HandeyeError(f"{source}: points must hold at most {MAX_LEDS} LEDs, got {len(points)}")
        for k, pt in enumerate(points):
            if (not isinstance(pt, (list, tuple)) or len(pt) != 3
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pt)):
                raise HandeyeError(f"{source}: points must be a list of [x, y, z] in metres, point {k} is "
                                   f"{str(pt)[:40]}")
    try:
        p = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise HandeyeError(f"{source}: points must be a list of [x, y, z] in metres") from None
    if p.ndim == 2 and len(p) > MAX_LEDS:
        raise HandeyeError(f"{source}: points must hold at most {MAX_LEDS} LEDs, got {len(p)}")
    if p.ndim != 2 or p.shape[1] != 3:
        raise HandeyeError(f"{source}: points must be a list of [x, y, z] in metres, got shape {p.shape}")
    if len(p) < 4:
        raise HandeyeError(f"{source}: points must hold at least 4 LEDs, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise HandeyeError(f"{source}: points has non-finite values")
    model = MarkerModel(name=str(name), points=p)
    d = model.distances
    iu = np.triu_indices(len(p), 1)
    pd = d[iu]
    if pd.min() < MIN_SEPARATION_M:
        i = int(np.argmin(pd))
        raise HandeyeError(
            f"{source}: points {iu[0][i]} and {iu[1][i]} are {pd[i] * 1e3:.1f} mm apart, at least "
            f"{MIN_SEPARATION_M * 1e3:.0f} mm expected (points are in metres)"
        )
    if pd.max() > 5.0:
        raise HandeyeError(f"{source}: points span {pd.max():g} m; coordinates must be in metres")
    c = p - p.mean(0)
    if np.linalg.svd(c, compute_uv=False)[1] < 1e-3 * np.linalg.svd(c, compute_uv=False)[0]:
        raise HandeyeError(f"{source}: points are collinear; a marker needs a 2-D or 3-D layout")
    s = np.sort(pd)
    gaps = np.diff(s)
    if len(gaps) and gaps.min() < MIN_DISTANCE_GAP_M:
        k = int(np.argmin(gaps))
        raise HandeyeError(
            f"{source}: pairwise distances must differ by at least {MIN_DISTANCE_GAP_M * 1e3:.0f} mm, "
            f"got {s[k] * 1e3:.2f} mm and {s[k + 1] * 1e3:.2f} mm"
        )
    return model


def load_marker(path) -> MarkerModel:
    """Read ``marker.yaml`` (:func:`formats.marker_yaml.read_marker_yaml`) into a validated :class:`MarkerModel`.

    Raises
    ------
    ValueError
        One line naming the file: missing, unparseable, no ``points`` or an
        invalid layout (see :func:`make_marker`).
    """
    m = marker_yaml.read_marker_yaml(path)
    return make_marker(m.points, name=m.name, source=str(Path(path)))


def write_marker_yaml(path, model: MarkerModel, *, comments=()) -> Path:
    """Check ``model`` (:func:`make_marker`) and write it as ``marker.yaml`` (:mod:`formats.marker_yaml`),
    after ``comments`` (lines of text, written as ``# ...`` at the top)."""
    path = Path(path)
    make_marker(model.points, model.name, source=str(path))
    return marker_yaml.write_marker_yaml(path, model.points, model.name, comments=comments)
