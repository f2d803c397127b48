"""What the pose files mean, checked against the data: directions, units and the setup.

Users bring poses from elsewhere, and two conventions are easy to get wrong:
the direction of each pose (OpenCV's ``target2cam`` is ``marker2cam``, the
inverse of our P_i = ``cam2marker``; some robots log ``base2gripper``) and the
unit of the translations (metres or millimetres). :class:`Reading` is what the
user says the files hold; :func:`estimator_inputs` turns the files' poses into
the estimator's P_i, Q_i under a reading (eye-to-hand, the estimator's X, M are
then ``marker2gripper``, ``cam2base``). :func:`check_reading` tries every reading on
the stations at hand and says whether the stated one is contradicted.

Setups
------
Eye-in-hand (the camera rides on the gripper, the marker is static)::

    Q_i X = M P_i,    Q_i = gripper2base, P_i = cam2marker, X = cam2gripper, M = marker2base.

Eye-to-hand (the camera is static, the marker rides on the gripper)::

    Q_i Z = Y inv(P_i),    Y = cam2base, Z = marker2gripper,

which is the eye-in-hand problem with ``inv(P_i)`` (``marker2cam``) as the
camera pose: X' = Z = ``marker2gripper``, M' = Y = ``cam2base``. The same
fused estimator, uncertainty and outlier handling then serve both.

What the data can tell
----------------------
* Rotation consistency (``R_Qi R_X = R_M R_Pi`` after a fit of R_X, R_M) tells
  the directions apart; it does not depend on the units. Translation
  consistency (``R_Qi t_X + t_Qi = R_M t_Pi + t_M`` after a fit of t_X, t_M)
  tells the *ratio* of the two files' units; it cannot tell "both in mm" from
  "both in m" (the relation is homogeneous in the translations): that is what
  the plausibility of X's translation (``max_offset_m``) is for.
* Metre files read as millimetres (both) fit exactly as well: every length
  is 1000 times too short. Where both unknowns then come out implausibly
  short (:data:`TINY_OFFSET_M`), a note says so; it is not refused, since a
  tool frame taught at the camera and a user frame taught at the marker
  would give such numbers too.
* The relation is symmetric under ``(Q, P, X, M) -> (inv Q, inv P, M, X)``:
  inverting *both* files fits exactly as well, with X and M exchanged; and a
  wrong camera direction fits as well fixed by inverting the robot poses
  instead (again with X and M exchanged), or, for the camera, by the other
  setup. No data can tell these apart. The check proposes the reading that
  changes fewest options and, among equals, whose X is the nearer to the
  flange (the camera or marker rides on the gripper; the other unknown is
  across the cell), and gives the alternative beside it.
* The noise levels are estimated from the data themselves. Rotation: the
  rotation angle of A = inv(Q_i) Q_j equals that of B = inv(P_i) P_j under
  every reading (an inverse or a conjugate has the same angle), so the robust
  spread of their differences over the motion pairs is the rotation noise,
  whatever the directions; with isotropic noise a consistent reading's
  per-station residual RMS is sqrt(3/2) times it. Translation: a fit with a
  free ratio between the two files' units (one unknown more than any reading
  has) leaves the residual of the noise alone, whatever the units; its ratio
  is ``ConventionCheck.unit_ratio``. (The screw pitch, the other invariant of
  AX = XB, is no use here: a camera that orbits a marker it looks at makes
  motions of almost no pitch.)

Decision rule: a reading is *consistent* when its robust RMS residuals, in
rotation and in translation, are within ``ConventionConfig.consistent_factor``
times the predicted noise levels. The stated reading is refused only when it
is not consistent, another reading is consistent and plausible, and that one
fits at least ``ConventionConfig.min_factor`` times better. A consistent
stated reading whose camera transform (X eye-in-hand, ``cam2base``
eye-to-hand) is longer than ``max_offset_m`` is refused with a line naming
``--units``. Data that do not rotate enough to tell directions apart are
never refused here (the estimator says why it cannot determine X); where the
fused estimator does determine X under the stated reading, the readings are
always judged, and the offset bound applies to that estimate's translation.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.setups import SETUPS

import itertools
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.calib.model import (MAD_TO_STD, closed_form_rotations, inverse_pose_covariance, robust_sigma,
                                   rotation_spread, rotation_sums)
from irhandeye.calib.transforms import as_transform, invert, project_to_rotation

__all__ = [
    "estimator_covariances",
    "CAMERA_POSES",
    "ROBOT_POSES",
    "UNITS",
    "MAX_OFFSET_M",
    "TINY_OFFSET_M",
    "Reading",
    "ReadingFit",
    "ConventionConfig",
    "ConventionCheck",
    "Refusal",
    "Note",
    "QuaternionOrderCheck",
    "estimator_inputs",
    "camera_offset_m",
    "check_reading",
    "check_quaternion_order",
]

#: ``--camera-poses`` values: what a camera pose in the file is (the first is the default).
CAMERA_POSES = ("cam2marker", "marker2cam")
#: ``--robot-poses`` values: what a robot pose in the file is (the first is the default).
ROBOT_POSES = ("gripper2base", "base2gripper")
#: Translation units of a file (``--units``, ``--camera-units``, ``--robot-units``).
UNITS = ("m", "mm")
#: Default ``--max-offset-m`` per setup: the camera's distance from the gripper (eye-in-hand,
#: a camera on a flange is within an arm's reach of it) or from the base (eye-to-hand, a
#: tracker across a robot cell).
MAX_OFFSET_M = {"eye-in-hand": 2.0, "eye-to-hand": 10.0}
#: Both unknowns' translations below these (metres: the one on the gripper, the one across the cell)
#: read as millimetres look like metre files: a camera within 2 mm of the flange *and* a marker (or a
#: static camera) within 2 cm of the robot's base is no rig, while metres read as millimetres shrink
#: every length 1000 times (a 0.1 m offset to 0.1 mm, a marker 0.6 m away to 0.6 mm).
TINY_OFFSET_M = (0.002, 0.02)

_SCALE = {"m": 1.0, "mm": 1e-3}


@dataclass(frozen=True)
class Reading:
    """What the user says the pose files hold.

    Attributes
    ----------
    camera_poses : str
        ``"cam2marker"`` (default; P_i, the camera pose in the marker frame) or ``"marker2cam"``
        (OpenCV's ``target2cam``).
    robot_poses : str
        ``"gripper2base"`` (default; the TCP pose) or ``"base2gripper"``.
    camera_units, robot_units : str
        ``"m"`` (default) or ``"mm"``: the unit of each file's translations.
    setup : str
        ``"eye-in-hand"`` (default) or ``"eye-to-hand"``.
    """

    camera_poses: str = "cam2marker"
    robot_poses: str = "gripper2base"
    camera_units: str = "m"
    robot_units: str = "m"
    setup: str = "eye-in-hand"

    def __post_init__(self):
        for name, allowed in (("camera_poses", CAMERA_POSES), ("robot_poses", ROBOT_POSES),
                              ("camera_units", UNITS), ("robot_units", UNITS), ("setup", SETUPS)):
            value = getattr(self, name)
            if value not in allowed:
                option = "--" + name.replace("_", "-")
                raise HandeyeError(f"{option}: expected one of {', '.join(allowed)}, got {value!r}")

    @property
    def camera_inverted(self) -> bool:
        """The estimator's camera pose is the inverse of the file's (see :func:`estimator_inputs`)."""
        return (self.camera_poses == "marker2cam") != (self.setup == "eye-to-hand")

    @property
    def robot_inverted(self) -> bool:
        return self.robot_poses == "base2gripper"


def _stack(a, name: str) -> np.ndarray:
    """A new (n, 4, 4) float array of the poses as read (shape and finite values: the readers checked them)."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 3:
        raise HandeyeError(f"{name}: expected (n, 4, 4) transforms, got shape {arr.shape}")
    return as_transform(arr, name, strict_check=False)


def estimator_inputs(camera_poses, robot_poses, reading: Reading) -> tuple[np.ndarray, np.ndarray]:
    """The estimator's stations from the files' poses under a reading.

    Translations are scaled to metres; the camera poses are inverted when they are
    ``marker2cam`` (eye-in-hand) or ``cam2marker`` (eye-to-hand: the estimator's camera pose
    is then ``inv(P_i)``); the robot poses when they are ``base2gripper``. With these the
    fused estimator's relation ``Q_i X = M P_i`` holds in both setups: its X and M are
    ``cam2gripper`` and ``marker2base`` eye-in-hand, ``marker2gripper`` and ``cam2base`` eye-to-hand.

    Parameters
    ----------
    camera_poses, robot_poses : (n, 4, 4) float
        The poses as read (e.g. :class:`formats.rows.PoseFile` ``poses``), t-joined: station i is
        ``camera_poses[i]`` with ``robot_poses[i]``.
    reading : Reading

    Returns
    -------
    cam2marker, gripper2base : (n, 4, 4) float ndarrays (new arrays), metres
        P_i and Q_i as :class:`calib.fused.FusedEstimator` takes them.
    """
    if not isinstance(reading, Reading):
        raise HandeyeError(f"reading: expected a Reading, got {type(reading).__name__}")
    P = _stack(camera_poses, "camera poses")
    Q = _stack(robot_poses, "robot poses")
    if len(P) != len(Q):
        raise HandeyeError(f"camera and robot poses: expected the same number of stations, got {len(P)} and {len(Q)}")
    P[:, :3, 3] *= _SCALE[reading.camera_units]
    Q[:, :3, 3] *= _SCALE[reading.robot_units]
    if reading.camera_inverted:
        P = invert(P)
    if reading.robot_inverted:
        Q = invert(Q)
    return P, Q


def estimator_covariances(camera_poses, covariances, reading: Reading) -> np.ndarray:
    """The covariances (n, 6, 6) of the estimator's camera poses from those of the files' poses.

    As :func:`estimator_inputs` turns the poses: translations scaled to metres (a covariance
    given with a pose is in the pose's units) and, where the pose is inverted,
    ``calib.model.inverse_pose_covariance``. Both in ``vision.pose.pose_covariance``'s
    convention (rotation then translation, ``R_true = exp(d_r) R``, ``t_true = t + d_t``).

    Parameters
    ----------
    camera_poses : (n, 4, 4) float, as read
    covariances : (n, 6, 6) float, of those poses
    reading : Reading
    """
    P = _stack(camera_poses, "camera poses")
    C = np.array(covariances, dtype=float).reshape(-1, 6, 6)
    if len(C) != len(P):
        raise HandeyeError(f"camera poses and covariances: expected one covariance per pose, got {len(P)} poses "
                           f"and {len(C)} covariances")
    s = _SCALE[reading.camera_units]
    P[:, :3, 3] *= s
    C[:, 3:6, :] *= s
    C[:, :, 3:6] *= s
    return inverse_pose_covariance(P, C) if reading.camera_inverted else C


def camera_offset_m(cam2gripper, marker2base, setup: str) -> float:
    """The translation ``max_offset_m`` bounds: |t| of cam2gripper (eye-in-hand) or cam2base (eye-to-hand), metres."""
    T = cam2gripper if setup == "eye-in-hand" else marker2base
    return float(np.linalg.norm(np.asarray(T, dtype=float)[:3, 3]))


@dataclass(frozen=True)
class ConventionConfig:
    """Settings of :func:`check_reading`.

    Attributes
    ----------
    consistent_factor : float
        A reading is consistent when its robust RMS residuals are within this many times the
        noise levels the motion invariants predict. 4: the prediction assumes isotropic pose
        noise; stereo and robot noise are anisotropic by a factor of a few, and with 8
        stations a median-based level varies by some 30 %. A wrong direction leaves residuals
        of the order of the rotations (tens of degrees), a wrong unit ratio of the
        translations times 999: far beyond.
    min_factor : float
        The stated reading is refused only if the best consistent alternative fits at least
        this many times better (3: never on a near tie).
    min_rotation_spread_deg : float
        Below this RMS spread of the robot's orientations about the second-best axis the
        directions are not judged (1 deg, as :class:`calib.fused.FusedConfig`).
    min_spread_over_noise : float
        Nor below this many times the rotation noise per axis (10, as the fused estimator).
    max_pairs : int
        Motion pairs used for the invariants (all pairs up to this; a fixed sample beyond).
    """

    consistent_factor: float = 4.0
    min_factor: float = 3.0
    min_rotation_spread_deg: float = 1.0
    min_spread_over_noise: float = 10.0
    max_pairs: int = 4000

    def __post_init__(self):
        for name in ("consistent_factor", "min_factor", "min_rotation_spread_deg", "min_spread_over_noise"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise HandeyeError(f"ConventionConfig.{name}: expected a positive number, got {value!r}")
        if int(self.max_pairs) < 10:
            raise HandeyeError(f"ConventionConfig.max_pairs: expected an integer >= 10, got {self.max_pairs!r}")


@dataclass(frozen=True)
class ReadingFit:
    """How well one reading fits the stations.

    Attributes
    ----------
    reading : Reading
    rotation_deg : float
        Robust RMS rotation residual per station of ``R_Qi R_X = R_M R_Pi`` after the fit, degrees.
    translation_mm : float
        Robust RMS translation residual per station after the fit, millimetres under this reading.
    rotation_ratio, translation_ratio : float
        The residuals over the predicted noise levels (1 = at the noise level).
    consistent : bool
        Both ratios within ``ConventionConfig.consistent_factor``.
    offset_m : float
        |t| of the camera transform of the fit (cam2gripper eye-in-hand, cam2base eye-to-hand), metres.
    plausible : bool
        ``offset_m <= max_offset_m``.
    cam2gripper, marker2base : (4, 4) float ndarray
        The fit's X and M as the estimator names them (eye-to-hand: ``marker2gripper`` and
        ``cam2base``, see :func:`estimator_inputs`): a rough fit (rotation first, then translation),
        not the fused estimate.
    """

    reading: Reading
    rotation_deg: float
    translation_mm: float
    rotation_ratio: float
    translation_ratio: float
    consistent: bool
    offset_m: float
    plausible: bool
    cam2gripper: np.ndarray
    marker2base: np.ndarray


@dataclass(frozen=True)
class Refusal:
    """Why :func:`check_reading` refuses the stated reading, and what it proposes.

    Attributes
    ----------
    kind : str
        ``"reading"``: another reading fits ``factor`` times better; ``"offset"``: the stated
        reading fits, but its camera transform is longer than ``limit_m``; ``"offset-no-fit"``:
        the stated reading does not fit at the noise level and its camera transform is longer
        than ``limit_m`` (the bound holds whatever the fit).
    proposal : Reading or None
        The reading that fixes it (``"offset"``: the same directions in other units, where one
        is consistent and plausible; else None).
    factor : float
        ``"reading"``: how many times better ``proposal`` fits (``ConventionCheck.factor``).
    alternative : ReadingFit or None
        ``"reading"``: a reading that changes as many options and fits as well (X and the
        other unknown exchanged), else None.
    alternative_offset_m, proposal_offset_m : float
        |t| of X under ``alternative`` and under ``proposal`` (``"reading"``), metres.
    setup_hint : str or None
        ``"reading"`` with the camera direction changed: the other setup, which fits as well.
    offset_m, limit_m : float
        ``"offset"``, ``"offset-no-fit"``: |t| of the camera transform of the fused estimate under
        the stated reading and the bound it exceeds, metres.
    unit_ratio_off : bool
        ``"offset-no-fit"``: the two files' unit ratio is neither m/m nor m/mm
        (``ConventionCheck.unit_ratio``).
    """

    kind: str
    proposal: Reading | None
    factor: float = float("nan")
    alternative: ReadingFit | None = None
    alternative_offset_m: float = float("nan")
    proposal_offset_m: float = float("nan")
    setup_hint: str | None = None
    offset_m: float = float("nan")
    limit_m: float = float("nan")
    unit_ratio_off: bool = False


@dataclass(frozen=True)
class Note:
    """Something :func:`check_reading` found worth a warning, without refusing.

    Attributes
    ----------
    kind : str
        ``"no-fit"``: no reading fits at the noise level (``stated`` and ``noise_rotation_deg``);
        ``"exchanged"``: with both files inverted (``reading``) X is much nearer the flange
        (``near_m`` stated, ``other_m`` so); ``"tiny"``: files read as millimetres whose X and
        the other unknown are implausibly short (``near_m``, ``other_m``; ``reading`` the metres
        reading); ``"unit-ratio"``: the two files' units differ by ``unit_ratio``, neither m nor mm.
    stated : ReadingFit or None
    reading : Reading or None
    near_m, other_m, noise_rotation_deg, unit_ratio : float
    """

    kind: str
    stated: ReadingFit | None = None
    reading: Reading | None = None
    near_m: float = float("nan")
    other_m: float = float("nan")
    noise_rotation_deg: float = float("nan")
    unit_ratio: float = float("nan")


@dataclass(frozen=True)
class ConventionCheck:
    """The verdict of :func:`check_reading`.

    Attributes
    ----------
    stated : ReadingFit
        The user's reading.
    best : ReadingFit
        The best other reading (consistent and plausible first, then fewest changed options,
        then the nearer X; see the module docstring).
    factor : float
        How many times better ``best`` fits than ``stated`` in the part that tells them apart
        (rotation where the directions differ in fit, else translation); < 1 when worse.
    refused : bool
        The data contradict the stated reading (or its X is implausible): do not return X.
    refusal : Refusal or None
        Why, and the reading proposed instead, when refused (the command line words it:
        ``irhandeye.options.check_message``).
    notes : tuple of Note
        What is worth a warning when not refused (no reading fits; the exchanged reading is
        nearer; millimetres that look like metres; a unit ratio neither m nor mm).
    determined : bool
        The readings were judged: the robot's orientations spread about two axes well beyond
        the rotation noise, or the fused estimator determines X under the stated reading.
    noise_rotation_deg, noise_translation_mm : float
        Predicted RMS residual per station of a consistent reading: rotation from the motion
        angles, degrees; translation from the free-ratio fit, millimetres in the stated camera
        unit (see the module docstring).
    unit_ratio : float
        The camera file's number for a length over the robot file's, as a translation fit with
        a free ratio finds it (1: the same unit; 1000: camera in mm, robot in m; 0.001: the
        reverse). Weakly determined when the camera keeps its distance to the marker (then only
        the 1000x steps between m and mm are told apart, which is all the check needs).
    fits : tuple of ReadingFit
        Every reading tried (4 directions x 4 unit pairs).
    """

    stated: ReadingFit
    best: ReadingFit
    factor: float
    refused: bool
    refusal: Refusal | None
    notes: tuple[Note, ...]
    determined: bool
    noise_rotation_deg: float
    noise_translation_mm: float
    unit_ratio: float
    fits: tuple[ReadingFit, ...]


# --------------------------------------------------------------------------- fits


def _robust_rms3(norms: np.ndarray) -> float:
    """RMS of a 3-D isotropic residual from the median of its norms (robust to outlier stations)."""
    return float(np.sqrt(3.0) * robust_sigma(norms))


def _rotation_fit(RQ: np.ndarray, RP: np.ndarray, iterations: int = 30):
    """R_X, R_M minimising sum_i ||R_Qi R_X - R_M R_Pi||_F^2, and the per-station angles (rad).

    Start: the closed form of ``calib.model`` (the top singular pair of the 9x9 matrix of the
    objective's bilinear form, projected onto SO(3)); then alternating
    Procrustes steps (each one lowers the cost; each a contraction of the one
    81-number sum of the stations, until a step changes nothing). Stations whose angle exceeds 5 robust
    scales are left out of a second round (one bad station must not make a reading look wrong).
    """
    n = len(RQ)
    use = np.ones(n, dtype=bool)
    for _ in range(2):
        RX, RM = closed_form_rotations(rotation_sums(RQ[use], RP[use]))
        T = np.einsum("nij,nlk->ijlk", RQ[use], RP[use])  # sum_n R_Qn[i, j] R_Pn[l, k]: the steps' one sum
        for _ in range(iterations):
            RM_next = project_to_rotation(np.einsum("ijlk,jk->il", T, RX))   # sum R_Q R_X R_P^T
            RX_next = project_to_rotation(np.einsum("jikl,jk->il", T, RM_next))   # sum R_Q^T R_M R_P
            step = max(np.abs(RM_next - RM).max(), np.abs(RX_next - RX).max())
            RX, RM = RX_next, RM_next
            if step < 1e-14:  # a fixed point, to rounding
                break
        E = RX.T @ np.swapaxes(RQ, 1, 2) @ RM @ RP  # R_X^T R_Q^T R_M R_P
        theta = np.linalg.norm(Rotation.from_matrix(E).as_rotvec(), axis=1)
        scale = max(robust_sigma(theta[use]), 1e-15)
        new = theta <= 5.0 * np.sqrt(3.0) * scale
        if new.sum() < 3 or np.array_equal(new, use):
            break
        use = new
    return RX, RM, theta


def _trimmed_lstsq(A: np.ndarray, b: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of ``A x = b`` (3 rows a station, ``n`` stations), and the per-station residual norms.

    Stations whose residual exceeds 5 robust scales are left out of a second round, as in
    :func:`_rotation_fit`.
    """
    use = np.ones(n, dtype=bool)
    for _ in range(2):
        rows = np.repeat(use, 3)
        sol, *_ = np.linalg.lstsq(A[rows], b[rows], rcond=None)
        res = np.linalg.norm((A @ sol - b).reshape(n, 3), axis=1)
        scale = max(robust_sigma(res[use]), 1e-300)
        new = res <= 5.0 * np.sqrt(3.0) * scale
        if new.sum() < 3 or np.array_equal(new, use):
            break
        use = new
    return sol, res


def _translation_fit(RQ, tQ, RP, tP, RX, RM):
    """t_X, t_M by linear least squares of R_Qi t_X - t_M = R_M t_Pi - t_Qi, and the per-station residual norms."""
    n = len(RQ)
    A = np.concatenate([RQ, np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    b = (tP @ RM.T - tQ).reshape(3 * n)
    sol, res = _trimmed_lstsq(A, b, n)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = RX, sol[:3]
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = RM, sol[3:]
    return X, M, res


def _pairs(n: int, max_pairs: int) -> tuple[np.ndarray, np.ndarray]:
    """Station pairs (i < j): all of them up to ``max_pairs``, else a fixed pseudo-random sample."""
    total = n * (n - 1) // 2
    if total <= max_pairs:
        i, j = np.triu_indices(n, 1)
        return i, j
    rng = np.random.default_rng(20240917)
    i = rng.integers(0, n, size=2 * max_pairs)
    j = rng.integers(0, n, size=2 * max_pairs)
    keep = i != j
    i, j = np.minimum(i, j)[keep][:max_pairs], np.maximum(i, j)[keep][:max_pairs]
    return i, j


def _rotation_noise(P: np.ndarray, Q: np.ndarray, cfg: ConventionConfig) -> float:
    """Predicted RMS rotation residual per station of a consistent reading (rad), from the data alone.

    The rotation angle of the robot motion inv(Q_i) Q_j equals that of the camera motion
    inv(P_i) P_j under every reading (an inverse or a conjugate has the same angle), so the
    spread of their differences is the rotation noise whatever the directions. With isotropic
    noise the per-station residual RMS is sqrt(3/2) times the standard deviation of the
    difference (4 poses in one angle against 2 in a 3-D residual). NaN if too few pairs rotate.
    """
    i, j = _pairs(len(P), cfg.max_pairs)
    aA = np.linalg.norm(Rotation.from_matrix((invert(Q[i]) @ Q[j])[:, :3, :3]).as_rotvec(), axis=1)
    aB = np.linalg.norm(Rotation.from_matrix((invert(P[i]) @ P[j])[:, :3, :3]).as_rotvec(), axis=1)
    # Angles near 0 are biased by noise (an angle is >= 0), and near 180 deg they fold back:
    # use the pairs that rotate clearly, when there are enough of them.
    good = (np.minimum(aA, aB) > np.radians(5.0)) & (np.maximum(aA, aB) < np.radians(175.0))
    if good.sum() < 6:
        good = (np.minimum(aA, aB) > 0) & (np.maximum(aA, aB) < np.pi - 1e-6)
    if good.sum() < 3:
        return float("nan")
    return float(np.sqrt(1.5) * MAD_TO_STD * np.median(np.abs(aA[good] - aB[good])))


def _free_ratio_fit(RQ, tQ, RP, tP, RX, RM) -> tuple[float, float]:
    """The translation relation with a free unit ratio w: R_Qi t_X + w t_Qi = R_M t_Pi + t_M.

    Linear in (t_X, t_M, w) given the rotations. Returns (w, robust RMS residual per station
    in the camera file's numbers): the noise level the translations show whatever their units
    (one more unknown than a reading has), and the camera file's number for a length over the
    robot file's.
    """
    n = len(RQ)
    A = np.concatenate([RQ, np.broadcast_to(-np.eye(3), (n, 3, 3)), tQ[:, :, None]], axis=2).reshape(3 * n, 7)
    b = (tP @ RM.T).reshape(3 * n)
    sol, res = _trimmed_lstsq(A, b, n)
    return float(sol[6]), _robust_rms3(res)


# --------------------------------------------------------------------------- the check


def _fused_estimate(P: np.ndarray, Q: np.ndarray, reading: Reading):
    """The fused estimator's batch estimate under a reading (calib.fused.FusedEstimator), or None.

    The batch one (``batch_estimate``), as the run's result is: the running estimate can find
    the data undetermined where the batch finds an X, whose offset the bound must see.
    """
    from irhandeye.calib.fused import FusedEstimator

    Pe, Qe = estimator_inputs(P, Q, reading)
    est = FusedEstimator()
    try:
        for p, q in zip(Pe, Qe):
            est.add(p, q)
    except HandeyeError:
        return None
    return est.batch_estimate()


def _changes(a: Reading, b: Reading) -> int:
    return sum(getattr(a, k) != getattr(b, k) for k in ("camera_poses", "robot_poses", "camera_units", "robot_units"))


def _reordered(poses: np.ndarray, stated: str) -> np.ndarray:
    """The poses with each rotation's quaternion numbers read in the other order (``transforms.QUATERNION_ORDERS``).

    A file of ``c1 c2 c3 c4`` read scalar-last gave q = (c1, c2, c3, c4); read scalar-first
    it gives (c2, c3, c4, c1), q's numbers rolled back by one, and the other way round. The
    sign of q (either is the rotation) does not matter.
    """
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
    out = poses.copy()
    out[:, :3, :3] = Rotation.from_quat(np.roll(q, -1 if stated == "xyzw" else 1, axis=1)).as_matrix()
    return out


@dataclass(frozen=True)
class QuaternionOrderCheck:
    """The verdict of :func:`check_quaternion_order`.

    Attributes
    ----------
    refused : bool
        The order as read is refused: ``other_orders`` fits.
    other_orders : tuple of (str, str)
        The files (``"camera"``, ``"robot"``) whose quaternions the other order fits, each with
        that order (``"xyzw"`` or ``"wxyz"``): the refusal's proposal, or where the data do not
        tell the orders apart (``close``), the order to name beside the reading check's verdict.
    close : bool
        Not refused, the stated reading does not fit as read, and ``other_orders`` gives a
        consistent, plausible reading with a translation residual within ``min_factor`` times
        the one as read: the caller names it beside the reading check's own verdict.
    residual_as_read_mm, residual_other_mm : float
        The free-ratio translation residuals as read and under ``other_orders``, millimetres.
    other : ConventionCheck or None
        :func:`check_reading` under ``other_orders`` (where refused: the directions and units
        then judged as usual).
    as_read : ConventionCheck or None
        :func:`check_reading` of the files as read, for the caller to use rather than compute
        again; None where none was made.
    """

    refused: bool = False
    other_orders: tuple[tuple[str, str], ...] = ()
    close: bool = False
    residual_as_read_mm: float = float("nan")
    residual_other_mm: float = float("nan")
    other: ConventionCheck | None = None
    as_read: ConventionCheck | None = None


def check_quaternion_order(camera_poses, robot_poses, stated: Reading | None = None, *, camera: str | None = None,
                           robot: str | None = None, max_offset_m: float | None = None,
                           config: ConventionConfig | None = None) -> QuaternionOrderCheck:
    """Whether the quaternions of a header-less file were read in their order.

    ``camera``, ``robot``: the order a file's quaternions were read in (``"xyzw"`` or ``"wxyz"``),
    or None for a file whose rotations are not four numbers of unknown order (a header names
    them, or they are rotation vectors or matrices). Four numbers read in the wrong order are
    another rotation: the numbers permuted, an improper orthogonal map of the unit
    quaternions, i.e. ``q -> a conj(q) b`` for fixed unit a, b. The motion angles (the
    quaternions' dot products) do not see it; the hand-eye relation does, as an inverted
    rotation whose translations no longer fit. So :func:`check_reading` is asked under every
    order of the files in question, and the order as read is refused when another order's
    translation residual (the fit with a free unit ratio, whatever the directions and units)
    is at least ``min_factor`` times smaller and some reading is consistent and plausible
    with it, or when the stated reading does not fit as read and fits, with a smaller
    residual, under another order (with translation noise as large as 1 % of the lengths,
    the residuals alone differ by less). The directions and units are then judged as usual
    (``QuaternionOrderCheck.other``).

    Returns
    -------
    QuaternionOrderCheck
    """
    from irhandeye.calib.transforms import QUATERNION_ORDERS

    stated = Reading() if stated is None else stated
    P, Q = _stack(camera_poses, "camera poses"), _stack(robot_poses, "robot poses")
    free = [(name, order) for name, order in (("camera", camera), ("robot", robot)) if order is not None]
    for name, order in free:
        if order not in QUATERNION_ORDERS:
            raise HandeyeError(f"--{name}-quaternion-order: expected one of {', '.join(QUATERNION_ORDERS)}, "
                               f"got {order!r}")
    if not free or len(P) < 3 or len(P) != len(Q):
        return QuaternionOrderCheck()

    cfg = config or ConventionConfig()

    def check(flips) -> ConventionCheck:
        Pf, Qf = P, Q
        for (name, order), flip in zip(free, flips):
            if flip and name == "camera":
                Pf = _reordered(P, order)
            elif flip:
                Qf = _reordered(Q, order)
        return check_reading(Pf, Qf, stated, max_offset_m=max_offset_m, config=cfg)

    as_read = check((False,) * len(free))
    if not as_read.determined or not np.isfinite(as_read.noise_translation_mm):
        return QuaternionOrderCheck(as_read=as_read)
    others = [(flips, check(flips)) for flips in itertools.product((False, True), repeat=len(free)) if any(flips)]
    others = [(flips, c) for flips, c in others if np.isfinite(c.noise_translation_mm)
              and any(f.consistent and f.plausible for f in c.fits)]
    if not others:
        return QuaternionOrderCheck(as_read=as_read)
    # the order under which the stated reading itself fits comes first, then the smallest residual
    flips, c = min(others, key=lambda fc: (not (fc[1].stated.consistent and fc[1].stated.plausible),
                                           fc[1].noise_translation_mm))
    # ... as long as no reading in the stated units fits as read (a wrong direction would: a quaternion
    # read in the wrong order turns its rotation as an inverse does, and only the translations tell)
    same_units = any(f.consistent and f.plausible and f.reading.camera_units == stated.camera_units
                     and f.reading.robot_units == stated.robot_units for f in as_read.fits)
    fixes_stated = (c.stated.consistent and c.stated.plausible and not same_units
                    and c.noise_translation_mm < as_read.noise_translation_mm)
    other_orders = tuple((name, next(o for o in QUATERNION_ORDERS if o != order))
                         for (name, order), flip in zip(free, flips) if flip)
    verdict = dict(other_orders=other_orders, residual_as_read_mm=float(as_read.noise_translation_mm),
                   residual_other_mm=float(c.noise_translation_mm), other=c, as_read=as_read)
    if not fixes_stated and c.noise_translation_mm * cfg.min_factor > as_read.noise_translation_mm:
        # not decided: where the stated reading does not fit and the other order fits about as well,
        # the caller names it beside the reading check's verdict
        close = c.noise_translation_mm <= cfg.min_factor * as_read.noise_translation_mm
        return QuaternionOrderCheck(refused=False, close=bool(close and not as_read.stated.consistent), **verdict)
    return QuaternionOrderCheck(refused=True, **verdict)


def check_reading(camera_poses, robot_poses, stated: Reading | None = None, *, max_offset_m: float | None = None,
                  config: ConventionConfig | None = None) -> ConventionCheck:
    """Try every reading of the files on the stations and judge the stated one.

    Parameters
    ----------
    camera_poses, robot_poses : (n, 4, 4) float
        The poses as read from the two files (directions and units as written), t-joined.
    stated : Reading, optional
        The user's reading (default :class:`Reading()`).
    max_offset_m : float, optional
        Longest plausible camera offset, metres (default :data:`MAX_OFFSET_M` of the setup).
    config : ConventionConfig, optional

    Returns
    -------
    ConventionCheck
        ``refused`` with the :class:`Refusal` (the reading proposed instead), or the notes.

    Raises
    ------
    HandeyeError
        Bad shapes, non-finite values or fewer than 3 stations.
    """
    cfg = config or ConventionConfig()
    stated = Reading() if stated is None else stated
    if not isinstance(stated, Reading):
        raise HandeyeError(f"stated: expected a Reading, got {type(stated).__name__}")
    limit = MAX_OFFSET_M[stated.setup] if max_offset_m is None else float(max_offset_m)
    if not np.isfinite(limit) or limit <= 0:
        raise HandeyeError(f"--max-offset-m: expected a positive number of metres, got {max_offset_m!r}")
    P = _stack(camera_poses, "camera poses")
    Q = _stack(robot_poses, "robot poses")
    if len(P) != len(Q):
        raise HandeyeError(f"camera and robot poses: expected the same number of stations, got {len(P)} and {len(Q)}")
    if len(P) < 3:
        raise HandeyeError(f"conventions check: expected at least 3 stations, got {len(P)}")
    # A canonical station order: the verdict must not depend on the rows' order.
    order = np.lexsort(np.concatenate([P[:, :3, 3], Q[:, :3, 3]], axis=1).T[::-1])
    P, Q = P[order], Q[order]

    noise_rot = _rotation_noise(P, Q, cfg)
    lam = rotation_spread(Q[:, :3, :3].mean(axis=0))
    floor = np.radians(cfg.min_rotation_spread_deg) ** 2
    if np.isfinite(noise_rot):
        floor = max(floor, (cfg.min_spread_over_noise * noise_rot / np.sqrt(3.0)) ** 2)
    rotates = bool(np.isfinite(noise_rot) and lam[1] >= floor)
    rot_level = max(noise_rot if np.isfinite(noise_rot) else 0.0, 1e-9)

    fits = []
    classes = {}
    for cam_dir in CAMERA_POSES:
        for rob_dir in ROBOT_POSES:
            base = replace(stated, camera_poses=cam_dir, robot_poses=rob_dir, camera_units="m", robot_units="m")
            Pr, Qr = estimator_inputs(P, Q, base)   # the files' numbers, in this class's directions
            RX, RM, theta = _rotation_fit(Qr[:, :3, :3], Pr[:, :3, :3])
            rot = _robust_rms3(theta)
            w, free = _free_ratio_fit(Qr[:, :3, :3], Qr[:, :3, 3], Pr[:, :3, :3], Pr[:, :3, 3], RX, RM)
            classes[(cam_dir, rob_dir)] = (rot, w, free, base, RX, RM)
    for rot, w, free, base, RX, RM in classes.values():
        for cu in UNITS:
            for ru in UNITS:
                reading = replace(base, camera_units=cu, robot_units=ru)
                Pu, Qu = estimator_inputs(P, Q, reading)
                X, M, res = _translation_fit(Qu[:, :3, :3], Qu[:, :3, 3], Pu[:, :3, :3], Pu[:, :3, 3], RX, RM)
                trans = _robust_rms3(res)
                # the free fit's level in this reading's metres, through either file's scale
                # (they agree for a reading at the data's unit ratio; else the smaller)
                via_cam = free * _SCALE[cu]
                via_rob = free / abs(w) * _SCALE[ru] if abs(w) > 1e-12 else via_cam
                t_level = max(min(via_cam, via_rob), 1e-12 * _SCALE[cu], 1e-300)
                rr, tr = rot / rot_level, trans / t_level
                offset = camera_offset_m(X, M, reading.setup)
                fits.append(ReadingFit(
                    reading=reading, rotation_deg=float(np.degrees(rot)), translation_mm=1e3 * trans,
                    rotation_ratio=float(rr), translation_ratio=float(tr),
                    consistent=bool(rr <= cfg.consistent_factor and tr <= cfg.consistent_factor),
                    offset_m=offset, plausible=bool(offset <= limit), cam2gripper=X, marker2base=M))

    # The unit ratio and translation noise the data show, in the best-fitting direction class.
    best_class = min(classes, key=lambda k: (classes[k][0], k != (stated.camera_poses, stated.robot_poses)))
    _, unit_ratio, free_level, *_ = classes[best_class]
    s_c0 = _SCALE[stated.camera_units]
    # A unit ratio other than m/mm's shows as no reading of the best class fitting its translations.
    class_fits = [f for f in fits if (f.reading.camera_poses, f.reading.robot_poses) == best_class]
    unit_note = min(f.translation_ratio for f in class_fits) > cfg.consistent_factor
    stated_fit = next(f for f in fits if f.reading == stated)
    others = [f for f in fits if f.reading != stated]

    def near(f: ReadingFit) -> float:
        return float(np.linalg.norm(f.cam2gripper[:3, 3]))

    def rank(f: ReadingFit):
        return (not (f.consistent and f.plausible), not f.consistent, _changes(stated, f.reading), near(f),
                f.rotation_ratio + f.translation_ratio)

    others.sort(key=rank)
    best = others[0]

    def factor_of(f: ReadingFit) -> float:
        """How many times better f fits: in rotation where the rotations tell them apart, else in
        translation; for a consistent f, in whichever of the two the stated reading misses by more
        (rotation noise can hide a wrong direction in the rotations, never in the translations)."""
        rot_f = stated_fit.rotation_ratio / max(f.rotation_ratio, 1e-300)
        trans_f = stated_fit.translation_ratio / max(f.translation_ratio, 1e-300)
        if f.consistent:
            if (f.reading.camera_units, f.reading.robot_units) == (stated.camera_units, stated.robot_units):
                # the same lengths: the residuals compare as they are (each ratio is against its own
                # direction class's noise level, which a wrong direction inflates with its residual)
                trans_f = max(trans_f, stated_fit.translation_mm / max(f.translation_mm, 1e-300))
            return float(max(rot_f, trans_f))
        if max(stated_fit.rotation_ratio, f.rotation_ratio) > cfg.consistent_factor:
            return float(rot_f)
        return float(trans_f)

    factor = factor_of(best)
    notes: list[Note] = []
    refusal = None

    # The fused estimate under the stated reading: what the estimator would return. Its X is
    # what the offset bound applies to, and if it returns one the data are judged even where
    # the rotation spread looked too small here (this noise level is the more cautious).
    stated_estimate = _fused_estimate(P, Q, stated)
    determined = rotates or stated_estimate is not None
    # Rotations too small to tell the directions apart can still leave the translations to tell:
    # a stated reading many times the data's translation noise while another reading fits both.
    told_by_translations = bool(
        not stated_fit.consistent and best.consistent and best.plausible
        and (best.reading.camera_units, best.reading.robot_units) == (stated.camera_units, stated.robot_units)
        and stated_fit.translation_mm / max(best.translation_mm, 1e-300) >= cfg.min_factor)
    if not determined and not told_by_translations:
        pass   # the estimator says why such data do not determine X; nothing to add here
    elif not stated_fit.consistent:
        if best.consistent and best.plausible and factor >= cfg.min_factor:
            mirror = [f for f in others[1:] if f.consistent and f.plausible
                      and _changes(stated, f.reading) == _changes(stated, best.reading)]
            hint = None
            if best.reading.camera_poses != stated.camera_poses:
                hint = "eye-to-hand" if stated.setup == "eye-in-hand" else "eye-in-hand"
            refusal = Refusal(kind="reading", proposal=best.reading, factor=float(factor),
                              alternative=mirror[0] if mirror else None,
                              alternative_offset_m=near(mirror[0]) if mirror else float("nan"),
                              proposal_offset_m=near(best), setup_hint=hint)
        else:
            notes.append(Note(kind="no-fit", stated=stated_fit, noise_rotation_deg=float(np.degrees(rot_level))))
    offset = None if stated_estimate is None else camera_offset_m(stated_estimate.cam2gripper,
                                                                  stated_estimate.marker2base, stated.setup)
    if refusal is None and offset is not None and offset > limit:
        # The bound holds whatever the fit: a camera farther than --max-offset-m is refused.
        if stated_fit.consistent:
            fix = [f for f in others if f.consistent and f.plausible
                   and (f.reading.camera_poses, f.reading.robot_poses) == (stated.camera_poses, stated.robot_poses)]
            # else another direction in the same units whose translations fit many times better (each
            # ratio is against its own class's noise, which a wrong direction inflates)
            across = [] if fix else [
                f for f in others if f.consistent and f.plausible
                and (f.reading.camera_units, f.reading.robot_units) == (stated.camera_units, stated.robot_units)
                and stated_fit.translation_mm / max(f.translation_mm, 1e-300) >= cfg.min_factor]
            refusal = Refusal(kind="offset-no-fit" if across else "offset",
                              proposal=(fix or across)[0].reading if (fix or across) else None,
                              offset_m=float(offset), limit_m=float(limit))
        else:
            fix = [f for f in others if f.consistent and f.plausible]
            refusal = Refusal(kind="offset-no-fit", proposal=fix[0].reading if fix else None,
                              offset_m=float(offset), limit_m=float(limit), unit_ratio_off=bool(unit_note))
    refused = refusal is not None
    if not refused and stated_fit.consistent and stated_fit.plausible and determined:
        exchanged = [f for f in others if f.consistent and f.plausible and _changes(stated, f.reading) == 2
                     and f.reading.camera_units == stated.camera_units and f.reading.robot_units == stated.robot_units]
        if exchanged and near(exchanged[0]) < 0.5 * near(stated_fit):
            e = exchanged[0]
            notes.append(Note(kind="exchanged", reading=e.reading, near_m=near(stated_fit), other_m=near(e)))
    if (not refused and stated_fit.consistent and stated_estimate is not None
            and stated.camera_units == stated.robot_units == "mm"):
        near_m = float(np.linalg.norm(stated_estimate.cam2gripper[:3, 3]))
        across_m = float(np.linalg.norm(stated_estimate.marker2base[:3, 3]))
        if near_m < TINY_OFFSET_M[0] and across_m < TINY_OFFSET_M[1]:
            notes.append(Note(kind="tiny", reading=replace(stated, camera_units="m", robot_units="m"),
                              near_m=near_m, other_m=across_m))
    if unit_note and not refused:
        notes.append(Note(kind="unit-ratio", unit_ratio=float(unit_ratio)))

    return ConventionCheck(
        stated=stated_fit, best=best, factor=float(factor), refused=refused, refusal=refusal, notes=tuple(notes),
        determined=determined, noise_rotation_deg=float(np.degrees(rot_level)),
        noise_translation_mm=float(1e3 * free_level * s_c0),
        unit_ratio=float(unit_ratio), fits=tuple(fits))
