"""Stereo calibration from image pairs of a planar board (OpenCV does the work).

Detection: chessboards with ``cv2.findChessboardCornersSB`` (on a copy
downscaled to at most :data:`DETECT_MAX_SIDE` px, then ``cv2.cornerSubPix`` at
full resolution), falling back to ``cv2.findChessboardCorners`` +
``cv2.cornerSubPix``; ChArUco boards with ``cv2.aruco.CharucoDetector``.
A detector may read a chessboard from either end (and either handedness):
:func:`orient_chessboard` puts the corners in the board's own order (the
square at corner 0 is black, see :mod:`vision.board`), so both views of a
pair run the same way; a view whose order cannot be told is dropped.

Calibration: ``cv2.calibrateCamera`` per camera (every view that camera found),
then ``cv2.stereoCalibrate`` on the pairs found in both views, refining the
intrinsics from the per-camera ones (``CALIB_USE_INTRINSIC_GUESS``) or keeping
them (``CALIB_FIX_INTRINSIC``). Pairs whose reprojection error is far above
the others' (median + :data:`OUTLIER_K` x MAD) are dropped and the rig
calibrated again.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.model import MAD_TO_STD
from irhandeye.vision.board import BoardSpec

__all__ = ["ViewDetection", "PairResult", "Coverage", "StereoCalibration", "MODELS", "detect_view", "orient_chessboard",
           "detect_pairs", "calibrate_stereo", "coverage", "DETECT_MAX_SIDE", "OUTLIER_K", "MIN_PAIRS"]

#: Chessboard detection runs on a copy no larger than this (px, longer side), then refines at full size
#: (and tries the full size when the copy shows no board): ``findChessboardCornersSB`` takes 0.18 s of
#: CPU on a 1280x1024 view downscaled to 1000 px, 0.075 s at 640 px, and ``cornerSubPix`` at full size
#: then lands closer to the true corners than SB's own (0.03 px vs 0.15 px RMS on rendered views).
DETECT_MAX_SIDE = 640
#: A pair is dropped when its RMS error exceeds median + OUTLIER_K * MAD_TO_STD * MAD of all pairs, and
#: also twice the median and the median + 0.1 px: pairs whose errors differ by hundredths of a pixel
#: (views at different distances and angles) are all kept. One round: the median and the MAD are not
#: moved by the outliers they find.
OUTLIER_K = 5.0
_OUTLIER_FLOOR_PX = 0.1
#: Fewest pairs found in both views that a calibration takes.
MIN_PAIRS = 5
#: Distortion models: name -> number of coefficients. 5 (k1 k2 p1 p2 k3) suits 3-10 mm lenses; 8 and
#: "rational" are OpenCV's rational model (k1 k2 p1 p2 k3 k4 k5 k6).
MODELS = {"5": 5, "8": 8, "rational": 8}
#: Fewest ChArUco corners a view needs.
MIN_CHARUCO_CORNERS = 6
#: Coverage below this fraction of a region counts as none there.
_EMPTY_REGION = 0.05
_COVERAGE_WARN = 0.5


def _model_flags(model: str) -> int:
    import cv2

    if model not in MODELS:
        raise HandeyeError(f"distortion model: expected one of {', '.join(MODELS)}, got {model!r}")
    return 0 if model == "5" else cv2.CALIB_RATIONAL_MODEL


@dataclass(frozen=True)
class ViewDetection:
    """The board found (or not) in one image.

    Attributes
    ----------
    ids : (n,) int
        Corner ids (indices into ``BoardSpec.object_points``); empty when not found.
    corners : (n, 2) float32
        Pixel positions (x right, y down) in the raw image.
    reason : str
        Why the board was not used; ``""`` when found.
    """

    ids: np.ndarray
    corners: np.ndarray
    reason: str = ""

    @property
    def found(self) -> bool:
        return not self.reason


def _missing(reason: str) -> ViewDetection:
    return ViewDetection(np.zeros(0, int), np.zeros((0, 2), np.float32), reason)


def _subpix_window(grid: np.ndarray) -> int:
    """Half-side of the ``cornerSubPix`` window: 0.4 of the smallest corner spacing, 2 to 11 px."""
    d = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(), np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    return int(np.clip(0.4 * d, 2, 11))


def orient_chessboard(image, corners, board: BoardSpec):
    """Put detected chessboard corners in the board's own order, or ``None`` when it cannot be told.

    A detector returns the grid row by row from one of its four ends. A front
    view keeps the board's handedness, so the mirror orders are undone first;
    then the colour of the squares tells the two remaining orders apart: the
    inner squares with corner ``(i, j)``, ``i + j`` even, at their top-left
    are black in the board's order (the board is not symmetric under a 180
    degree turn because one of COLS, ROWS is even and the other odd).

    Parameters
    ----------
    image : (H, W) uint8
    corners : (COLS * ROWS, 2) float
        As the detector gave them.
    board : BoardSpec (a chessboard)

    Returns
    -------
    (COLS * ROWS, 2) float32 in board order, or None (the squares' colours do not differ clearly).
    """
    import cv2

    cols, rows = board.pattern_size
    g = np.asarray(corners, dtype=np.float64).reshape(rows, cols, 2)
    a = (g[:, -1] - g[:, 0]).mean(axis=0)  # along a row
    b = (g[-1] - g[0]).mean(axis=0)  # along a column
    if a[0] * b[1] - a[1] * b[0] < 0:  # mirrored: the board's x runs the other way
        g = g[:, ::-1]
    # sample each inner square at 9 points, bilinear in its four corners
    t = np.array([0.3, 0.5, 0.7])
    su, sv = np.meshgrid(t, t)
    su, sv = su.ravel(), sv.ravel()
    c00, c10, c01, c11 = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    pts = ((1 - su) * (1 - sv))[None, None, :, None] * c00[:, :, None] + (su * (1 - sv))[None, None, :, None] * \
        c10[:, :, None] + ((1 - su) * sv)[None, None, :, None] * c01[:, :, None] + (su * sv)[None, None, :, None] * \
        c11[:, :, None]
    m = pts.reshape(-1, 2).astype(np.float32)
    vals = cv2.remap(np.asarray(image), m[:, 0].reshape(1, -1), m[:, 1].reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(float).reshape(rows - 1, cols - 1, -1).mean(axis=2)
    # neighbouring squares, even minus odd: local differences, so that uneven lighting cancels
    jj, ii = np.mgrid[0:rows - 1, 0:cols - 1]
    sign = np.where((ii + jj) % 2 == 0, 1.0, -1.0)
    diffs = np.concatenate([((vals[:, :-1] - vals[:, 1:]) * sign[:, :-1]).ravel(),
                            ((vals[:-1] - vals[1:]) * sign[:-1]).ravel()])
    contrast = float(np.median(diffs))
    if abs(contrast) < 5.0 or np.mean(np.sign(diffs) == np.sign(contrast)) < 0.9:
        return None  # no clear black and white (a flat, washed-out or misread board)
    if contrast > 0:  # the square at corner 0 is white: read from the far end
        g = g[::-1, ::-1]
    return np.ascontiguousarray(g.reshape(-1, 2), dtype=np.float32)


def detect_view(image, board: BoardSpec, *, max_side: int = DETECT_MAX_SIDE) -> ViewDetection:
    """Find the board in one grey image.

    Parameters
    ----------
    image : (H, W) uint8
    board : BoardSpec
    max_side : int
        Chessboards: detect on a copy downscaled to this longer side, then refine at full size.

    Returns
    -------
    ViewDetection (the corners in board order).
    """
    import cv2

    img = np.asarray(image)
    n = board.n_corners
    if board.kind == "charuco":
        det = cv2.aruco.CharucoDetector(board.aruco_board())
        cc, ids, _, marker_ids = det.detectBoard(img)
        if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
            got = 0 if ids is None else len(ids)
            return _missing(f"{got} charuco corners ({0 if marker_ids is None else len(marker_ids)} markers), "
                            f"at least {MIN_CHARUCO_CORNERS} needed")
        ids = ids.reshape(-1).astype(int)
        cols = board.pattern_size[0]
        if len(np.unique(ids % cols)) < 2 or len(np.unique(ids // cols)) < 2:
            return _missing("charuco corners on one line only")
        return ViewDetection(ids, cc.reshape(-1, 2).astype(np.float32))
    size = board.pattern_size
    h, w = img.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    ok = False
    for sc in dict.fromkeys((scale, 1.0)):  # the copy, then the full size
        small = img if sc == 1.0 else cv2.resize(img, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA)
        ok, c = cv2.findChessboardCornersSB(small, size)  # OpenCV's default flags: finds what a plain script finds
        if ok:
            break
    if not ok:
        sc = 1.0
        ok, c = cv2.findChessboardCorners(img, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return _missing("no board found")
    c = c.reshape(-1, 2).astype(np.float32)
    if sc != 1.0:
        c = (c + 0.5) / sc - 0.5
    # refine at full size, always: on rendered views (blur 0.7 px, noise 2 DN) SB's own corners are
    # 0.13-0.27 px RMS from the truth, cornerSubPix's 0.04-0.06 px
    win = _subpix_window(c.reshape(size[1], size[0], 2))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    c = cv2.cornerSubPix(img, c.reshape(-1, 1, 2).copy(), (win, win), (-1, -1), crit).reshape(-1, 2)
    o = orient_chessboard(img, c, board)
    if o is None:
        return _missing("board found, but its squares' colours do not tell which end is which")
    return ViewDetection(np.arange(n), o)


def _read_grey(path):
    """One board image as 8-bit grey (any format OpenCV decodes: PNG, JPEG, ...)."""
    import cv2

    from irhandeye.vision.track import decode_image, read_image_bytes

    img = decode_image(read_image_bytes(path), cv2.IMREAD_GRAYSCALE)  # a FIFO, a device, a directory: one line
    if img is None:
        raise HandeyeError(f"{path}: not an image OpenCV can read")
    return img


def _detect_pair(job):
    left, right, board = job
    out = []
    for path in (left, right):
        img = _read_grey(path)
        out.append((detect_view(img, board), (img.shape[1], img.shape[0])))
    return out


def detect_pairs(lefts, rights, board: BoardSpec, *, progress=None, workers: int | None = None):
    """Detect the board in every pair, in a process pool when there is much to do.

    Parameters
    ----------
    lefts, rights : sequences of paths, same length
    board : BoardSpec
    progress : callable(done, total), optional
    workers : int, optional
        Processes (default: the machine's cores, 1 for small jobs).

    Returns
    -------
    list of (ViewDetection, ViewDetection); image_size (w, h) of all images.

    Raises
    ------
    HandeyeError
        Unreadable image; images of different sizes.
    """
    jobs = [(str(a), str(b), board) for a, b in zip(lefts, rights)]
    if workers is None:  # a pool pays (its start takes ~1 s) for many large images
        big = len(jobs) >= 8 and _read_grey(jobs[0][0]).size >= 500_000
        workers = (os.cpu_count() or 1) if big else 1
    workers = max(1, min(int(workers), len(jobs)))
    results = []
    if workers == 1:
        for k, job in enumerate(jobs):
            results.append(_detect_pair(job))
            if progress:
                progress(k + 1, len(jobs))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for k, r in enumerate(pool.map(_detect_pair, jobs)):
                results.append(r)
                if progress:
                    progress(k + 1, len(jobs))
    size = results[0][0][1] if results else (0, 0)
    for k, ((_, sl), (_, sr)) in enumerate(results):
        for path, s in ((jobs[k][0], sl), (jobs[k][1], sr)):
            if s != size:
                raise HandeyeError(f"{path}: image is {s[0]}x{s[1]}, {jobs[0][0]} is {size[0]}x{size[1]}; "
                                   "all images of a rig must be one size (take them at one resolution)")
    return [(dl, dr) for (dl, _), (dr, _) in results], size


@dataclass(frozen=True)
class PairResult:
    """What became of one pair.

    Attributes
    ----------
    index : int
    status : {"used", "dropped", "missing"}
    reason : str
        Why not used (``""`` for a used pair).
    rms_px : float
        RMS reprojection error of the pair in the stereo calibration, px (NaN when not calibrated).
    """

    index: int
    status: str
    reason: str = ""
    rms_px: float = float("nan")


@dataclass(frozen=True)
class Coverage:
    """How much of one image the board's corners covered (union of each view's corner hull)."""

    fraction: float
    uncovered: tuple
    mask: np.ndarray = field(repr=False, compare=False)

    @property
    def warning(self) -> bool:
        return self.fraction < _COVERAGE_WARN or bool(self.uncovered)


@dataclass(frozen=True)
class StereoCalibration:
    """A stereo calibration and the figures that judge it.

    Attributes
    ----------
    image_size : (w, h)
    K1, D1, K2, D2, R, T : the rig (OpenCV's convention, ``x_right = R x_left + T``, T metres)
    rms_px : float
        Stereo RMS reprojection error (``cv2.stereoCalibrate``), px.
    rms_left_px, rms_right_px : float
        Per-camera RMS of ``cv2.calibrateCamera``, px.
    pairs : tuple of PairResult
    epipolar_rms_px, epipolar_max_px : float
        ``|y_left - y_right|`` of the used pairs' corners after rectification, px.
    coverage_left, coverage_right : Coverage
    intrinsics : {"refine", "fixed"}
    model : str
    board : BoardSpec
    detections : tuple of (ViewDetection, ViewDetection)
    """

    image_size: tuple
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rms_px: float
    rms_left_px: float
    rms_right_px: float
    pairs: tuple
    epipolar_rms_px: float
    epipolar_max_px: float
    coverage_left: Coverage
    coverage_right: Coverage
    intrinsics: str
    model: str
    board: BoardSpec
    detections: tuple = field(repr=False, compare=False)

    @property
    def n_used(self) -> int:
        return sum(p.status == "used" for p in self.pairs)

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))


_REGIONS = (("top-left corner", 0, 0), ("top edge", 1, 0), ("top-right corner", 2, 0), ("left edge", 0, 1),
            ("centre", 1, 1), ("right edge", 2, 1), ("bottom-left corner", 0, 2), ("bottom edge", 1, 2),
            ("bottom-right corner", 2, 2))


def coverage(views, image_size, cell: int = 8) -> Coverage:
    """The share of the image inside the corners' hull of at least one view, and the regions with none.

    Parameters
    ----------
    views : iterable of (n, 2) float corner arrays
    image_size : (w, h)
    cell : int
        Mask resolution, px.

    Returns
    -------
    Coverage: ``uncovered`` names the image's thirds ("right third") and ninths ("top-left corner")
    with under 5 % covered.
    """
    import cv2

    w, h = image_size
    mw, mh = max(1, math.ceil(w / cell)), max(1, math.ceil(h / cell))
    mask = np.zeros((mh, mw), np.uint8)
    for c in views:
        c = np.asarray(c, dtype=np.float32).reshape(-1, 2)
        if len(c) >= 3:
            hull = cv2.convexHull(c / cell)
            cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    xs = np.linspace(0, mw, 4).round().astype(int)
    ys = np.linspace(0, mh, 4).round().astype(int)
    frac = np.array([[mask[ys[b]:ys[b + 1], xs[a]:xs[a + 1]].mean() if ys[b + 1] > ys[b] and xs[a + 1] > xs[a]
                      else 0.0 for a in range(3)] for b in range(3)])
    empty = frac < _EMPTY_REGION
    named, taken = [], np.zeros_like(empty)
    for name, col in (("left third", 0), ("right third", 2)):
        if empty[:, col].all():
            named.append(name)
            taken[:, col] = True
    for name, row in (("top third", 0), ("bottom third", 2)):
        if empty[row].all():
            named.append(name)
            taken[row] = True
    for name, a, b in _REGIONS:
        if empty[b, a] and not taken[b, a]:
            named.append(name)
    return Coverage(float(mask.mean()), tuple(named), mask)


def _robust_outliers(errors: np.ndarray, k: float) -> tuple[np.ndarray, float, str]:
    """Which errors are far above the others, the limit (px) and the rule that set it."""
    med = float(np.median(errors))
    mad = MAD_TO_STD * float(np.median(np.abs(errors - med)))
    thr, rule = max((med + k * mad, f"median + {k:g} MAD"), (2.0 * med, "twice the median"),
                    (med + _OUTLIER_FLOOR_PX, f"median + {_OUTLIER_FLOOR_PX:g} px"))
    return errors > thr, thr, rule


def calibrate_stereo(detections, image_size, board: BoardSpec, *, model: str = "5", intrinsics: str = "refine",
                     outlier_k: float = OUTLIER_K) -> StereoCalibration:
    """Calibrate the rig from the detections of :func:`detect_pairs`.

    Parameters
    ----------
    detections : sequence of (ViewDetection, ViewDetection), one per pair
    image_size : (w, h)
    board : BoardSpec
    model : {"5", "8", "rational"}
        Distortion model: 5 coefficients (k1 k2 p1 p2 k3) or the rational model's 8.
    intrinsics : {"refine", "fixed"}
        ``stereoCalibrate`` refines the per-camera intrinsics (``CALIB_USE_INTRINSIC_GUESS``)
        or keeps them (``CALIB_FIX_INTRINSIC``).
    outlier_k : float
        Pairs above median + k MAD of the per-pair errors are dropped (inf: none).

    Raises
    ------
    HandeyeError
        No pair with the board; fewer than :data:`MIN_PAIRS` usable pairs.
    """
    import cv2

    flags_model = _model_flags(model)
    if intrinsics not in ("refine", "fixed"):
        raise HandeyeError(f"intrinsics: expected 'refine' or 'fixed', got {intrinsics!r}")
    obj_all = board.object_points.astype(np.float32)
    n = len(detections)
    status = {}
    for k, (dl, dr) in enumerate(detections):
        if not dl.found and not dr.found:
            status[k] = ("missing", f"left: {dl.reason}; right: {dr.reason}")
        elif not dl.found:
            status[k] = ("missing", f"left: {dl.reason}")
        elif not dr.found:
            status[k] = ("missing", f"right: {dr.reason}")
        else:
            common = np.intersect1d(dl.ids, dr.ids)
            if len(common) < MIN_CHARUCO_CORNERS:
                status[k] = ("missing", f"only {len(common)} corners seen in both views")
    found_any = [k for k, (dl, dr) in enumerate(detections) if dl.found or dr.found]
    if not found_any:
        raise HandeyeError(f"no pair shows the board {board.spec} (in {n} pairs): check --board (inner corners "
                           "for a chessboard, squares for charuco) and that the images show it whole")
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    dropped: dict[int, str] = {}
    while True:
        usable = [k for k in range(n) if k not in status and k not in dropped]
        if len(usable) < MIN_PAIRS:
            raise HandeyeError(f"{len(usable)} of {n} pairs show the board {board.spec} whole in both views, at "
                               f"least {MIN_PAIRS} needed: take more pairs with the board in view of both cameras")

        def views(side):
            ks = [k for k in range(n) if detections[k][side].found and k not in dropped]
            return ([obj_all[detections[k][side].ids] for k in ks], [detections[k][side].corners for k in ks])

        K, D, rms_cam = [], [], []
        for side in (0, 1):
            o, p = views(side)
            rms, Kc, Dc, _, _ = cv2.calibrateCamera(o, p, tuple(image_size), None, None, flags=flags_model,
                                                    criteria=crit)
            K.append(Kc)
            D.append(Dc)
            rms_cam.append(rms)
        obj, pl, pr = [], [], []
        for k in usable:
            dl, dr = detections[k]
            common, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
            obj.append(obj_all[common])
            pl.append(dl.corners[il])
            pr.append(dr.corners[ir])
        flags = flags_model | (cv2.CALIB_USE_INTRINSIC_GUESS if intrinsics == "refine" else cv2.CALIB_FIX_INTRINSIC)
        rms, K1, D1, K2, D2, R, T, _, _, _, _, per_view = cv2.stereoCalibrateExtended(
            obj, pl, pr, K[0].copy(), D[0].copy(), K[1].copy(), D[1].copy(), tuple(image_size), np.eye(3),
            np.zeros((3, 1)), flags=flags, criteria=crit)
        per_pair = np.sqrt(np.mean(np.asarray(per_view, dtype=float).reshape(-1, 2) ** 2, axis=1))
        if dropped or not np.isfinite(outlier_k):
            break
        out, thr, rule = _robust_outliers(per_pair, outlier_k)
        if not out.any():
            break
        med = float(np.median(per_pair))
        for k, e in zip(np.array(usable)[out], per_pair[out]):
            dropped[int(k)] = f"{e:.3f} px, far above the others (median {med:.3f} px; limit {thr:.3f} px = {rule})"
    errors = dict(zip(usable, per_pair))
    pairs = []
    for k in range(n):
        if k in status:
            pairs.append(PairResult(k, *status[k]))
        elif k in dropped:
            pairs.append(PairResult(k, "dropped", dropped[k]))
        else:
            pairs.append(PairResult(k, "used", "", float(errors[k])))
    # rectified epipolar error of the used pairs' corners
    from irhandeye.vision.rig import make_rig

    rig = make_rig(image_size=image_size, K1=K1, D1=D1.reshape(-1), K2=K2, D2=D2.reshape(-1), R=R, T=T.reshape(3),
                   source="stereo calibration")
    dy = np.concatenate([rig.rectify_points(a, "left")[:, 1] - rig.rectify_points(b, "right")[:, 1]
                         for a, b in zip(pl, pr)])
    cov_l = coverage([detections[k][0].corners for k in usable], image_size)
    cov_r = coverage([detections[k][1].corners for k in usable], image_size)
    return StereoCalibration(
        image_size=tuple(int(v) for v in image_size), K1=K1, D1=D1.reshape(-1), K2=K2, D2=D2.reshape(-1), R=R,
        T=T.reshape(3), rms_px=float(rms), rms_left_px=float(rms_cam[0]), rms_right_px=float(rms_cam[1]),
        pairs=tuple(pairs), epipolar_rms_px=float(np.sqrt(np.mean(dy ** 2))),
        epipolar_max_px=float(np.abs(dy).max()), coverage_left=cov_l, coverage_right=cov_r,
        intrinsics=intrinsics, model=model, board=board, detections=tuple(detections))
