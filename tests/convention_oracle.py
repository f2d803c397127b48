"""What files of another convention hold, written independently of ``calib.conventions``.

The conventions tests and ``benchmarks/bench_conventions.py`` check the product's reading of
pose files against these: they do not use the product's own inverse readings
(``estimator_inputs``, ``_reordered``), which are what they check. Tests import it as
``convention_oracle``, the benchmark as ``tests.convention_oracle``.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.calib.transforms import invert


def noisy(rng, poses, rot_deg=0.1, trans_m=1e-3, frame="src"):
    """Gaussian pose noise per axis (degrees, metres), in the pose's own frame ("src") or the base ("dst")."""
    n = len(poses)
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * rot_deg)).as_matrix()
    D[:, :3, 3] = rng.normal(size=(n, 3)) * trans_m
    return poses @ D if frame == "src" else D @ poses


def quaternions_rolled(T, k=1):
    """The poses as a header-less file of another quaternion order reads them: q's numbers rolled by k."""
    out = T.copy()
    out[:, :3, :3] = Rotation.from_quat(np.roll(Rotation.from_matrix(T[:, :3, :3]).as_quat(), k, axis=1)).as_matrix()
    return out


def as_files(P, Q, truth: dict):
    """The poses as files holding ``truth`` (a Reading's fields, and ``camera_quaternions`` /
    ``robot_quaternions`` "wxyz": scalar-first numbers read scalar-last) have them."""
    P, Q = P.copy(), Q.copy()
    if truth.get("camera_poses") == "marker2cam":
        P = invert(P)
    if truth.get("robot_poses") == "base2gripper":
        Q = invert(Q)
    if truth.get("camera_units") == "mm":
        P[:, :3, 3] *= 1e3
    if truth.get("robot_units") == "mm":
        Q[:, :3, 3] *= 1e3
    if truth.get("camera_quaternions") == "wxyz":
        P = quaternions_rolled(P, 1)
    if truth.get("robot_quaternions") == "wxyz":
        Q = quaternions_rolled(Q, 1)
    return P, Q
