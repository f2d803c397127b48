"""Dry runs without a robot: a trajectory that stops at each station of a stop-and-go log.

Served by ``handeye robot-sim --trajectory`` or replayed with ``sim://``, it
drives ``handeye record --mode stopgo`` over a session's image sequence, one
frame per station, in order (README, "Dry run").
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.calib.errors import HandeyeError

__all__ = ["hold_trajectory", "write_hold_trajectory"]


def hold_trajectory(robot_csv, *, rate: float = 125.0, first_hold: float = 1.0, hold: float = 0.5,
                    move: float = 0.06, t0: float = 100.0):
    """A robot path that stands still at each station of a stop-and-go ``robot.csv``.

    Station k's pose is held exactly (the pose vector unchanged) for ``hold``
    seconds (``first_hold`` for the first), then the arm moves to station k + 1
    in ``move`` seconds (linear translation, slerp rotation). Served by
    ``handeye robot-sim`` or replayed with ``sim://``, it drives ``handeye
    record --mode stopgo`` over the session's image sequence, one frame per
    station, in order.

    Returns
    -------
    t : (n,) float, seconds, ``t0 + k / rate``
    pose_vectors : (n, 6) float, UR pose vectors (metres, rotation vector in radians)
    """
    from irhandeye.robot.replay import read_robot_csv

    vec = read_robot_csv(robot_csv).pose_vectors
    rows = []
    for k, v in enumerate(vec):
        rows += [v] * max(1, int(round((first_hold if k == 0 else hold) * rate)))
        if k + 1 < len(vec):
            n_move = int(round(move * rate))
            w = np.arange(1, n_move + 1) / (n_move + 1)
            rv = Slerp([0.0, 1.0], Rotation.from_rotvec(np.stack([v[3:], vec[k + 1][3:]])))(w).as_rotvec()
            for j in range(n_move):
                rows.append(np.concatenate([(1 - w[j]) * v[:3] + w[j] * vec[k + 1][:3], rv[j]]))
    rows = np.array(rows)
    return t0 + np.arange(len(rows)) / float(rate), rows


def write_hold_trajectory(robot_csv, out_csv, **kwargs) -> None:
    """Write :func:`hold_trajectory` of ``robot_csv`` as a ``robot.csv`` file ``out_csv``."""
    from irhandeye.formats.robot_csv import write_robot_csv

    t, vec = hold_trajectory(robot_csv, **kwargs)
    write_robot_csv(out_csv, t, pose_vectors=vec)
