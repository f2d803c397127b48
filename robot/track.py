"""The robot log as a :class:`PoseTrack`: ``gripper2base`` samples and the pose at any time inside them.

The interpolation and the gap rule are ``calib.trajectory.Trajectory``'s (linear
translation, ``Slerp`` rotation; no pose strictly inside a gap longer than
``max_gap``, 0.5 s by default). A time outside the samples' span, or inside such
a gap, has no pose: :meth:`PoseTrack.pose_at` says so (:class:`OutOfSpanError`)
instead of guessing.

Rows with equal ``t`` (a stop-and-go log, or a controller that repeats its
last sample) are allowed; the last such row stands for that instant, both when
``t`` is asked for exactly and as the end point of the neighbouring segments.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.trajectory import MAX_GAP_S, Trajectory

__all__ = ["OutOfSpanError", "PoseTrack"]


class OutOfSpanError(HandeyeError):
    """A time outside the samples' span, or inside a gap longer than ``max_gap``."""


class PoseTrack(Trajectory):
    """Timestamped ``gripper2base`` samples with interpolation between them.

    Parameters
    ----------
    t : array_like, (n,) float, seconds
        Sample times, finite and non-decreasing, ``n >= 1``.
    gripper2base : array_like, (n, 4, 4) float
        Gripper (TCP) pose in the robot base frame at each ``t``; translation in metres.
    max_gap : float, seconds, optional
        Longest interval between two consecutive distinct sample times across
        which a pose is interpolated (default ``calib.trajectory.MAX_GAP_S``,
        0.5 s, i.e. about 60 missed samples of a 125 Hz controller).
        ``math.inf`` disables the check.

    Raises
    ------
    HandeyeError
        Wrong shapes, non-finite values, decreasing ``t``, a matrix that is not
        a rigid transform, or ``max_gap <= 0``.
    """

    def __init__(self, t, gripper2base, max_gap: float = MAX_GAP_S):
        super().__init__(t, gripper2base, max_gap_s=max_gap)

    @property
    def max_gap(self) -> float:
        """Longest interval (seconds) interpolated across."""
        return self.max_gap_s

    def __repr__(self) -> str:
        t0, t1 = self.span
        return f"PoseTrack(n={len(self)}, span=({t0:.6f}, {t1:.6f}) s, max_gap={self.max_gap} s)"

    def pose_at(self, t: float):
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
            raise OutOfSpanError(self.why_not(t))
        return poses[0]
