"""Per-frame pipeline: a stereo IR frame pair in, ``cam2marker`` out.

1. blobs on each raw image (``vision.blobs``), centres rectified point-wise
   with ``cv2.undistortPoints(..., R=R1, P=P1)`` (exact, and no image remap);
   for rectified sessions the blobs are already in rectified coordinates;
2. stereo pairs on rectified rows (``vision.stereo``);
3. triangulation back into the left camera frame (``vision.triangulation``);
4. LED identification by pairwise distances (``vision.identify``);
5. Kabsch, then Gauss-Newton on the reprojection error in both images
   (``vision.pose``); LEDs that reproject badly are dropped and the pose
   refitted while enough remain.

A frame without a sure fit gives ``ok=False`` and a reason, never a pose.

Steps 1, 2-3 (:func:`_pairs_points`), the search of step 4 and step 5
(:func:`_fit_frame`) run as numba kernels (``vision.jit``), compiled on first
use and cached on disk; each is tested against the numpy/OpenCV functions it
replaces (``vision.stereo.plausible_pairs``, ``vision.triangulation``,
``vision.pose.refine_pose``).
"""

from __future__ import annotations

from calib.errors import HandeyeError

from dataclasses import dataclass, field

import numpy as np

from vision.blobs import BlobConfig, detect_blobs
from vision.identify import IdentifyConfig, identify
from vision.marker import MarkerModel
from vision.jit import njit
from vision.pose import _gauss_newton, _kabsch
from vision.rig import StereoRig
from vision.stereo import StereoConfig, disparity_range
from vision.triangulation import rectified_triangulation_matrix

__all__ = ["PipelineConfig", "FrameResult", "MarkerTracker", "prepare_pipeline"]


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of every stage.

    Attributes
    ----------
    blobs, stereo, identify : stage configurations.
    max_reprojection_px : float
        Largest reprojection residual of an LED after refinement (blob centres
        are good to ~0.05 px; a partly hidden LED is off by far more).
    max_rms_px : float
        Largest RMS reprojection residual of the accepted pose.
    """

    blobs: BlobConfig = field(default_factory=BlobConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    max_reprojection_px: float = 1.0
    max_rms_px: float = 0.5


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Result of one frame pair.

    Attributes
    ----------
    ok : bool
    cam2marker : (4, 4) or None
        Pose of the (left) camera in the marker frame.
    residual_m : float
        RMS distance between the triangulated LEDs and the fitted model, metres.
    reason : str
        Why not, when ``ok`` is False.
    n_left, n_right : int
        Blobs found in each image.
    n_leds : int
        LEDs used in the pose.
    reprojection_rms_px : float
    """

    ok: bool
    cam2marker: np.ndarray | None
    residual_m: float
    reason: str
    n_left: int
    n_right: int
    n_leds: int = 0
    reprojection_rms_px: float = float("nan")


