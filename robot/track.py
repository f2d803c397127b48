"""A time series of ``gripper2base`` poses and the pose at any time inside it.

Between two samples the pose is interpolated: linearly in translation and
along the geodesic in rotation (``scipy.spatial.transform.Slerp``), the rule
``robot.csv`` prescribes (session format, "robot.csv"). A time outside the
samples' span, or strictly inside a gap between two samples longer than
``max_gap``, has no pose: :class:`PoseTrack` says so (:class:`OutOfSpanError`)
instead of guessing.

Rows with equal ``t`` (a stop-and-go log, or a controller that repeats its
last sample) are allowed; the last such row stands for that instant, both when
``t`` is asked for exactly and as the end point of the neighbouring segments.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.calib.errors import HandeyeError

__all__ = ["OutOfSpanError", "PoseTrack"]

_ORTHO_TOL = 1e-6


class OutOfSpanError(HandeyeError):
    """A time outside the samples' span, or inside a gap longer than ``max_gap``."""


class PoseTrack:
    """Timestamped ``gripper2base`` samples with interpolation between them.

    Parameters
    ----------
    t : array_like, (n,) float, seconds
        Sample times, finite and non-decreasing, ``n >= 1``.
    gripper2base : array_like, (n, 4, 4) float
        Gripper (TCP) pose in the robot base frame at each ``t``; translation in metres.
    max_gap : float, seconds, optional
        Longest interval between two consecutive distinct sample times across
        which a pose is interpolated (default 0.5 s, i.e. about 60 missed
        samples of a 125 Hz controller). ``math.inf`` disables the check.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, decreasing ``t``, a matrix that is not
        a rigid transform, or ``max_gap <= 0``.
    """

    def __init__(self, t, gripper2base, max_gap: float = 0.5):
        t = np.array(t, dtype=float)
        poses = np.array(gripper2base, dtype=float)
        if t.ndim != 1 or t.size < 1:
            raise HandeyeError(f"PoseTrack: expected t of shape (n,) with n >= 1, got shape {t.shape}")
        if poses.shape != (t.size, 4, 4):
            raise HandeyeError(
                f"PoseTrack: expected gripper2base of shape ({t.size}, 4, 4), got {poses.shape}"
            )
        if not np.all(np.isfinite(t)):
            raise HandeyeError("PoseTrack: t has non-finite values")
        if np.any(np.diff(t) < 0):
            k = int(np.flatnonzero(np.diff(t) < 0)[0])
            raise HandeyeError(f"PoseTrack: t must be non-decreasing, t[{k + 1}]={t[k + 1]!r} < t[{k}]={t[k]!r}")
        if not np.all(np.isfinite(poses)):
            raise HandeyeError("PoseTrack: gripper2base has non-finite values")
        if not np.allclose(poses[:, 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise HandeyeError("PoseTrack: gripper2base last rows must be [0, 0, 0, 1]")
        R = poses[:, :3, :3]
        RtR = np.einsum("nji,njk->nik", R, R)
        bad = ~np.all(np.isclose(RtR, np.eye(3), atol=_ORTHO_TOL), axis=(1, 2)) | (np.linalg.det(R) < 0)
        if np.any(bad):
            raise HandeyeError(
                f"PoseTrack: gripper2base[{int(np.flatnonzero(bad)[0])}] is not a proper rotation"
            )
        max_gap = float(max_gap)
        if not max_gap > 0:
            raise HandeyeError(f"PoseTrack: max_gap must be > 0 seconds, got {max_gap!r}")

        self._t = t
        self._poses = poses
        self._max_gap = max_gap
        # Knots: one per distinct time, the last row of each run of equal times.
        last = np.append(t[1:] != t[:-1], True)
        self._knot_t = t[last]
        self._knot_poses = poses[last]
        self._slerp = (
            Slerp(self._knot_t, Rotation.from_matrix(self._knot_poses[:, :3, :3]))
            if self._knot_t.size >= 2
            else None
        )

    # ------------------------------------------------------------------ access
    @property
    def t(self) -> np.ndarray:
        """(n,) float, seconds: a copy of the sample times."""
        return self._t.copy()

    @property
    def gripper2base(self) -> np.ndarray:
        """(n, 4, 4) float: a copy of the sampled poses."""
        return self._poses.copy()

    @property
    def max_gap(self) -> float:
        """Longest interval (seconds) interpolated across."""
        return self._max_gap

    @property
    def span(self) -> tuple[float, float]:
        """``(t0, t1)``: first and last sample time, seconds."""
        return float(self._t[0]), float(self._t[-1])

    def __len__(self) -> int:
        return int(self._t.size)

    def __repr__(self) -> str:
        t0, t1 = self.span
        return f"PoseTrack(n={len(self)}, span=({t0:.6f}, {t1:.6f}) s, max_gap={self._max_gap} s)"

    # ----------------------------------------------------------- interpolation
    def _locate(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knot index k with knot_t[k] <= t, exact-hit mask and ok mask for each t."""
        kt = self._knot_t
        k = np.searchsorted(kt, ts, side="right") - 1
        inside = (ts >= kt[0]) & (ts <= kt[-1]) & np.isfinite(ts)
        k = np.clip(k, 0, kt.size - 1)
        exact = inside & (kt[k] == ts)
        nxt = np.minimum(k + 1, kt.size - 1)
        gap_ok = (kt[nxt] - kt[k]) <= self._max_gap
        ok = inside & (exact | gap_ok)
        return k, exact, ok

    def _why_not(self, t: float) -> str:
        t0, t1 = self.span
        if not math.isfinite(t):
            return f"t={t!r} is not a finite time"
        if t < t0 or t > t1:
            return f"t={t:.6f} s is outside the robot samples' span [{t0:.6f}, {t1:.6f}] s"
        kt = self._knot_t
        k = int(np.searchsorted(kt, t, side="right") - 1)
        return (
            f"t={t:.6f} s lies in a gap of {kt[k + 1] - kt[k]:.3f} s between robot samples "
            f"at {kt[k]:.6f} and {kt[k + 1]:.6f} s (longer than max_gap={self._max_gap} s)"
        )

    def poses_at(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """Poses at many times.

        Parameters
        ----------
        ts : array_like, (m,) float, seconds

        Returns
        -------
        gripper2base : (m, 4, 4) float
            Interpolated poses; rows that are not ``ok`` are NaN.
        ok : (m,) bool
            False where ``t`` is outside the span or inside a gap longer than ``max_gap``.
        """
        ts = np.array(ts, dtype=float).reshape(-1)
        out = np.full((ts.size, 4, 4), np.nan)
        if ts.size == 0:
            return out, np.zeros(0, dtype=bool)
        k, exact, ok = self._locate(ts)
        # Exact sample times: the stored row itself, bit for bit.
        out[exact] = self._knot_poses[k[exact]]
        interp = ok & ~exact
        if np.any(interp):
            ki = k[interp]
            ti = ts[interp]
            t_a, t_b = self._knot_t[ki], self._knot_t[ki + 1]
            s = ((ti - t_a) / (t_b - t_a))[:, None]
            p_a = self._knot_poses[ki, :3, 3]
            p_b = self._knot_poses[ki + 1, :3, 3]
            block = np.tile(np.eye(4), (ti.size, 1, 1))
            block[:, :3, 3] = (1.0 - s) * p_a + s * p_b
            block[:, :3, :3] = self._slerp(ti).as_matrix()
            out[interp] = block
        return out, ok

    def pose_at(self, t: float) -> np.ndarray:
        """Pose at one time.

        Parameters
        ----------
        t : float, seconds

        Returns
        -------
        (4, 4) float ``gripper2base``.

        Raises
        ------
        OutOfSpanError
            ``t`` outside the span, or inside a gap longer than ``max_gap``.
        """
        t = float(t)
        poses, ok = self.poses_at([t])
        if not ok[0]:
            raise OutOfSpanError(self._why_not(t))
        return poses[0]
