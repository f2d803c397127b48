"""The robot's trajectory: ``gripper2base`` samples, and the pose and velocity at any time between them.

The one interpolator of the package (pairing frames with the robot log, the
time-offset estimate, the renderer's frame poses). Between two samples the pose
is interpolated linearly in translation and along the geodesic in rotation
(``scipy.spatial.transform.Slerp``), the rule ``robot.csv`` prescribes (session
format, "robot.csv"). Of a run of rows with equal ``t`` (a stop-and-go log, or a
controller that repeats its last sample) the last one stands for that instant,
both when ``t`` is asked for exactly and as the end of the neighbouring
segments.

The gap rule, one threshold ``max_gap_s`` (default :data:`MAX_GAP_S`):

* a time has a **pose** when it lies inside the samples' span and not strictly
  inside a gap between two samples longer than ``max_gap_s`` (a time at a
  sample always has its pose, bit for bit);
* a time has a **velocity** when the segment ``[t_k, t_k+1)`` it falls in is no
  longer than ``max_gap_s``: the velocity is that segment's (constant between two
  samples, as the interpolation is).

Pairing uses the default, 0.5 s (about 60 missed samples of a 125 Hz
controller: ``replay`` and ``solve`` refuse to interpolate across more). The
time-offset estimate asks the velocity, and a segment long enough to hide the
motion gives a wrong one: it passes its own, tighter threshold
(``calib.time_offset.TimeOffsetConfig.max_sample_gap_s``, 0.12 s). The renderer,
which makes the truth rather than reading a log, passes ``math.inf``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import as_transform

__all__ = ["MAX_GAP_S", "Trajectory"]

#: Longest interval (seconds) between two robot samples across which a pose is interpolated.
MAX_GAP_S = 0.5


class Trajectory:
    """Timestamped ``gripper2base`` samples with the pose and velocity at any time between them.

    Parameters
    ----------
    t : array_like, (n,) float, seconds
        Sample times, finite and non-decreasing, ``n >= 1``.
    gripper2base : array_like, (n, 4, 4) float
        Gripper (TCP) pose in the robot base frame at each ``t``; translation in metres.
    max_gap_s : float, seconds, optional
        The gap rule's threshold (see the module docstring); ``math.inf`` disables it.

    Raises
    ------
    HandeyeError
        Wrong shapes, non-finite values, decreasing ``t``, a matrix that is not a rigid
        transform, or ``max_gap_s <= 0``.
    """

    def __init__(self, t, gripper2base, max_gap_s: float = MAX_GAP_S):
        t = np.array(t, dtype=float)
        if t.ndim != 1 or t.size < 1:
            raise HandeyeError(f"robot_t: expected shape (n,) with n >= 1, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise HandeyeError("robot_t: non-finite values")
        if np.any(np.diff(t) < 0):
            k = int(np.flatnonzero(np.diff(t) < 0)[0])
            raise HandeyeError(f"robot_t: expected non-decreasing times, t[{k + 1}]={float(t[k + 1])!r} < "
                               f"t[{k}]={float(t[k])!r}")
        poses = np.asarray(gripper2base, dtype=float)
        if poses.shape != (t.size, 4, 4):
            raise HandeyeError(f"gripper2base: expected shape ({t.size}, 4, 4), got {poses.shape}")
        poses = as_transform(poses, "gripper2base")
        max_gap_s = float(max_gap_s)
        if not max_gap_s > 0:
            raise HandeyeError(f"max_gap_s: expected a positive number of seconds, got {max_gap_s!r}")
        self._t = t
        self._poses = poses
        self._max_gap = max_gap_s
        # knots: one per distinct time, the last row of each run of equal times
        last = np.append(t[1:] != t[:-1], True)
        self._kt = t[last]
        self._kposes = poses[last]
        self._kp = self._kposes[:, :3, 3]
        if self._kt.size >= 2:
            rot = Rotation.from_matrix(self._kposes[:, :3, :3])
            self._slerp = Slerp(self._kt, rot)
            self._dt = np.diff(self._kt)
            self._omega = (rot[:-1].inv() * rot[1:]).as_rotvec() / self._dt[:, None]
            self._v = np.diff(self._kp, axis=0) / self._dt[:, None]
        else:
            self._slerp = None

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
    def knot_t(self) -> np.ndarray:
        """(k,) float, seconds: the distinct sample times (read-only)."""
        view = self._kt.view()
        view.flags.writeable = False
        return view

    @property
    def max_gap_s(self) -> float:
        """The gap rule's threshold, seconds."""
        return self._max_gap

    @property
    def span(self) -> tuple[float, float]:
        """``(t0, t1)``: first and last sample time, seconds."""
        return float(self._t[0]), float(self._t[-1])

    def __len__(self) -> int:
        return int(self._t.size)

    # ----------------------------------------------------------- the gap rule
    def _locate(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knot index k with knot_t[k] <= t (clipped), exact-hit mask and the pose rule's ok mask."""
        kt = self._kt
        k = np.clip(np.searchsorted(kt, ts, side="right") - 1, 0, kt.size - 1)
        inside = (ts >= kt[0]) & (ts <= kt[-1]) & np.isfinite(ts)
        exact = inside & (kt[k] == ts)
        nxt = np.minimum(k + 1, kt.size - 1)
        ok = inside & (exact | ((kt[nxt] - kt[k]) <= self._max_gap))
        return k, exact, ok

    def segment(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """Segment index (m,) int of each time and the velocity rule's ``ok`` (m,) bool.

        ``ok``: inside the span, in a segment ``[t_k, t_k+1)`` (the last one closed) no
        longer than ``max_gap_s``.
        """
        ts = np.asarray(ts, dtype=float)
        if self._slerp is None:
            return np.zeros(ts.shape, dtype=int), np.zeros(ts.shape, dtype=bool)
        kt = self._kt
        k = np.clip(np.searchsorted(kt, ts, side="right") - 1, 0, kt.size - 2)
        ok = (ts >= kt[0]) & (ts <= kt[-1]) & (self._dt[k] <= self._max_gap)
        return k, ok

    def why_not(self, t: float) -> str:
        """Why time ``t`` has no pose (the gap rule in words), '' if it has one."""
        t = float(t)
        t0, t1 = self.span
        if not math.isfinite(t):
            return f"t={t!r} is not a finite time"
        if t < t0 or t > t1:
            return f"t={t:.6f} s is outside the robot samples' span [{t0:.6f}, {t1:.6f}] s"
        k, _, ok = self._locate(np.array([t]))
        if ok[0]:
            return ""
        kt, k = self._kt, int(k[0])
        return (f"t={t:.6f} s lies in a gap of {kt[k + 1] - kt[k]:.3f} s between robot samples "
                f"at {kt[k]:.6f} and {kt[k + 1]:.6f} s (longer than max_gap={self._max_gap} s)")

    # ----------------------------------------------------------- interpolation
    def _translations(self, ts: np.ndarray) -> np.ndarray:
        """Linear interpolation of the knot positions at times inside the span, (m, 3)."""
        return np.stack([np.interp(ts, self._kt, self._kp[:, j]) for j in range(3)], axis=1)

    def poses_at(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """Poses at many times.

        Parameters
        ----------
        ts : array_like, (m,) float, seconds

        Returns
        -------
        gripper2base : (m, 4, 4) float
            Interpolated poses (a sample's own row at its time); rows that are not ``ok`` are NaN.
        ok : (m,) bool
            The pose rule: False outside the span or strictly inside a gap longer than ``max_gap_s``.
        """
        ts = np.array(ts, dtype=float).reshape(-1)
        out = np.full((ts.size, 4, 4), np.nan)
        if ts.size == 0:
            return out, np.zeros(0, dtype=bool)
        k, exact, ok = self._locate(ts)
        out[exact] = self._kposes[k[exact]]
        interp = ok & ~exact
        if np.any(interp):
            ti = ts[interp]
            block = np.tile(np.eye(4), (ti.size, 1, 1))
            block[:, :3, 3] = self._translations(ti)
            block[:, :3, :3] = self._slerp(ti).as_matrix()
            out[interp] = block
        return out, ok

    def rotations_at(self, ts) -> Rotation:
        """Interpolated rotations (``Slerp``) at times clipped to the span (at least 2 distinct samples)."""
        return self._slerp(np.clip(np.asarray(ts, dtype=float), self._kt[0], self._kt[-1]))

    def at(self, ts):
        """Poses and velocities at times ``ts`` (m,), for estimators that differentiate along the path.

        Returns
        -------
        R (m, 3, 3), p (m, 3) metres, omega (m, 3) rad/s (body: ``dR/dt = R [omega]x``),
        v (m, 3) m/s (base frame), ok (m,) bool (the velocity rule). Rows that are not
        ``ok`` hold the values at the time clipped to the span (meaningless).
        """
        ts = np.asarray(ts, dtype=float)
        k, ok = self.segment(ts)
        tc = np.clip(ts, self._kt[0], self._kt[-1])
        return self._slerp(tc).as_matrix(), self._translations(tc), self._omega[k], self._v[k], ok