class MarkerTracker:
    """Find the marker in stereo frame pairs of one rig.

    Parameters
    ----------
    rig : StereoRig
        With ``rig.rectified`` the images are taken as rectified already.
    marker : MarkerModel
    config : PipelineConfig, optional
    """

    def __init__(self, rig: StereoRig, marker: MarkerModel, config: PipelineConfig | None = None):
        self.rig = rig
        self.marker = marker
        self.config = config or PipelineConfig()
        self._P1 = np.array(rig.P1, dtype=float)
        self._P2 = np.array(rig.P2, dtype=float)
        self._R1 = np.array(rig.R1, dtype=float)
        self._baseline_px = float(self._P1[0, 3] - self._P2[0, 3])
        self._disp_offset = float(self._P1[0, 2] - self._P2[0, 2])
        self._disp_lo, self._disp_hi = disparity_range(self._baseline_px, self._disp_offset, self.config.stereo)
        M = rectified_triangulation_matrix(self._P1, self._P2)
        self._tri_M, self._tri_m = M[:, :4].T.copy(), M[:, 4].copy()
        self._model = np.ascontiguousarray(marker.points, dtype=float)
        P1, P2 = self._P1, self._P2
        self._proj = (float(P1[0, 0]), float(P1[1, 1]), float(P1[0, 2]), float(P1[1, 2]), float(P2[0, 2]),
                      float(P1[0, 3]), float(P2[0, 3]))
        self._undistort = None

    def _rectify(self, centers, side: int) -> np.ndarray:
        """Blob centres of the raw left (0) or right (1) image in the rectified image:
        ``StereoRig.rectify_points`` with its arguments prepared once."""
        if self.rig.rectified:
            return centers
        if self._undistort is None:
            import cv2

            from vision.rig import _UNDISTORT_EPS, _UNDISTORT_ITERATIONS

            rig = self.rig
            crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, _UNDISTORT_ITERATIONS, _UNDISTORT_EPS)
            self._undistort = (cv2.undistortPoints, [
                (K, D if D.size else None, Rr, P, crit)
                for K, D, Rr, P in ((rig.K1, rig.D1, rig.R1, rig.P1), (rig.K2, rig.D2, rig.R2, rig.P2))])
        fn, args = self._undistort
        K, D, Rr, P, crit = args[side]
        return fn(centers.reshape(-1, 1, 2), K, D, R=Rr, P=P, criteria=crit).reshape(-1, 2)

    def _fail(self, reason, nl, nr) -> FrameResult:
        return FrameResult(False, None, float("nan"), reason, nl, nr)

    def check_image(self, image, name: str = "image") -> None:
        """Raise ValueError unless ``image`` is a 2-D uint8/uint16 array of the rig's size."""
        if not isinstance(image, np.ndarray):
            raise HandeyeError(f"{name}: not an image")
        if image.ndim != 2:
            raise HandeyeError(f"{name}: expected a single-channel image, got shape {image.shape}")
        if image.dtype not in (np.uint8, np.uint16):
            raise HandeyeError(f"{name}: expected 8-bit or 16-bit pixels, got {image.dtype}")
        w, h = self.rig.image_size
        if image.shape != (h, w):
            raise HandeyeError(f"{name}: expected {w}x{h} pixels, got {image.shape[1]}x{image.shape[0]}")

    def warm_up(self, bit_depths=(8, 16)) -> bool:
        """Compile the per-frame kernels now, on rendered frames of this rig and marker.

        The kernels compile on their first call: about 20 s on the first run of
        an install, then loaded from numba's cache (~0.3 s). A live loop calls
        this before the robot moves, so that the first real frame is not late.

        Parameters
        ----------
        bit_depths : iterable of int
            Image depths to prepare (the blob kernel is compiled per depth).

        Returns
        -------
        bool
            True if every rendered pair gave a pose (all kernels compiled).
        """
        from vision.render import RenderConfig, render_views

        rig, pts = self.rig, np.asarray(self.marker.points, dtype=float)
        # the rig centred 0.8 m in front of the marker (LED axes +z), looking back at it
        R = np.diag([1.0, -1.0, -1.0])
        right_centre = -np.asarray(rig.R, dtype=float).T @ np.asarray(rig.T, dtype=float).reshape(3)
        cam2marker = np.eye(4)
        cam2marker[:3, :3] = R
        cam2marker[:3, 3] = pts.mean(axis=0) + [0.0, 0.0, 0.8] - 0.5 * (R @ right_centre)
        ok = True
        for depth in bit_depths:
            left, right, _ = render_views(rig, pts, cam2marker, np.random.default_rng(0),
                                          config=RenderConfig(bit_depth=int(depth), strays=0),
                                          rectified=bool(rig.rectified))
            ok = self.process(left, right).ok and ok
        return ok

    def process(self, left, right) -> FrameResult:
        """Estimate ``cam2marker`` from one stereo pair.

        Parameters
        ----------
        left, right : (h, w) uint8 or uint16 ndarray
            Raw images (or rectified ones for a rectified rig).

        Returns
        -------
        FrameResult

        Raises
        ------
        ValueError
            An image of the wrong size, depth or number of channels.
        """
        self.check_image(left, "left image")
        self.check_image(right, "right image")
        cfg = self.config
        bl = detect_blobs(left, cfg.blobs)
        br = detect_blobs(right, cfg.blobs)
        nl, nr = len(bl), len(br)
        if bl.flooded or br.flooded:
            return self._fail("image flooded with bright pixels", nl, nr)
        if nl < 3 or nr < 3:
            return self._fail(f"too few blobs (left {nl}, right {nr})", nl, nr)
        L = self._rectify(bl.centers, 0)
        R = self._rectify(br.centers, 1)
        il, ir, O, Xr = _pairs_points(L, R, self._disp_lo, self._disp_hi, float(cfg.stereo.row_tol_px),
                                      self._tri_M, self._tri_m)
        if len(il) < 3:
            return self._fail(f"{len(il)} stereo pairs", nl, nr)
        # identified in the rectified frame: distances, fit residuals and the side
        # the camera sees the LEDs from do not depend on the frame (x_cam = R1^T x_rect)
        ident = identify(Xr, self.marker, left_index=il, right_index=ir, config=cfg.identify)
        if not ident.ok:
            return self._fail(ident.reason, nl, nr)
        need = max(cfg.identify.min_points, self.marker.n - cfg.identify.max_missing, 3)
        code, cam2marker, residual, rms, n_leds, worst_led, worst_px = _fit_frame(
            ident.marker2cam, self._model, ident.model_index, ident.point_index, O, Xr, self._R1, *self._proj,
            need, float(cfg.max_reprojection_px) ** 2, float(cfg.max_rms_px), float(cfg.identify.fit_rms_m),
            *_REFINE)
        if code == _LED_OFF:
            return self._fail(f"LED {worst_led} reprojects {worst_px:.2f} px off", nl, nr)
        if code == _RMS:
            return self._fail(f"reprojection rms {rms:.2f} px", nl, nr)
        if code == _RESIDUAL:
            return self._fail(f"3-D residual {residual * 1e3:.1f} mm", nl, nr)
        return FrameResult(True, cam2marker, float(residual), "", nl, nr, int(n_leds), float(rms))


