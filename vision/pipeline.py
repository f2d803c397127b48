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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vision.blobs import BlobConfig, detect_blobs
from vision.identify import IdentifyConfig, identify
from vision.marker import MarkerModel
from vision.pose import kabsch_arrays, refine_pose
from vision.rig import StereoRig
from vision.stereo import StereoConfig, disparity_range, plausible_pairs
from vision.triangulation import rectified_triangulation_matrix

__all__ = ["PipelineConfig", "FrameResult", "MarkerTracker"]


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
            raise ValueError(f"{name}: not an image")
        if image.ndim != 2:
            raise ValueError(f"{name}: expected a single-channel image, got shape {image.shape}")
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"{name}: expected 8-bit or 16-bit pixels, got {image.dtype}")
        w, h = self.rig.image_size
        if image.shape != (h, w):
            raise ValueError(f"{name}: expected {w}x{h} pixels, got {image.shape[1]}x{image.shape[0]}")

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
        il, ir = plausible_pairs(L, R, self._disp_lo, self._disp_hi, cfg.stereo.row_tol_px)
        if len(il) < 3:
            return self._fail(f"{len(il)} stereo pairs", nl, nr)
        O = np.concatenate((L[il], R[ir]), axis=1)  # (k, 4) [ul, vl, ur, vr]
        Xh = O @ self._tri_M + self._tri_m
        Xr = Xh[:, :3] / Xh[:, 3:]  # rectified left frame
        # identified in the rectified frame: distances, fit residuals and the side
        # the camera sees the LEDs from do not depend on the frame (x_cam = R1^T x_rect)
        ident = identify(Xr, self.marker, left_index=il, right_index=ir, config=cfg.identify)
        if not ident.ok:
            return self._fail(ident.reason, nl, nr)
        mi, pi = ident.model_index, ident.point_index
        need = max(cfg.identify.min_points, self.marker.n - cfg.identify.max_missing, 3)
        start = ident.marker2cam  # marker -> rectified left frame
        while True:
            obs = O[pi]
            model = self.marker.points[mi]
            if start is None:
                start = np.eye(4)
                start[:3, :3], start[:3, 3], _, _ = kabsch_arrays(model, Xr[pi])
            ref = refine_pose(start, model, obs, self._P1, self._P2)
            start = None
            r2 = ref.residuals_px * ref.residuals_px
            e2 = np.maximum(r2[:, 0] + r2[:, 1], r2[:, 2] + r2[:, 3])
            worst = int(np.argmax(e2))
            if e2[worst] <= cfg.max_reprojection_px ** 2:
                break
            if len(mi) - 1 < need:
                return self._fail(f"LED {mi[worst]} reprojects {np.sqrt(e2[worst]):.2f} px off", nl, nr)
            keep = np.arange(len(mi)) != worst
            mi, pi = mi[keep], pi[keep]
        if not np.isfinite(ref.rms_px) or ref.rms_px > cfg.max_rms_px:
            return self._fail(f"reprojection rms {ref.rms_px:.2f} px", nl, nr)
        Rr = ref.marker2rect[:3, :3]
        tr = ref.marker2rect[:3, 3]
        # residual: triangulated LEDs vs the fitted model (rotation invariant: rectified frame)
        d = Xr[pi] - (self.marker.points[mi] @ Rr.T + tr)
        residual = float(np.sqrt((d * d).sum() / len(mi)))
        if residual > cfg.identify.fit_rms_m:
            return self._fail(f"3-D residual {residual * 1e3:.1f} mm", nl, nr)
        # marker2cam = [R1^T Rr, R1^T tr]; cam2marker is its inverse: [Rr^T R1, -Rr^T tr]
        cam2marker = np.empty((4, 4))
        cam2marker[3] = (0.0, 0.0, 0.0, 1.0)
        cam2marker[:3, :3] = Rr.T @ self._R1
        cam2marker[:3, 3] = -(Rr.T @ tr)
        return FrameResult(True, cam2marker, residual, "", nl, nr, len(mi), ref.rms_px)
