"""Per-frame pipeline: a stereo IR frame pair in, ``cam2marker`` out.

1. blobs on each raw image (``vision.blobs``), centres rectified point-wise
   (``StereoRig.rectify_points``: ``cv2.undistortPoints(..., R=R1, P=P1)``,
   exact, and no image remap); for rectified sessions the blobs are already in
   rectified coordinates;
2. stereo pairs on rectified rows (``vision.stereo``);
3. triangulation in the rectified left frame (``vision.triangulation``);
4. LED identification by pairwise distances (``vision.identify``);
5. Kabsch, then Gauss-Newton on the reprojection error in both images
   (``vision.pose.fit_leds``); LEDs that reproject badly are dropped and the
   pose refitted while enough remain.

A frame without a sure fit gives ``ok=False`` and a reason, never a pose.

This module only wires the steps; each lives in the module of its concept
and has two backends (``vision.jit``): numba kernels, compiled on first use
and cached on disk, and numpy/OpenCV calls, tested against each other and
against OpenCV. ``backend="auto"`` (what ``track``, ``replay`` and
``calibrate`` use, through :func:`prepare_pipeline`) runs the kernels when
they are cached, and numpy while a background process compiles them.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass, field

import numpy as np

from irhandeye.vision.blobs import BlobConfig, detect_blobs
from irhandeye.vision.identify import IdentifyConfig, identify
from irhandeye.vision.jit import BackendChoice, cache_state, start_cache_warmer
from irhandeye.vision.marker import MarkerModel
from irhandeye.vision.pose import LED_OFF, RESIDUAL, RMS, fit_leds, pose_covariance
from irhandeye.vision.rig import StereoRig
from irhandeye.vision.stereo import StereoConfig, disparity_range, plausible_pairs
from irhandeye.vision.triangulation import rectified_triangulation_matrix, triangulate_pairs

__all__ = ["PipelineConfig", "FrameResult", "Candidates", "MarkerTracker", "prepare_pipeline", "swapped_views",
           "swapped_views_line", "kernels_cached", "compile_kernels", "start_kernel_compilation"]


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
    covariance_px2 : (6, 6) or None
        Covariance of ``cam2marker`` per unit variance (px^2) of the blob centres
        (``vision.pose.pose_covariance``: rotation then translation, marker frame).
    """

    ok: bool
    cam2marker: np.ndarray | None
    residual_m: float
    reason: str
    n_left: int
    n_right: int
    n_leds: int = 0
    reprojection_rms_px: float = float("nan")
    covariance_px2: np.ndarray | None = None

    @property
    def centre_variance_px2(self) -> float:
        """The centres' noise variance (px^2) this frame's residuals measure: the squared
        reprojection residuals over their ``4 n_leds - 6`` degrees of freedom (nan below 2 LEDs)."""
        dof = 4 * self.n_leds - 6
        return 4 * self.n_leds * self.reprojection_rms_px ** 2 / dof if self.ok and dof > 0 else float("nan")


@dataclass(frozen=True, eq=False)
class Candidates:
    """The triangulated candidate LEDs of one frame pair (steps 1-3).

    Attributes
    ----------
    observations : (k, 4) float, pixels, rectified ``[ul, vl, ur, vr]`` of each stereo pair.
    points : (k, 3) float, metres, the pairs triangulated in the rectified left frame.
    left_index, right_index : (k,) int, the blob of each pair in either image.
    n_left, n_right : int, blobs found in each image.
    reason : str, why there are none ("" when there are).
    """

    observations: np.ndarray
    points: np.ndarray
    left_index: np.ndarray
    right_index: np.ndarray
    n_left: int
    n_right: int
    reason: str = ""


