"""Where to put the robot next: stations chosen by what they would teach the fused estimate of X.

The fused estimator (``calib.fused``) fits Q_i X = M P_i over all stations
(Q_i = ``gripper2base``, P_i = ``cam2marker``, X = ``cam2gripper``, M =
``marker2base``). Linearised at (X, M), station i adds the Gauss-Newton
information

    H_i = J_i^T W J_i,        J_i = d r_i / d (dX_rot, dX_t, dM_rot, dM_t)   (6, 12)

with ``r_i = (log(R_X^T R_Qi^T R_M R_Pi), R_Qi t_X + t_Qi - R_M t_Pi - t_M)``
(the estimator's residuals; R_X <- R_X exp(dx), R_M <- exp(dm) R_M) and
``W = diag(1/s_R^2 I3, 1/s_t^2 I3)`` the noise model's per-axis scales. The
information of a set of stations is the sum of theirs, and the predicted
covariance of X is the X block of its inverse: what the estimator's
``std_rotation_deg`` and ``std_translation_mm`` report from its noise model
(sqrt of the block traces). A candidate station is then worth what it removes
from that covariance, before the robot goes there.

* :func:`candidate_views` samples camera poses around a start pose: tilts
  about the marker centre (look-at poses keeping the marker centred, over a
  range of distances and rolls about the optical axis) and rotations about the
  camera's and the gripper's own axes. The caller keeps those in view (the
  rig's projection lives in ``vision``; this module imports numpy and scipy
  only) and :func:`within_reach` those the robot may reach.
* :func:`select_stations`: an A-optimal design, greedy (each step the
  candidate that lowers ``(std_rot / target_rot)^2 + (std_t / target_t)^2``
  most) and then swap passes (each chosen station replaced by the candidate
  that lowers the criterion most, until none does).
* :func:`next_station`: the same criterion for one more station after those
  already measured (the guidance of ``calibrate --guide`` and every result).
* :func:`order_stations`: a short path through the chosen stations (greedy
  nearest neighbour from the start, then 2-opt).
* :func:`describe_motion`: a motion in the words an operator follows.

The noise model is the session's (the fused estimate's residuals), with
uniform translation weights: the estimator's fitted weights (variance growing
with the distances) make its std at most slightly lower than predicted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import invert

__all__ = [
    "NoiseModel",
    "DesignTargets",
    "Design",
    "station_information",
    "predicted_std",
    "candidate_views",
    "within_reach",
    "select_stations",
    "next_station",
    "order_stations",
    "describe_motion",
]

#: Metres of TCP travel one radian of reorientation counts as in :func:`order_stations`.
_METRES_PER_RADIAN = 0.2


@dataclass(frozen=True)
class NoiseModel:
    """Per-axis noise of one station's residual of Q_i X = M P_i.

    Attributes
    ----------
    rotation_rad : float
        Standard deviation per axis of the rotation residual, radians.
    translation_m : float
        Standard deviation per axis of the translation residual (base frame), metres.
    """

    rotation_rad: float
    translation_m: float

    def __post_init__(self):
        for name in ("rotation_rad", "translation_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise HandeyeError(f"noise model: {name} expected a positive number, got {v!r}")

    @classmethod
    def from_residuals(cls, residual_rotation_deg: float, residual_translation_mm: float,
                       stations: int | None = None) -> NoiseModel:
        """From a fused estimate's RMS residual norms per station (degrees, mm): per axis, /sqrt(3).

        ``stations`` (the fit's station count n): the residuals of a fit of 12
        parameters to 6 n numbers are smaller than the noise by the degrees of
        freedom, ``sqrt((3n - 6) / (3n))`` per block (as ``calib.fused`` scales them);
        the noise is scaled back up by the inverse.
        """
        try:
            r, t = float(residual_rotation_deg), float(residual_translation_mm)
        except (TypeError, ValueError):
            raise HandeyeError(f"noise model: expected the fused residuals as numbers, got "
                               f"{residual_rotation_deg!r} and {residual_translation_mm!r}") from None
        if not (math.isfinite(r) and r > 0 and math.isfinite(t) and t > 0):
            raise HandeyeError(f"noise model: expected positive fused residuals, got {r!r} deg and {t!r} mm")
        dof = 1.0
        if stations is not None:
            if not (isinstance(stations, int) and stations >= 3):
                raise HandeyeError(f"noise model: expected a station count >= 3, got {stations!r}")
            dof = math.sqrt(stations / (stations - 2.0))
        return cls(dof * math.radians(r) / math.sqrt(3.0), dof * 1e-3 * t / math.sqrt(3.0))


@dataclass(frozen=True)
class DesignTargets:
    """The standard deviations the design aims at; the criterion is the sum of (std / target)^2.

    Defaults: ``calibrate``'s stopping targets (0.05 degrees, 0.5 mm).
    """

    rotation_deg: float = 0.05
    translation_mm: float = 0.5


def station_information(gripper2base, cam2marker, cam2gripper, marker2base, noise: NoiseModel) -> np.ndarray:
    """Gauss-Newton information (n, 12, 12) of each station about (dX_rot, dX_t, dM_rot, dM_t).

    Parameters
    ----------
    gripper2base, cam2marker : (n, 4, 4) float, metres
        Q_i and P_i of the stations (candidates or measured).
    cam2gripper, marker2base : (4, 4) float, metres
        X and M at which the model is linearised.
    noise : NoiseModel

    Returns
    -------
    (n, 12, 12) float: ``J_i^T W J_i`` (rad^-2 and m^-2 blocks).
    """
    Q = np.asarray(gripper2base, dtype=float).reshape(-1, 4, 4)
    P = np.asarray(cam2marker, dtype=float).reshape(-1, 4, 4)
    X = np.asarray(cam2gripper, dtype=float)
    M = np.asarray(marker2base, dtype=float)
    if len(Q) != len(P):
        raise HandeyeError(f"stations: expected as many gripper2base as cam2marker, got {len(Q)} and {len(P)}")
    n = len(Q)
    RQX = Q[:, :3, :3] @ X[:3, :3]
    y = P[:, :3, 3] @ M[:3, :3].T  # R_M t_P
    J = np.zeros((n, 6, 12))
    J[:, 0:3, 0:3] = -np.eye(3)
    J[:, 0:3, 6:9] = np.swapaxes(RQX, 1, 2)
    J[:, 3:6, 3:6] = Q[:, :3, :3]
    J[:, 3, 7], J[:, 3, 8] = -y[:, 2], y[:, 1]  # d(-exp(dm) y) / d dm = [y]x
    J[:, 4, 6], J[:, 4, 8] = y[:, 2], -y[:, 0]
    J[:, 5, 6], J[:, 5, 7] = -y[:, 1], y[:, 0]
    J[:, 3:6, 9:12] = -np.eye(3)
    w = np.r_[np.full(3, noise.rotation_rad ** -2), np.full(3, noise.translation_m ** -2)]
    return np.einsum("nji,njk->nik", J, J * w[None, :, None])


def _x_block_traces(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Traces of the X rotation (rad^2) and translation (m^2) blocks of inv(H), for (..., 12, 12)."""
    C = np.linalg.inv(H)
    return (np.trace(C[..., 0:3, 0:3], axis1=-2, axis2=-1), np.trace(C[..., 3:6, 3:6], axis1=-2, axis2=-1))


def predicted_std(information) -> tuple[float, float]:
    """Predicted (std_rotation_deg, std_translation_mm) of X from a total information (12, 12).

    The same figures ``calib.fused`` reports from its noise model: sqrt of the
    traces of the X blocks of the inverse. ``inf`` where the stations do not
    determine X.
    """
    H = np.asarray(information, dtype=float)
    if H.shape != (12, 12):
        raise HandeyeError(f"information: expected a (12, 12) matrix, got shape {H.shape}")
    if np.linalg.cond(H) > 1e14:
        return math.inf, math.inf
    vr, vt = _x_block_traces(H)
    return float(np.degrees(np.sqrt(max(vr, 0.0)))), float(1e3 * np.sqrt(max(vt, 0.0)))


def _criterion(H: np.ndarray, targets: DesignTargets) -> np.ndarray:
    vr, vt = _x_block_traces(H)
    return vr / math.radians(targets.rotation_deg) ** 2 + vt / (1e-3 * targets.translation_mm) ** 2


def _prior(information: np.ndarray) -> np.ndarray:
    """A vanishing ridge that makes a sum of too few stations invertible (1e-9 of the mean diagonal)."""
    d = np.mean(np.diagonal(information, axis1=-2, axis2=-1).reshape(-1, 12), axis=0)
    return np.diag(1e-9 * np.maximum(d, 1e-300))


# --------------------------------------------------------------------------- candidates


def _look_at_frame(direction: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) whose z axis is ``-direction`` and whose x axis is nearest ``x_hint``."""
    z = -direction / np.linalg.norm(direction)
    x = x_hint - (x_hint @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def candidate_views(start_cam2marker, target, cam2gripper, *, rng, n_look_at: int = 1500,
                    max_tilt_deg: float = 35.0, distance_scale=(0.75, 1.3), rig_centre=(0.0, 0.0, 0.0),
                    axis_angles_deg=(5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0)) -> np.ndarray:
    """Camera poses (k, 4, 4) ``cam2marker`` around a start pose, for the design to choose from.

    * ``n_look_at`` look-at poses: the rig's centre (``rig_centre``, in the
      camera frame: half the baseline for a stereo rig) on a sphere about
      ``target`` (the marker's centre), the viewing direction tilted from the
      start's by an angle uniform in [0, ``max_tilt_deg``] about a random axis,
      the distance the start's times a factor uniform in ``distance_scale``,
      the roll about the optical axis uniform within +-``max_tilt_deg`` of the
      start's. The marker stays centred in the view.
    * Rotations by +-``axis_angles_deg`` about each axis of the camera (about
      its centre) and of the gripper (about the TCP, X = ``cam2gripper``), from
      the start: the motions of a fixed pattern.

    Parameters
    ----------
    start_cam2marker : (4, 4) float, metres
    target : (3,) float, metres, marker frame
    cam2gripper : (4, 4) float, metres
    rng : numpy Generator
    """
    P0 = np.asarray(start_cam2marker, dtype=float)
    c = np.asarray(target, dtype=float).reshape(3)
    X = np.asarray(cam2gripper, dtype=float)
    off = np.asarray(rig_centre, dtype=float).reshape(3)
    centre0 = P0[:3, :3] @ off + P0[:3, 3]
    u0 = centre0 - c
    d0 = float(np.linalg.norm(u0))
    if d0 < 1e-6:
        raise HandeyeError("candidate views: the start camera sits on the marker centre")
    u0 = u0 / d0
    L0 = _look_at_frame(u0, P0[:3, 0])  # the start's roll: the middle of the sampled rolls
    out = []
    amax = math.radians(max_tilt_deg)
    k = int(n_look_at)
    if k > 0:
        axes = rng.standard_normal((k, 3))
        axes -= (axes @ u0)[:, None] * u0
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        theta = rng.uniform(0.0, amax, k)
        orbit = Rotation.from_rotvec(axes * theta[:, None]).as_matrix()  # (k, 3, 3)
        roll = Rotation.from_rotvec(np.outer(rng.uniform(-amax, amax, k), [0.0, 0.0, 1.0])).as_matrix()
        dist = d0 * rng.uniform(distance_scale[0], distance_scale[1], k)
        R = orbit @ L0 @ roll
        u = orbit @ u0
        T = np.tile(np.eye(4), (k, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = c + dist[:, None] * u - R @ off
        out.append(T)
    ang = np.radians(np.asarray(axis_angles_deg, dtype=float))
    rv = (np.r_[ang, -ang][:, None, None] * np.eye(3)[None]).reshape(-1, 3)  # +-angle about x, y, z
    Rk = Rotation.from_rotvec(rv).as_matrix()
    about_cam = np.tile(np.eye(4), (len(rv), 1, 1))
    about_cam[:, :3, :3] = Rk
    about_cam[:, :3, 3] = off - Rk @ off  # about the rig's centre
    out.append(P0 @ about_cam)
    about_tcp = np.tile(np.eye(4), (len(rv), 1, 1))
    about_tcp[:, :3, :3] = Rk
    out.append(P0 @ invert(X) @ about_tcp @ X)  # Q0 Rk X = M P0 inv(X) Rk X
    return np.concatenate(out)


def within_reach(gripper2base, start_gripper2base, reach_m: float, max_tilt_deg: float) -> np.ndarray:
    """(n,) bool: gripper poses within ``reach_m`` of the start's position and ``max_tilt_deg`` of its orientation."""
    Q = np.asarray(gripper2base, dtype=float).reshape(-1, 4, 4)
    Q0 = np.asarray(start_gripper2base, dtype=float)
    d = np.linalg.norm(Q[:, :3, 3] - Q0[:3, 3], axis=1)
    rel = np.swapaxes(Q[:, :3, :3], 1, 2) @ Q0[:3, :3]
    ang = np.degrees(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=1))
    return (d <= reach_m) & (ang <= max_tilt_deg + 1e-9)


