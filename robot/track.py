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
    """The robot log's ``gripper2base`` samples: a ``calib.trajectory.Trajectory`` whose gap rule is ``max_gap``.

    Takes ``t`` (n,) seconds and ``gripper2base`` (n, 4, 4) as ``Trajectory`` does;
    ``max_gap`` (seconds, default 0.5) is its ``max_gap_s``, the longest interval
    between two distinct sample times interpolated across (about 60 missed samples
    of a 125 Hz controller; ``math.inf`` disables the check). Adds
    :meth:`pose_at`, which refuses a time without a pose.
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
