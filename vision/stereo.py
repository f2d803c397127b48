"""Stereo correspondence of blob centres on rectified rows.

A left blob and a right blob may be the same LED when they lie on the same
rectified row (within ``row_tol_px``) and the disparity ``xl - xr`` has the
sign of a point in front of the rig and lies in the depth range. The
one-to-one pairing of the plausible pairs is ``scipy.optimize.linear_sum_assignment``
on the row difference; where a blob has more than one plausible partner the
choice is *not* trusted: all plausible pairs stay candidates and the marker
model decides (``vision.identify`` never uses one blob twice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StereoConfig", "StereoMatches", "match_stereo", "disparity_range", "plausible_pairs"]


@dataclass(frozen=True)
class StereoConfig:
    """Matching tolerances.

    Attributes
    ----------
    row_tol_px : float
        Largest row difference of a pair in the rectified images, pixels
        (rectification error of a good calibration is well below 1 px).
    min_depth_m, max_depth_m : float
        Depth range of plausible points (sets the disparity range).
    """

    row_tol_px: float = 2.0
    min_depth_m: float = 0.1
    max_depth_m: float = 10.0


@dataclass(frozen=True, eq=False)
class StereoMatches:
    """Plausible left/right pairs.

    Attributes
    ----------
    left, right : (k,) int
        Indices into the left and right blob lists of every plausible pair.
    assigned : (k,) bool
        The pair is in the one-to-one assignment (linear_sum_assignment).
    ambiguous : (k,) bool
        One of its blobs has another plausible partner.
    """

    left: np.ndarray
    right: np.ndarray
    assigned: np.ndarray
    ambiguous: np.ndarray

    def __len__(self) -> int:
        return len(self.left)

    @property
    def any_ambiguous(self) -> bool:
        return bool(self.ambiguous.any())


def match_stereo(left, right, *, baseline_px: float, disparity_offset: float = 0.0,
                 config: StereoConfig | None = None) -> StereoMatches:
    """Pair rectified blob centres of the left and right image.

    Parameters
    ----------
    left : (nl, 2) float
        Rectified left centres, pixels.
    right : (nr, 2) float
        Rectified right centres, pixels.
    baseline_px : float
        ``(P1[0,3] - P2[0,3])``, i.e. ``f * baseline`` in px * m, signed: the
        disparity ``xl - xr`` of a point at depth ``z`` (after removing the
        principal point offset) is ``baseline_px / z``.
    disparity_offset : float
        ``cx1 - cx2`` of the rectified projections (0 with ``CALIB_ZERO_DISPARITY``).
    config : StereoConfig, optional

    Returns
    -------
    StereoMatches
    """
    from scipy.optimize import linear_sum_assignment

    cfg = config or StereoConfig()
    L = np.asarray(left, dtype=float).reshape(-1, 2)
    R = np.asarray(right, dtype=float).reshape(-1, 2)
    if len(L) == 0 or len(R) == 0:
        e = np.zeros(0, int)
        return StereoMatches(e, e, np.zeros(0, bool), np.zeros(0, bool))
    dy = np.abs(L[:, None, 1] - R[None, :, 1])
    disp = (L[:, None, 0] - R[None, :, 0] - disparity_offset) * np.sign(baseline_px)
    b = abs(baseline_px)
    feasible = (dy <= cfg.row_tol_px) & (disp >= b / cfg.max_depth_m) & (disp <= b / cfg.min_depth_m)
    il, ir = np.nonzero(feasible)
    if len(il) == 0:
        e = np.zeros(0, int)
        return StereoMatches(e, e, np.zeros(0, bool), np.zeros(0, bool))
    nl_part = feasible.sum(1)
    nr_part = feasible.sum(0)
    ambiguous = (nl_part[il] > 1) | (nr_part[ir] > 1)
    assigned = ~ambiguous
    if ambiguous.any():
        big = 1e6
        cost = np.where(feasible, dy, big)
        ra, ca = linear_sum_assignment(cost)
        sel = feasible[ra, ca]
        chosen = set(zip(ra[sel].tolist(), ca[sel].tolist()))
        assigned = np.array([(a, c) in chosen for a, c in zip(il.tolist(), ir.tolist())])
    return StereoMatches(il, ir, assigned, ambiguous)


def disparity_range(baseline_px: float, disparity_offset: float = 0.0,
                    config: StereoConfig | None = None) -> tuple[float, float]:
    """Range ``[lo, hi]`` of ``xl - xr`` (pixels) of points in the depth range.

    Parameters as :func:`match_stereo`.
    """
    cfg = config or StereoConfig()
    b = abs(baseline_px)
    if baseline_px > 0:
        return disparity_offset + b / cfg.max_depth_m, disparity_offset + b / cfg.min_depth_m
    return disparity_offset - b / cfg.min_depth_m, disparity_offset - b / cfg.max_depth_m


def plausible_pairs(left, right, lo: float, hi: float, row_tol_px: float):
    """Every plausible pair of :func:`match_stereo` (its ``left``, ``right``), without
    the assignment: the per-frame pipeline leaves the choice to the marker model.

    Parameters
    ----------
    left, right : (nl, 2), (nr, 2) float64 ndarray, rectified pixels.
    lo, hi : float
        :func:`disparity_range`.
    row_tol_px : float

    Returns
    -------
    il, ir : (k,) int ndarrays, row-major order (as ``match_stereo``).
    """
    dx = left[:, 0, None] - right[None, :, 0]
    feasible = abs(left[:, 1, None] - right[None, :, 1]) <= row_tol_px
    feasible &= dx >= lo
    feasible &= dx <= hi
    return np.nonzero(feasible)