class MarkerTracker:
    """Find the marker in stereo frame pairs of one rig.

    Parameters
    ----------
    rig : StereoRig
        With ``rig.rectified`` the images are taken as rectified already.
    marker : MarkerModel
    config : PipelineConfig, optional
    backend : {"compiled", "numpy", "auto"}
        The per-frame steps as numba kernels (compiled on first use: 20-40 s
        once per install, then loaded from the cache in ~0.5 s), as numpy and
        OpenCV calls (no compilation; the same poses, several times slower), or
        ``"auto"``: the kernels when they are cached, else numpy while a
        background process compiles them, and the kernels once they are
        cached and loaded (see :attr:`backend`).
    """

    def __init__(self, rig: StereoRig, marker: MarkerModel, config: PipelineConfig | None = None, *,
                 backend: str = "compiled"):
        self.rig = rig
        self.marker = marker
        self.config = config or PipelineConfig()
        self._P1 = np.array(rig.P1, dtype=float)
        self._P2 = np.array(rig.P2, dtype=float)
        self._R1 = np.array(rig.R1, dtype=float)
        disp_offset = float(self._P1[0, 2] - self._P2[0, 2])
        self._disp_lo, self._disp_hi = disparity_range(rig.baseline_px, disp_offset, self.config.stereo)
        self._tri = np.ascontiguousarray(rectified_triangulation_matrix(self._P1, self._P2))
        self._model = np.ascontiguousarray(marker.points, dtype=float)
        self._need = max(self.config.identify.min_points, marker.n - self.config.identify.max_missing, 3)
        self._choice = BackendChoice(backend, kernels_cached, start_kernel_compilation, preload=self._load_kernels)

    def _load_kernels(self) -> None:
        """Load the cached kernels in this process (a thread of ``backend="auto"``), on a
        compiled twin of this tracker: frames go on on numpy meanwhile."""
        MarkerTracker(self.rig, self.marker, self.config, backend="compiled").warm_up()

    @property
    def backend(self) -> str:
        """The backend of the last frame (or of the first, before any): ``"compiled"`` or ``"numpy"``."""
        return self._choice.backend

    @property
    def compiling(self) -> bool:
        """``backend="auto"`` and the kernels not cached yet (a background process compiles them)."""
        return self._choice.waiting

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

        The kernels compile on their first call: 20-40 s on the first run of
        an install, then loaded from numba's cache (~0.5 s). A live loop calls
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
        from irhandeye.vision.render import RenderConfig, render_views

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
        be = self._choice.current()
        if be == "numpy":
            with np.errstate(all="ignore"):  # as the kernels: inf/nan where a depth is 0, no warning lines
                return self._process(left, right, be)
        return self._process(left, right, be)

    def candidates(self, left, right, backend: str = "numpy") -> Candidates:
        """Steps 1-3 alone (blobs, stereo pairs, triangulation): every candidate LED of one pair.

        The images are not checked (see :meth:`check_image`). ``vision.marker_learning``
        learns the layout from these, without the model's identification.
        """
        cfg = self.config
        bl = detect_blobs(left, cfg.blobs, backend=backend)
        br = detect_blobs(right, cfg.blobs, backend=backend)
        nl, nr = len(bl), len(br)
        e = np.zeros(0, np.int64)
        if bl.flooded or br.flooded:
            return Candidates(np.zeros((0, 4)), np.zeros((0, 3)), e, e, nl, nr, "image flooded with bright pixels")
        if nl < 3 or nr < 3:
            return Candidates(np.zeros((0, 4)), np.zeros((0, 3)), e, e, nl, nr,
                              f"too few blobs (left {nl}, right {nr})")
        L = self.rig.rectify_points(bl.centers, "left")
        R = self.rig.rectify_points(br.centers, "right")
        il, ir = plausible_pairs(L, R, self._disp_lo, self._disp_hi, cfg.stereo.row_tol_px, backend=backend)
        if len(il) < 3:
            return Candidates(np.zeros((0, 4)), np.zeros((0, 3)), il, ir, nl, nr, f"{len(il)} stereo pairs")
        O, Xr = triangulate_pairs(L, R, il, ir, self._P1, self._P2, backend=backend, matrix=self._tri)
        return Candidates(O, Xr, il, ir, nl, nr)

    def _process(self, left, right, be: str) -> FrameResult:
        cfg = self.config
        c = self.candidates(left, right, be)
        nl, nr = c.n_left, c.n_right
        if c.reason:
            return self._fail(c.reason, nl, nr)
        O, Xr, il, ir = c.observations, c.points, c.left_index, c.right_index
        # identified in the rectified frame: distances, fit residuals and the side
        # the camera sees the LEDs from do not depend on the frame (x_cam = R1^T x_rect)
        ident = identify(Xr, self.marker, left_index=il, right_index=ir, config=cfg.identify, backend=be)
        if not ident.ok:
            return self._fail(ident.reason, nl, nr)
        f = fit_leds(ident.marker2cam, self._model, ident.model_index, ident.point_index, O, Xr, self._R1,
                     self._P1, self._P2, need=self._need, max_reprojection_px=cfg.max_reprojection_px,
                     max_rms_px=cfg.max_rms_px, fit_rms_m=cfg.identify.fit_rms_m, backend=be)
        if f.code == LED_OFF:
            return self._fail(f"LED {f.worst_led} reprojects {f.worst_px:.2f} px off", nl, nr)
        if f.code == RMS:
            return self._fail(f"reprojection rms {f.rms_px:.2f} px", nl, nr)
        if f.code == RESIDUAL:
            return self._fail(f"3-D residual {f.residual_m * 1e3:.1f} mm", nl, nr)
        cov = pose_covariance(f.cam2marker, self._model[f.model_index], self._R1, self._P1, self._P2)
        return FrameResult(True, f.cam2marker, float(f.residual_m), "", nl, nr, int(f.n_leds), float(f.rms_px), cov)


