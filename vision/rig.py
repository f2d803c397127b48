"""Stereo rig: calibration from ``rig.yaml`` and the rectification computed once.

``rig.yaml`` is OpenCV FileStorage YAML as written after ``cv2.stereoCalibrate``
(see ``session-format.md``): ``image_width``, ``image_height``, ``K1``, ``D1``,
``K2``, ``D2``, ``R``, ``T`` (``M1``/``M2`` are accepted for ``K1``/``K2``).
Both the ``%YAML 1.2`` header of OpenCV 5 and the ``%YAML:1.0`` header of
OpenCV 4 are read, since both go through ``cv2.FileStorage``.

Conventions (OpenCV's): ``R``, ``T`` take a point from the left camera frame to
the right camera frame, ``x_right = R x_left + T`` (metres). The rectification
rotations map camera points into the rectified frames, ``x_rect = R1 x_cam``;
``P1``/``P2`` project points of the rectified *left* frame into the rectified
left/right images. The camera frame of the whole system is the left camera's.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from irhandeye.formats import rig_yaml

__all__ = ["StereoRig", "load_rig", "write_rig_yaml", "make_rig"]

#: Distortion vector lengths OpenCV accepts.
_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
#: ``cv2.undistortPoints`` iterates a fixed 5 times by default, which leaves a
#: visible error with strong distortion (OpenCV's own note): iterate to 1e-10 px.
_UNDISTORT_ITERATIONS = 50
_UNDISTORT_EPS = 1e-10
#: Largest image side (pixels) and image area a rig may declare: far above any IR tracking camera,
#: and OpenCV's own limit of 2^30 pixels per image.
MAX_IMAGE_SIDE = 32768
MAX_IMAGE_PIXELS = 1 << 30
#: Largest focal length / principal point (pixels) and distortion coefficient a rig may hold.
_MAX_PIXELS_VALUE = 1e6
_MAX_DISTORTION = 1e6


@dataclass(frozen=True, eq=False)
class StereoRig:
    """A calibrated stereo pair and its rectification.

    Attributes
    ----------
    image_size : (int, int)
        ``(width, height)`` of both images, pixels.
    K1, K2 : (3, 3) float
        Camera matrices of the left and right camera (pixels).
    D1, D2 : (k,) float
        Distortion coefficients (OpenCV order), ``k`` in 0, 4, 5, 8, 12, 14.
    R : (3, 3) float
        Rotation left camera frame -> right camera frame.
    T : (3,) float
        Translation left camera frame -> right camera frame, metres.
    R1, R2 : (3, 3) float
        Rectification rotations, ``x_rect_left = R1 x_left``, ``x_rect_right = R2 x_right``.
    P1, P2 : (3, 4) float
        Projections of the rectified left frame into the rectified left/right images.
    Q : (4, 4) float
        Disparity-to-depth matrix (``cv2.reprojectImageTo3D`` convention).
    rectified : bool
        True when the images handed to the pipeline are already rectified.
    """

    image_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    rectified: bool = False
    source: str = field(default="rig", compare=False)

    def __post_init__(self):
        for name in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    # -- rectified geometry -------------------------------------------------
    @property
    def baseline_px(self) -> float:
        """``P2[0, 3] = -f * b``; disparity ``xl - xr = -P2[0,3] / z`` (px * m)."""
        return float(-(self.P2[0, 3] - self.P1[0, 3]))

    @property
    def baseline_m(self) -> float:
        """Distance between the camera centres, metres."""
        return float(np.linalg.norm(self.T))

    def rectify_points(self, pts, side: str) -> np.ndarray:
        """Map pixel positions of the raw image into the rectified image.

        Parameters
        ----------
        pts : (n, 2) float
            Pixel positions (x right, y down) in the raw left or right image.
        side : {"left", "right"}

        Returns
        -------
        (n, 2) float64 rectified pixel positions. With ``rectified=True`` the
        input is returned (as a copy): the images are rectified already.
        """
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if self.rectified or len(p) == 0:
            return p.copy()
        args = self.__dict__.get("_undistort_args")  # per side, prepared once (the per-frame loop calls this)
        if args is None:
            import cv2

            crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, _UNDISTORT_ITERATIONS, _UNDISTORT_EPS)
            args = {name: (cv2.undistortPoints, K, D if D.size else None, Rr, P, crit) for name, K, D, Rr, P in
                    (("left", self.K1, self.D1, self.R1, self.P1), ("right", self.K2, self.D2, self.R2, self.P2))}
            object.__setattr__(self, "_undistort_args", args)
        try:
            undistort, K, D, Rr, P, crit = args[side]
        except (KeyError, TypeError):
            raise HandeyeError(f"side must be 'left' or 'right', got {side!r}") from None
        return undistort(p.reshape(-1, 1, 2), K, D, R=Rr, P=P, criteria=crit).reshape(-1, 2)

    def project_rectified(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """Project points of the (left) camera frame into both rectified images.

        Parameters
        ----------
        points_cam : (n, 3) float, metres, left camera frame.

        Returns
        -------
        (left, right) : two (n, 2) float arrays of rectified pixel positions.
        """
        X = np.asarray(points_cam, dtype=float).reshape(-1, 3) @ self.R1.T
        Xh = np.hstack([X, np.ones((len(X), 1))])
        a = Xh @ self.P1.T
        b = Xh @ self.P2.T
        return a[:, :2] / a[:, 2:], b[:, :2] / b[:, 2:]

    def project_raw(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """Project points of the left camera frame into the raw (distorted) images.

        Returns
        -------
        (left, right) : two (n, 2) float arrays of raw pixel positions.
        """
        import cv2

        X = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = np.zeros(3)
        left, _ = cv2.projectPoints(X, z, z, self.K1, self.D1 if self.D1.size else None)
        rvec, _ = cv2.Rodrigues(self.R)
        right, _ = cv2.projectPoints(X, rvec, self.T.reshape(3), self.K2, self.D2 if self.D2.size else None)
        return left.reshape(-1, 2), right.reshape(-1, 2)


# ---------------------------------------------------------------------------
# construction and validation
# ---------------------------------------------------------------------------
def _finite_matrix(M, shape: tuple[int, int], where: str, what: str = "matrix") -> np.ndarray:
    """``M`` as a float array of ``shape`` with finite values, else one line naming ``where``."""
    M = np.asarray(M, dtype=float)
    if M.shape != shape:
        raise HandeyeError(f"{where} must be a {shape[0]}x{shape[1]} {what}, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise HandeyeError(f"{where} has non-finite values")
    return M


def _check_camera_matrix(K, where: str) -> np.ndarray:
    K = _finite_matrix(K, (3, 3), where)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise HandeyeError(f"{where} must have positive focal lengths, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
    if np.abs(K).max() > _MAX_PIXELS_VALUE:
        raise HandeyeError(f"{where}: focal lengths and principal point must be pixels (at most "
                           f"{_MAX_PIXELS_VALUE:g}), got {np.abs(K).max():g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 0 or abs(K[2, 0]) > 0:
        raise HandeyeError(f"{where} must be upper triangular with last row [0, 0, 1], got {K.tolist()}")
    return K


def _check_dist(D, where: str) -> np.ndarray:
    D = np.asarray(D, dtype=float)
    if D.ndim > 2 or (D.ndim == 2 and min(D.shape) > 1):
        raise HandeyeError(f"{where} must be a row or column of distortion coefficients, got shape {D.shape}")
    D = D.reshape(-1)
    if D.size not in _DIST_LENGTHS:
        raise HandeyeError(f"{where} must have 4, 5, 8, 12 or 14 coefficients, got {D.size}")
    if not np.all(np.isfinite(D)):
        raise HandeyeError(f"{where} has non-finite values")
    if D.size and np.abs(D).max() > _MAX_DISTORTION:
        raise HandeyeError(f"{where}: distortion coefficients must be at most {_MAX_DISTORTION:g} in magnitude, "
                           f"got {np.abs(D).max():g}")
    return D


def _check_rotation(Rm, where: str) -> np.ndarray:
    Rm = np.asarray(Rm, dtype=float)
    if Rm.shape == (3,) or Rm.shape in ((3, 1), (1, 3)):  # a rotation vector
        import cv2

        Rm, _ = cv2.Rodrigues(Rm.reshape(3, 1))
    Rm = _finite_matrix(Rm, (3, 3), where, "rotation matrix")
    if not np.allclose(Rm.T @ Rm, np.eye(3), atol=1e-6) or np.linalg.det(Rm) < 0:
        raise HandeyeError(f"{where} must be a proper rotation matrix (orthonormal, det +1)")
    return Rm


def _check_translation(T, where: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.size != 3:
        raise HandeyeError(f"{where} must have 3 values, got shape {T.shape}")
    T = T.reshape(3)
    if not np.all(np.isfinite(T)):
        raise HandeyeError(f"{where} has non-finite values")
    n = math.hypot(*(float(v) for v in T))  # hypot: no overflow warning for 1e308
    if not 1e-4 < n < 10.0:
        raise HandeyeError(f"{where} must be the baseline in metres (0.1 mm to 10 m), got |T| = {n:g}")
    return T


def _check_projection(P, where: str) -> np.ndarray:
    P = _finite_matrix(P, (3, 4), where)
    if P[0, 0] <= 0 or P[1, 1] <= 0 or not np.allclose(P[2], [0.0, 0.0, 1.0, 0.0]):
        raise HandeyeError(f"{where} must be a rectified projection [f 0 cx tx; 0 f cy ty; 0 0 1 0], got {P.tolist()}")
    return P


def _q_from_projections(P1, P2) -> np.ndarray:
    """The ``Q`` matrix of ``cv2.stereoRectify`` for horizontal rectified projections."""
    f = P1[0, 0]
    Tx = (P2[0, 3] - P1[0, 3]) / P2[0, 0]
    cx1, cy, cx2 = P1[0, 2], P1[1, 2], P2[0, 2]
    return np.array(
        [[1.0, 0.0, 0.0, -cx1], [0.0, 1.0, 0.0, -cy], [0.0, 0.0, 0.0, f], [0.0, 0.0, -1.0 / Tx, (cx1 - cx2) / Tx]]
    )


def make_rig(
    *,
    image_size,
    K1,
    D1,
    K2,
    D2,
    R,
    T,
    R1=None,
    P1=None,
    P2=None,
    rectified: bool = False,
    source: str = "rig",
) -> StereoRig:
    """Validate a stereo calibration and compute its rectification once.

    Parameters
    ----------
    image_size : (width, height) ints, pixels.
    K1, D1, K2, D2, R, T : see :class:`StereoRig`.
    R1, P1, P2 : optional
        Rectification from the file. Required with ``rectified=True`` (the images
        were rectified with exactly these); otherwise ``cv2.stereoRectify``
        (``CALIB_ZERO_DISPARITY``, default scaling) computes them.
    rectified : bool
        The images handed to the pipeline are already rectified.
    source : str
        File name used in error messages.

    Raises
    ------
    ValueError
        ``"<source>: <key> ..."`` naming what is wrong.
    """
    import cv2

    def key(k):
        return f"{source}: {k}"

    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError, OverflowError):
        raise HandeyeError(f"{key('image_width/image_height')} must be two positive integers, got {image_size!r}") from None
    if w <= 0 or h <= 0 or w != float(image_size[0]) or h != float(image_size[1]):
        raise HandeyeError(f"{key('image_width/image_height')} must be positive integers, got {tuple(image_size)!r}")
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise HandeyeError(f"{key('image_width/image_height')} must be at most {MAX_IMAGE_SIDE} pixels a side and "
                           f"{MAX_IMAGE_PIXELS} pixels in all, got {w}x{h}")
    K1 = _check_camera_matrix(K1, key("K1"))
    K2 = _check_camera_matrix(K2, key("K2"))
    D1 = _check_dist(D1, key("D1"))
    D2 = _check_dist(D2, key("D2"))
    R = _check_rotation(R, key("R"))
    T = _check_translation(T, key("T"))

    if R1 is None and P1 is None and P2 is None:
        if rectified:
            raise HandeyeError(f"{key('R1')} missing: frames_rectified sessions need R1, P1 and P2 in the rig file")
        R1c, R2c, P1c, P2c, Qc, _, _ = cv2.stereoRectify(
            K1, D1 if D1.size else None, K2, D2 if D2.size else None, (w, h), R, T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1,
        )
        R1, R2, P1, P2, Q = R1c, R2c, P1c, P2c, Qc
    else:
        for name, val in (("R1", R1), ("P1", P1), ("P2", P2)):
            if val is None:
                raise HandeyeError(f"{key(name)} missing: R1, P1 and P2 go together")
        R1 = _check_rotation(R1, key("R1"))
        P1 = _check_projection(P1, key("P1"))
        P2 = _check_projection(P2, key("P2"))
        # The rectified frames of both cameras share one orientation: R2 R = R1.
        R2 = R1 @ R.T
        Q = None
    P1 = np.asarray(P1, dtype=float)
    P2 = np.asarray(P2, dtype=float)
    if abs(P2[1, 3]) > 1e-9 * max(1.0, abs(P2[0, 3])) and abs(P2[1, 3]) > abs(P2[0, 3]):
        raise HandeyeError(f"{key('P2')}: the cameras are stacked vertically; only side-by-side rigs are supported")
    if abs(P2[0, 3] - P1[0, 3]) < 1e-9:
        raise HandeyeError(f"{key('P2')} has no horizontal baseline (P2[0,3] = {P2[0, 3]:g})")
    if not np.isclose(P1[0, 0], P2[0, 0]) or not np.isclose(P1[1, 1], P2[1, 1]) or not np.isclose(P1[1, 2], P2[1, 2]):
        raise HandeyeError(f"{key('P1/P2')} do not describe rectified views (same f and cy expected)")
    if Q is None:
        Q = _q_from_projections(P1, P2)
    return StereoRig(
        image_size=(w, h), K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T,
        R1=R1, R2=R2, P1=P1, P2=P2, Q=Q, rectified=bool(rectified), source=source,
    )


# ---------------------------------------------------------------------------
# file I/O
# ---------------------------------------------------------------------------
def load_rig(path, rectified: bool = False) -> StereoRig:
    """Read ``rig.yaml`` (:func:`formats.rig_yaml.read_rig_yaml`) and compute the rectification.

    Parameters
    ----------
    path : str or Path
        The rig file.
    rectified : bool
        The session's frames are already rectified; ``R1``, ``P1``, ``P2`` are
        then required and used as they are.

    Raises
    ------
    ValueError
        One line naming the file and key: missing or unparseable file, missing
        key, wrong shape or value.
    """
    values = rig_yaml.read_rig_yaml(path)
    if not rectified:
        values["R1"] = values["P1"] = values["P2"] = None
    return make_rig(rectified=rectified, source=str(Path(path)), **values)


def write_rig_yaml(path, *, image_size, K1, D1, K2, D2, R, T, R1=None, P1=None, P2=None, extra=None) -> Path:
    """Check a stereo calibration (:func:`make_rig`) and write it as ``rig.yaml`` (:mod:`formats.rig_yaml`).

    Parameters
    ----------
    path : str or Path
        Output file (written as YAML whatever its extension).
    image_size : (width, height) ints.
    K1, D1, K2, D2, R, T : calibration as in :class:`StereoRig` (``T`` metres).
    R1, P1, P2 : optional rectification (required for rectified sessions).
    extra : mapping of str to int, float or str, optional
        Further keys (``handeye rig``'s ``rms_px``, ``pairs``, ``board``), see :mod:`formats.rig_yaml`.

    Returns
    -------
    Path of the written file.
    """
    path = Path(path)
    make_rig(image_size=image_size, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, R1=R1, P1=P1, P2=P2,
             rectified=R1 is not None, source=str(path))  # validate before writing
    return rig_yaml.write_rig_yaml(path, image_size=image_size, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T,
                                   R1=R1, P1=P1, P2=P2, extra=extra)
