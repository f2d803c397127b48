"""A continuous session of a robot gliding through calib.synthetic's paper walk, for the validation tests.

Tests import it as ``smooth_path`` (tests/ is on the path of every test).
"""

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.calib.synthetic import add_pose_noise, simulate_stream
from irhandeye.calib.transforms import invert


def smooth_path(seed, n=60, knots=12, rot_noise=0.0002, trans_noise=0.0005, late=0.0):
    """A continuous session: the robot glides through ``knots`` stations of calib.synthetic's paper walk
    (spherical in rotation, linear in translation), sampled at ``n`` frames; its poses are read ``late``
    of a knot interval late (a time offset left uncorrected). Returns (t, gripper2base read, cam2marker)."""
    s = simulate_stream(np.random.default_rng(seed), knots, motion="paper", rot_noise=0.0, trans_noise=0.0)
    k = np.arange(knots, dtype=float)
    t = np.linspace(0.0, knots - 1.0, n)

    def at(times):
        Q = np.tile(np.eye(4), (len(times), 1, 1))
        Q[:, :3, :3] = Slerp(k, Rotation.from_matrix(s.gripper2base_true[:, :3, :3]))(times).as_matrix()
        for i in range(3):
            Q[:, i, 3] = np.interp(times, k, s.gripper2base_true[:, i, 3])
        return Q

    Q_true = at(t)
    rng = np.random.default_rng(seed + 1)
    P = add_pose_noise(rng, invert(s.marker2base) @ Q_true @ s.cam2gripper, rot_noise, trans_noise)
    Q = add_pose_noise(rng, at(np.clip(t + late, 0.0, knots - 1.0)), rot_noise, trans_noise)
    return t, Q, P