# --------------------------------------------------------------------------- design


@dataclass(frozen=True)
class Design:
    """Stations chosen by :func:`select_stations`.

    Attributes
    ----------
    indices : (n,) int
        Chosen candidates, in the order chosen.
    std_rotation_deg, std_translation_mm : float
        Predicted std of X from the chosen stations (and the prior information).
    """

    indices: np.ndarray
    std_rotation_deg: float
    std_translation_mm: float


def select_stations(information, n: int, *, prior=None, targets: DesignTargets | None = None,
                    swap_passes: int = 3) -> Design:
    """Choose ``n`` of the candidates together: A-optimal on the predicted covariance of X.

    Greedy (each step the candidate whose information lowers
    ``(std_rot / target_rot)^2 + (std_t / target_t)^2`` most), then up to
    ``swap_passes`` passes replacing each chosen station by the best other
    candidate while that lowers the criterion. Candidates are used at most once.

    Parameters
    ----------
    information : (k, 12, 12) float
        :func:`station_information` of the candidates.
    n : int
        Stations to choose, 3 <= n <= k.
    prior : (12, 12) float, optional
        Information already held (stations measured before); default a
        vanishing ridge.
    """
    info = np.asarray(information, dtype=float)
    if info.ndim != 3 or info.shape[1:] != (12, 12):
        raise HandeyeError(f"information: expected (k, 12, 12), got shape {info.shape}")
    k = len(info)
    if not 1 <= n <= k:
        raise HandeyeError(f"stations: expected between 1 and the {k} candidates, got {n}")
    targets = targets or DesignTargets()
    H0 = _prior(info) if prior is None else np.asarray(prior, dtype=float) + _prior(info)
    chosen: list[int] = []
    free = np.ones(k, dtype=bool)
    H = H0.copy()
    for _ in range(n):
        f = np.full(k, np.inf)
        f[free] = _criterion(H + info[free], targets)
        best = int(np.argmin(f))
        chosen.append(best)
        free[best] = False
        H = H + info[best]
    current = float(_criterion(H, targets))
    for _ in range(int(swap_passes)):
        improved = False
        for slot in range(n):
            base = H - info[chosen[slot]]
            f = np.full(k, np.inf)
            f[free] = _criterion(base + info[free], targets)
            best = int(np.argmin(f))
            if f[best] < current * (1.0 - 1e-9):
                free[chosen[slot]] = True
                free[best] = False
                chosen[slot] = best
                H = base + info[best]
                current = float(f[best])
                improved = True
        if not improved:
            break
    std_r, std_t = predicted_std(H)
    return Design(np.asarray(chosen, dtype=int), std_r, std_t)