def prepare_pipeline(rig, marker, *, say=None, config: PipelineConfig | None = None) -> MarkerTracker:
    """A tracker whose kernels are compiled (first run of an install, ~20 s) or loaded (~0.3 s) already.

    Parameters
    ----------
    rig : StereoRig
    marker : MarkerModel
    say : callable(str), optional
        Told before, and after when it took over a second.
    config : PipelineConfig, optional

    Returns
    -------
    MarkerTracker
    """
    import time

    if say is not None:
        say("preparing the vision pipeline")
    t0 = time.monotonic()
    tracker = MarkerTracker(rig, marker, config)
    tracker.warm_up()
    dt = time.monotonic() - t0
    if say is not None and dt > 1.0:
        say(f"vision kernels compiled in {dt:.0f} s (the first run of an install; cached from now on)")
    return tracker


@njit
def _pairs_points(L, R, lo, hi, row_tol, tri_M, tri_m):
    """Stereo candidates and their points, compiled: the pairs of
    :func:`vision.stereo.plausible_pairs` (row-major order), their observations
    ``O = [ul, vl, ur, vr]`` and the triangulated points of the rectified left frame
    (``(O @ tri_M + tri_m)`` dehomogenised, :func:`rectified_triangulation_matrix`).

    Returns
    -------
    il, ir : (k,) int64; O : (k, 4) float64, pixels; Xr : (k, 3) float64, metres.
    """
    nl, nr = L.shape[0], R.shape[0]
    il = np.empty(nl * nr, np.int64)
    ir = np.empty(nl * nr, np.int64)
    k = 0
    for a in range(nl):
        for b in range(nr):
            dx = L[a, 0] - R[b, 0]
            if abs(L[a, 1] - R[b, 1]) <= row_tol and dx >= lo and dx <= hi:
                il[k] = a
                ir[k] = b
                k += 1
    O = np.empty((k, 4))
    Xr = np.empty((k, 3))
    for i in range(k):
        O[i, 0], O[i, 1] = L[il[i], 0], L[il[i], 1]
        O[i, 2], O[i, 3] = R[ir[i], 0], R[ir[i], 1]
        h = np.empty(4)
        for c in range(4):
            h[c] = tri_m[c] + O[i, 0] * tri_M[0, c] + O[i, 1] * tri_M[1, c] + O[i, 2] * tri_M[2, c] + \
                O[i, 3] * tri_M[3, c]
        for c in range(3):
            Xr[i, c] = h[c] / h[3]
    return il[:k].copy(), ir[:k].copy(), O, Xr


