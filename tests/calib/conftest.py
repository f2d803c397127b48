"""Seeded synthetic stations for the calibration tests.

Ground truth: Q_i X = M P_i with Q = gripper2base, X = cam2gripper,
M = marker2base, P = cam2marker, so P_i = inv(M) Q_i X.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf


def random_rotation(rng, scale=None):
    """A random rotation; uniform on SO(3), or a rotation vector ~ N(0, scale^2) per axis."""
    if scale is None:
        return Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return Rotation.from_rotvec(rng.normal(0.0, scale, 3)).as_matrix()


def true_setup(rng):
    """(cam2gripper, marker2base) of a plausible rig: camera ~10 cm off the flange, marker ~0.8 m away."""
    X = tf.make_transform(random_rotation(rng), rng.uniform(-0.1, 0.1, 3))
    M = tf.make_transform(random_rotation(rng), rng.uniform(-0.3, 0.3, 3) + [0.8, 0.0, 0.0])
    return X, M


def noisy(rng, T, rot_noise, trans_noise):
    """Uniform relative noise on the rotation matrix (re-orthonormalised) and the translation."""
    if rot_noise == 0 and trans_noise == 0:
        return T.copy()
    R = T[:3, :3] * (1.0 + rng.uniform(-rot_noise, rot_noise, (3, 3)))
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    t = T[:3, 3] * (1.0 + rng.uniform(-trans_noise, trans_noise, 3))
    return tf.make_transform(R, t)


def make_stream(rng, n, *, motion="random", rot_step=0.15, trans_step=0.03,
                rot_noise=0.0, trans_noise=0.0, X=None, M=None):
    """n stations of a random walk of the gripper.

    motion: "random" (rotation steps about random axes, translation steps),
    "translation" (no rotation at all), "one-axis" (rotations about one fixed
    gripper axis), "still" (the robot does not move).
    Returns dict with Q (n,4,4) gripper2base, P (n,4,4) cam2marker (noisy),
    Q_true, P_true, X, M.
    """
    if X is None or M is None:
        X, M = true_setup(rng)
    q = tf.make_transform(random_rotation(rng, 0.3), [0.4, 0.0, 0.3])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    Qs = []
    for _ in range(n):
        Qs.append(q)
        if motion == "random":
            step = tf.make_transform(random_rotation(rng, rot_step), rng.normal(0, trans_step, 3))
        elif motion == "translation":
            step = tf.make_transform(np.eye(3), rng.normal(0, trans_step, 3))
        elif motion == "one-axis":
            ang = rng.normal(0, rot_step * 2)
            step = tf.make_transform(Rotation.from_rotvec(ang * axis).as_matrix(),
                                     rng.normal(0, trans_step, 3))
        elif motion == "still":
            step = np.eye(4)
        else:
            raise ValueError(motion)
        q = q @ step
    Q_true = np.stack(Qs)
    P_true = tf.invert(M)[None] @ Q_true @ X[None]
    Q = np.stack([noisy(rng, T, rot_noise, trans_noise) for T in Q_true])
    P = np.stack([noisy(rng, T, rot_noise, trans_noise) for T in P_true])
    return {"Q": Q, "P": P, "Q_true": Q_true, "P_true": P_true, "X": X, "M": M}


def all_pair_motions(Q, P):
    """Motions A, B over all station pairs i < j (the set OpenCV forms)."""
    n = len(Q)
    i, j = np.triu_indices(n, 1)
    return tf.motion(Q[i], Q[j]), tf.motion(P[i], P[j])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
