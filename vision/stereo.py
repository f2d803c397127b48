"""Stereo correspondence of blob centres on rectified rows.

A left blob and a right blob may be the same LED when they lie on the same
rectified row (within ``row_tol_px``) and the disparity ``xl - xr`` has the
sign of a point in front of the rig and lies in the depth range. Where a blob
has more than one plausible partner the choice is *not* made here: all
plausible pairs stay candidates and the marker model decides
(``vision.identify`` never uses one blob twice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from irhandeye.vision.jit import check_backend, njit

__all__ = ["StereoConfig", "disparity_range", "plausible_pairs"]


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


def disparity_range(baseline_px: float, disparity_offset: float = 0.0,
                    config: StereoConfig | None = None) -> tuple[float, float]:
    """Range ``[lo, hi]`` of ``xl - xr`` (pixels) of points in the depth range.

    Parameters
    ----------
    baseline_px : float
        ``(P1[0,3] - P2[0,3])``, i.e. ``f * baseline`` in px * m, signed: the
        disparity ``xl - xr`` of a point at depth ``z`` (after removing the
        principal point offset) is ``baseline_px / z``.
    disparity_offset : float
        ``cx1 - cx2`` of the rectified projections (0 with ``CALIB_ZERO_DISPARITY``).
    config : StereoConfig, optional
    """
    cfg = config or StereoConfig()
    b = abs(baseline_px)
    if baseline_px > 0:
        return disparity_offset + b / cfg.max_depth_m, disparity_offset + b / cfg.min_depth_m
    return disparity_offset - b / cfg.min_depth_m, disparity_offset - b / cfg.max_depth_m


def plausible_pairs(left, right, lo: float, hi: float, row_tol_px: float, *, backend: str = "compiled"):
    """Every plausible left/right pair: on the same row within ``row_tol_px`` and with a
    disparity ``xl - xr`` in ``[lo, hi]``.

    Parameters
    ----------
    left, right : (nl, 2), (nr, 2) float64 ndarray, rectified pixels.
    lo, hi : float
        :func:`disparity_range`.
    row_tol_px : float
    backend : {"compiled", "numpy"}
        The numba kernel or numpy broadcasting (the same pairs, tested against each other).

    Returns
    -------
    il, ir : (k,) int64 ndarrays, indices into ``left`` and ``right``, row-major order.
    """
    if check_backend(backend) == "compiled":
        return _plausible_pairs(left, right, float(lo), float(hi), float(row_tol_px))
    dx = left[:, 0, None] - right[None, :, 0]
    feasible = abs(left[:, 1, None] - right[None, :, 1]) <= row_tol_px
    feasible &= dx >= lo
    feasible &= dx <= hi
    il, ir = np.nonzero(feasible)
    return il.astype(np.int64), ir.astype(np.int64)


@njit
def _plausible_pairs(L, R, lo, hi, row_tol):
    """:func:`plausible_pairs`, compiled."""
    nl, nr = L.shape[0], R.shape[0]
    il = np.empty(nl * nr, np.int64)
    ir = np.empty(nl * nr, np.int64)
    k = 0
    for a in range(nl):
        for b in range(nr):
            dx = L[a, 0] - R[b, 0]
            if abs(L[a, 1] - R[b, 1]) <= row_tol and dx >= lo and dx <= hi:
                il[k] = a
                ir[k] = b
                k += 1
    return il[:k].copy(), ir[:k].copy()