def swapped_views(pairs, tracker: MarkerTracker) -> tuple[int, int]:
    """How many decoded pairs the tracker reads with the left and right images exchanged.

    ``pairs`` as ``vision.track.read_frame_pairs`` yields them, ``(frame, left,
    right, error)``; pairs with an error or of two bit depths are left out.
    Returns ``(found, examined)``: the cameras (or a session's columns) are
    exchanged where most frames that lost the marker find it so."""
    found = examined = 0
    for _, left, right, error in pairs:
        if error is None and left.dtype == right.dtype and left.shape == right.shape:
            examined += 1
            found += bool(tracker.process(right, left).ok)
    return found, examined


def swapped_views_line(found: int, examined: int, fix: str) -> str:
    """The one line that says the left and right images look exchanged, and ``fix``."""
    return (f"the left and right images look exchanged: in {found} of {examined} frames without the marker "
            f"it is found with the two swapped; {fix}")


#: ``backend="auto"`` runs numpy on a replay of at most this many frame pairs even with the kernels
#: cached: loading them takes ~0.7 s, which numpy does not make up before ~200 pairs at 1280x1024.
SHORT_REPLAY_FRAMES = 200


def prepare_pipeline(rig, marker, *, say=None, config: PipelineConfig | None = None,
                     backend: str = "auto", frames: int | None = None) -> MarkerTracker:
    """A tracker ready for its first frame: kernels loaded (~0.5 s), or numpy while they compile.

    Parameters
    ----------
    rig : StereoRig
    marker : MarkerModel
    say : callable(str), optional
        Told when the kernels compile, here or in the background.
    config : PipelineConfig, optional
    backend : {"auto", "compiled", "numpy"}
        As :class:`MarkerTracker`. ``"compiled"`` compiles the kernels here when
        they are not cached (20-40 s, once per install).
    frames : int, optional
        Frame pairs to come, when known (a replay): with ``"auto"``, at most
        :data:`SHORT_REPLAY_FRAMES` run on numpy (a cold cache is still warmed
        in the background for the runs after).

    Returns
    -------
    MarkerTracker
    """
    import time

    t0 = time.monotonic()
    tracker = MarkerTracker(rig, marker, config, backend=backend)
    if backend == "auto" and frames is not None and frames <= SHORT_REPLAY_FRAMES:
        tracker._choice.pin("numpy")
        return tracker
    if tracker.compiling:
        if say is not None:
            say("vision kernels not compiled yet (once per install): numpy backend while they compile "
                "in the background")
        return tracker
    if tracker.backend == "compiled":
        cold = kernels_cached() != "cached"
        tracker.warm_up()
        dt = time.monotonic() - t0
        if say is not None and cold and dt > 1.0:
            say(f"vision kernels compiled in {dt:.0f} s (the first run of an install; cached from now on)")
    return tracker


def kernels_cached() -> str:
    """Whether numba's cache holds every kernel of :meth:`MarkerTracker.process` (both bit
    depths): ``"cached"``, ``"cold"`` or ``"none"`` (no on-disk cache), as
    :func:`vision.jit.cache_state`."""
    from irhandeye.vision import blobs, identify as ident, pose, stereo, triangulation

    states = [cache_state(blobs._frame_regions, "array(uint8, 2d, C)", "array(uint16, 2d, C)"),
              cache_state(stereo._plausible_pairs), cache_state(triangulation._triangulate_pairs),
              cache_state(ident._search), cache_state(pose._kabsch), cache_state(pose._fit_leds)]
    for state in ("none", "cold"):
        if state in states:
            return state
    return "cached"


def compile_kernels() -> bool:
    """Compile (or load) every kernel of :meth:`MarkerTracker.process`: a compiled tracker's
    :meth:`~MarkerTracker.warm_up` on the renderer's default rig (distorted) and 5-LED
    marker (the kernels' argument types do not depend on the rig). The background
    process of ``backend="auto"`` runs this. True when every rendered pair gave a pose."""
    from irhandeye.vision.render import default_marker, default_rig

    return MarkerTracker(default_rig(distortion=True), default_marker(5), backend="compiled").warm_up()


def start_kernel_compilation():
    """:func:`compile_kernels` in a background process (``vision.jit.start_cache_warmer``):
    the Popen, or None."""
    from irhandeye.vision import blobs

    return start_cache_warmer(blobs._frame_regions, "irhandeye.vision.pipeline:compile_kernels")