def next_station(information, measured_information, *, targets: DesignTargets | None = None) -> tuple[int, float, float]:
    """The one candidate that lowers the predicted covariance of X most after the stations measured.

    Parameters
    ----------
    information : (k, 12, 12) float
        Candidates' information.
    measured_information : (12, 12) float
        Sum of the measured stations' information.

    Returns
    -------
    (index, std_rotation_deg, std_translation_mm) after it.
    """
    d = select_stations(information, 1, prior=measured_information, targets=targets, swap_passes=0)
    return int(d.indices[0]), d.std_rotation_deg, d.std_translation_mm


def _pose_distance(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Path length proxy between gripper poses (..., 4, 4): metres plus 0.2 m per radian."""
    dt = np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1)
    rel = np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]
    ang = np.linalg.norm(Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec(), axis=1).reshape(dt.shape)
    return dt + _METRES_PER_RADIAN * ang


def order_stations(gripper2base, start_gripper2base) -> np.ndarray:
    """A short open path from the start through every pose: greedy nearest neighbour, then 2-opt.

    Distances are the TCP travel plus 0.2 m per radian of reorientation.
    Returns the order (n,) int.
    """
    Q = np.asarray(gripper2base, dtype=float).reshape(-1, 4, 4)
    n = len(Q)
    if n == 0:
        return np.zeros(0, dtype=int)
    allp = np.concatenate([np.asarray(start_gripper2base, dtype=float)[None], Q])
    D = _pose_distance(allp[:, None], allp[None, :])  # node 0 is the start
    route = [0]
    left = set(range(1, n + 1))
    while left:
        last = route[-1]
        nxt = min(left, key=lambda j: D[last, j])
        route.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:  # 2-opt on the open path; the start stays first
        improved = False
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                a, b, c = route[i - 1], route[i], route[j]
                e = route[j + 1] if j < n else None  # the open end: nothing after the last station
                old = D[a, b] + (D[c, e] if e is not None else 0.0)
                new = D[a, c] + (D[b, e] if e is not None else 0.0)
                if new < old - 1e-12:
                    route[i:j + 1] = route[i:j + 1][::-1]
                    improved = True
    return np.asarray(route[1:], dtype=int) - 1


_AXIS_NAMES = ("x", "y", "z")


def describe_motion(from_gripper2base, to_gripper2base) -> str:
    """The motion from one gripper pose to the next in an operator's words.

    The rotation in the gripper's frame (``inv(R_from) R_to``): "tilt 25 deg
    about the gripper's x axis" (x and y), "roll" (z), or "turn" about a
    named axis when no gripper axis is within about 25 degrees of it; then
    the TCP's move in the base frame.
    """
    A = np.asarray(from_gripper2base, dtype=float)
    B = np.asarray(to_gripper2base, dtype=float)
    rv = Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).as_rotvec()
    ang = float(np.degrees(np.linalg.norm(rv)))
    parts = []
    if ang >= 0.5:
        axis = rv / np.linalg.norm(rv)
        k = int(np.argmax(np.abs(axis)))
        if abs(axis[k]) >= 0.9:
            sign = "" if axis[k] > 0 else "-"
            verb = "roll" if k == 2 else "tilt"
            parts.append(f"{verb} {ang:.0f} deg about the gripper's {sign}{_AXIS_NAMES[k]} axis")
        else:
            parts.append(f"turn {ang:.0f} deg about the gripper axis ({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f})")
    move = B[:3, 3] - A[:3, 3]
    dist = float(1e3 * np.linalg.norm(move))
    if dist >= 1.0:
        comps = ", ".join(f"{'+' if v >= 0 else '-'}{_AXIS_NAMES[i]} {abs(v) * 1e3:.0f}" for i, v in enumerate(move)
                          if abs(v) * 1e3 >= 1.0)
        parts.append(f"move the TCP {dist:.0f} mm (base {comps} mm)")
    if not parts:
        return "stay: no motion is predicted to help"
    return " and ".join(parts) + ", keep the marker in view"