#: :func:`_fit_frame` outcomes.
_FIT_OK, _LED_OFF, _RMS, _RESIDUAL = 0, 1, 2, 3
#: Gauss-Newton steps and step tolerance of the fit: ``refine_pose``'s defaults.
_REFINE = (3, 3e-3)


@njit
def _fit_frame(marker2rect, model, mi, pi, O, Xr, R1, fx, fy, cx1, cy, cx2, t1, t2, need, max_reproj2, max_rms,
               fit_rms, iterations, tol):
    """Step 5 of the pipeline, compiled: Gauss-Newton from the identification's fit
    (:func:`vision.pose._gauss_newton`, ``iterations`` and ``tol`` as ``refine_pose``'s);
    while the worst LED (largest squared residual, left or right image)
    reprojects farther than ``sqrt(max_reproj2)`` px it is dropped, if ``need`` LEDs
    remain, and the pose refitted from Kabsch (:func:`vision.pose._kabsch`); then the
    RMS reprojection and the 3-D residual checks.

    Returns
    -------
    code : ``_FIT_OK``, ``_LED_OFF``, ``_RMS`` or ``_RESIDUAL``.
    cam2marker : (4, 4), the left camera in the marker frame (with ``x_rect = R1 x_cam``).
    residual : float, metres, RMS of triangulated LEDs minus the fitted model.
    rms : float, px, RMS reprojection residual.
    n_leds : int, LEDs of the pose.
    worst_led : int, worst_px : float, the LED that failed (``_LED_OFF``).
    """
    cam2marker = np.eye(4)
    mi = mi.copy()
    pi = pi.copy()
    R0 = np.ascontiguousarray(marker2rect[:3, :3])
    t0 = marker2rect[:3, 3].copy()
    while True:
        k = mi.shape[0]
        X = np.empty((k, 3))
        obs = np.empty((k, 4))
        for i in range(k):
            X[i] = model[mi[i]]
            obs[i] = O[pi[i]]
        if R0.shape[0] == 0:  # refit after a drop
            Y = np.empty((k, 3))
            for i in range(k):
                Y[i] = Xr[pi[i]]
            R0, t0, _, _ = _kabsch(X, Y)
        R, t, res, _, _ = _gauss_newton(R0, t0, X, obs, fx, fy, cx1, cy, cx2, t1, t2, iterations, tol)
        R0 = np.empty((0, 3))
        worst = 0
        e_worst = -1.0
        for i in range(k):
            e = max(res[i, 0] ** 2 + res[i, 1] ** 2, res[i, 2] ** 2 + res[i, 3] ** 2)
            if np.isnan(e):  # as numpy's argmax: the first nan
                worst, e_worst = i, e
                break
            if e > e_worst:
                worst, e_worst = i, e
        if e_worst <= max_reproj2:
            break
        if k - 1 < need:
            return _LED_OFF, cam2marker, np.nan, np.nan, k, mi[worst], np.sqrt(e_worst)
        keep = np.arange(k) != worst
        mi = mi[keep]
        pi = pi[keep]
    k = mi.shape[0]
    ss = 0.0
    for i in range(k):
        for c in range(4):
            ss += res[i, c] * res[i, c]
    rms = np.sqrt(ss / (4 * k))
    if not np.isfinite(rms) or rms > max_rms:
        return _RMS, cam2marker, np.nan, rms, k, -1, np.nan
    # residual: triangulated LEDs vs the fitted model (rotation invariant: rectified frame)
    ss = 0.0
    for i in range(k):
        p = model[mi[i]]
        for c in range(3):
            d = Xr[pi[i], c] - (R[c, 0] * p[0] + R[c, 1] * p[1] + R[c, 2] * p[2] + t[c])
            ss += d * d
    residual = np.sqrt(ss / k)
    if residual > fit_rms:
        return _RESIDUAL, cam2marker, residual, rms, k, -1, np.nan
    # marker2cam = [R1^T R, R1^T t]; cam2marker is its inverse: [R^T R1, -R^T t]
    for a in range(3):
        for b in range(3):
            cam2marker[a, b] = R[0, a] * R1[0, b] + R[1, a] * R1[1, b] + R[2, a] * R1[2, b]
        cam2marker[a, 3] = -(R[0, a] * t[0] + R[1, a] * t[1] + R[2, a] * t[2])
    return _FIT_OK, cam2marker, residual, rms, k, -1, np.nan
