"""IR blob segmentation with sub-pixel centres.

One frame, one read of the image, no full-image work in Python:

1. background level and noise from a regular subsample of ~1,700 pixels
   (median and half the 16-84 % spread), and the intensity quantum (the gcd
   of the sample and the peak): every threshold and weight below is a
   multiple of these, so an 8-bit image and its 16-bit copy (x 257), or any
   copy scaled by an integer gain, give the same blobs (:func:`frame_thresholds`);
2. the maximum of every band of 8 rows (one read of the image, nothing
   written): the frame's peak and the few bands holding pixels above
   ``T_0 = bg + k_detect * noise``; the pixels above ``T_0`` in those bands
   only (too many: a flooded frame); of them, those above the detection
   threshold ``bg + max(k_detect * noise, detect_fraction * (peak - bg))`` are
   kept (the second term keeps glowing neighbours apart in bright frames);
3. 8-connected regions on a 1/4-resolution occupancy grid of those pixels (a
   few microseconds instead of a full-resolution labelling);
4. each region is measured on a square window of the full-resolution image:
   area and second moments of the pixels above the threshold, and the centre
   as the intensity centroid of the part above a level ``L``, weights
   ``max(I - L, 0)``: ``L = b + (T_c - bg)``, the contrast ``T_c = bg +
   k_centroid * noise`` over the local background ``b`` (the median of the
   window's outer ring; ``centre_background``, ``centre_fraction``). For a
   blob symmetric about its true centre (saturated or not) these weights are
   symmetric too, so the centroid is unbiased, and a pedestal under the blob
   (the glow of a neighbouring LED) stays out of it; the window must hold
   every pixel above ``L`` (checked on its outer ring).
   Regions that look like two blobs (elongated, hollow), that share their
   window with another region or do not fit in it go through an exact
   connected-component pass on their own ROI.

Steps 1-4 run as one compiled kernel (:func:`_frame_regions`, numba; the
background sample is taken in the same sweep as the band maxima). The same
steps by OpenCV and numpy calls (``cv2.threshold``/``cv2.compare``,
``cv2.findNonZero``, ``cv2.connectedComponents``, the windows' moments as one
float64 matrix product) are the numpy backend (``backend="numpy"``: no
compilation), tested against the kernel; both give the same blobs.

Filters: area, elongation, compactness, and regions touching the image border
are rejected (their centre would be biased).
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass

import numpy as np

from irhandeye.vision.jit import check_backend, njit

__all__ = ["BlobConfig", "Blobs", "detect_blobs", "frame_levels", "frame_thresholds"]


@dataclass(frozen=True)
class BlobConfig:
    """Segmentation settings (pixels, intensities in image units).

    Attributes
    ----------
    k_detect : float
        Detection threshold in noise sigmas above the background.
    detect_fraction : float
        ...or this fraction of (peak - background), whichever is higher; keeps
        glowing neighbours apart in bright frames.
    k_centroid : float
        Centroid weight threshold in noise sigmas above the background
        (capped at half the detection contrast).
    min_area, max_area : int
        Pixels above the detection threshold.
    max_elongation : float
        sqrt of the ratio of the principal second moments.
    min_compactness : float
        area / (4 pi sqrt(det second moments)); 1 for a filled ellipse.
    grid : int
        Cell size of the occupancy grid (power of two).
    max_bright_pixels : int
        Frames with more pixels above the threshold are refused (flooded).
    window_cap : int
        Largest centroid window half-size.
    border : int
        Regions closer than this to the image border are rejected.
    deblend_elongation, deblend_offset_px, deblend_min_area : float, float, int
        A region at least this large whose crest (its pixels within 15 % of
        the peak) lies farther than ``deblend_offset_px`` from its centroid, or
        that is this elongated (though round enough for the shape filter), may
        be two overlapping spots, e.g. a stray glint on an LED: a fit of one
        and of two pixel-integrated Gaussians decides.
    centre_background : {"local", "frame"}
        The centre is the intensity centroid of the blob's part above a level
        ``L``: ``"local"``, ``L = b + max(centre_fraction * (peak - b), T_c -
        bg)``, over the local background ``b`` (the median of the blob's
        window's outer ring), so that the glow of neighbouring LEDs under a
        blob stays out of its centre; ``"frame"``, ``L = T_c`` (``k_centroid``
        noise sigmas over the frame's background ``bg``). Chosen by
        ``benchmarks/bench_centres.py`` over every spot model of the renderer
        (the README's table).
    centre_fraction : float
        A fraction of the blob's height the level does not go below (local background).
    centre_weights : {"level", "background"}
        Weights of that centroid: the intensity above the level, or above the
        local background.
    """

    k_detect: float = 8.0
    detect_fraction: float = 0.12
    k_centroid: float = 4.0
    min_area: int = 3
    max_area: int = 4000
    max_elongation: float = 2.5
    min_compactness: float = 0.55
    grid: int = 4
    max_bright_pixels: int = 60000
    window_cap: int = 32
    border: int = 1
    deblend_elongation: float = 1.35
    deblend_offset_px: float = 1.0
    deblend_min_area: int = 16
    centre_background: str = "local"
    centre_fraction: float = 0.0
    centre_weights: str = "level"


@dataclass(frozen=True, eq=False)
class Blobs:
    """Blobs of one image.

    Attributes
    ----------
    centers : (n, 2) float64
        Sub-pixel centres (x right, y down), pixels of the input image.
    area : (n,) int
        Pixels above the detection threshold.
    peak : (n,) float
        Highest pixel value.
    background, noise, threshold : float
        Frame statistics used.
    rejected : int
        Regions refused by the filters (area, shape, border).
    flooded : bool
        Too many bright pixels: nothing detected.
    """

    centers: np.ndarray
    area: np.ndarray
    peak: np.ndarray
    background: float
    noise: float
    threshold: float
    rejected: int = 0
    flooded: bool = False

    def __len__(self) -> int:
        return len(self.centers)


def _empty(bg, noise, thr, rejected=0, flooded=False) -> Blobs:
    return Blobs(np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), float(bg), float(noise), float(thr),
                 rejected, flooded)


def frame_levels(image: np.ndarray) -> tuple[float, float, int]:
    """Background level, noise sigma and intensity quantum of a dark IR frame.

    Median and half the 16-84 % spread of a regular subsample of ~1,700 pixels
    (every 16th pixel of every 16th row at 752x582), and the quantum: the
    greatest common divisor of the sample and the frame's peak (1 for a native
    image, 257 for an 8-bit image stored as 16-bit, ``g`` for one scaled by an
    integer gain ``g``; 1 when everything is 0). Every threshold of
    :func:`detect_blobs` is a multiple of these, so images that differ by an
    integer gain give the same blobs.
    """
    h, w = image.shape
    step = max(16, int(np.sqrt(h * w / 1700.0)))
    sub = image[::step, ::step].ravel()
    n = sub.size
    k16, k50, k84 = int(0.16 * n), n // 2, int(0.84 * n)
    part = np.partition(sub, (k16, k50, k84))
    q = int(np.gcd.reduce(sub.astype(np.int64), initial=int(image.max())))
    return float(part[k50]), 0.5 * (float(part[k84]) - float(part[k16])), max(q, 1)


def frame_thresholds(bg: float, noise: float, quantum: int, peak: float, cfg: "BlobConfig"):
    """``thr0, thr, tc`` of :func:`detect_blobs`: the first-pass, detection and centroid
    thresholds (image units) from the frame's levels (:func:`frame_levels`) and peak.

    The noise is floored at half a quantum and the contrasts at 3 quanta (a frame
    with a flat background measures no noise at all), so the thresholds scale with
    the image."""
    noise_f = max(noise, 0.5 * quantum)
    thr0 = bg + max(cfg.k_detect * noise_f, 3.0 * quantum)
    contrast = max(cfg.k_detect * noise_f, cfg.detect_fraction * (peak - bg), 3.0 * quantum)
    return thr0, bg + contrast, bg + min(cfg.k_centroid * noise_f, 0.5 * contrast)


def detect_blobs(image, config: BlobConfig | None = None, *, backend: str = "compiled") -> Blobs:
    """Find bright blobs and their sub-pixel centres.

    Parameters
    ----------
    image : (h, w) uint8 or uint16 ndarray
        A dark IR frame with bright blobs.
    config : BlobConfig, optional
    backend : {"compiled", "numpy"}
        Steps 1-4 by the numba kernel, or by OpenCV and numpy calls (the same
        blobs; no compilation: the first frames of an install run on it).

    Returns
    -------
    Blobs
        Centres in the pixel convention of OpenCV (pixel centres at integer
        coordinates).
    """
    return _detect(image, config or BlobConfig(), check_backend(backend) == "compiled")


def _detect(image, cfg: BlobConfig, compiled: bool) -> Blobs:
    """:func:`detect_blobs`; steps 1-4 by the compiled kernel (``compiled``) or by
    OpenCV and numpy calls (the numpy backend)."""
    import cv2

    img = image
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise HandeyeError(f"image: expected a 2-D uint8 or uint16 array, got {img.dtype} shape {img.shape}")
    if compiled:
        return _detect_compiled(img, cfg)
    H, W = img.shape
    # 1) the maximum of every band of _BAND rows (one pass over the image, nothing
    #    written): the frame's peak, and the few bands that hold bright pixels;
    #    it streams the image into the cache, so the background samples come cheap
    hb = H // _BAND
    bmax = img[:hb * _BAND].reshape(hb, _BAND * W).max(1)
    if hb * _BAND < H:
        bmax = np.append(bmax, img[hb * _BAND:].max())
    peak = float(bmax.max())
    bg, noise, quantum = frame_levels(img)
    # 2) the threshold rises with the peak (keeps glowing neighbours apart in bright frames)
    thr0, thr, tc = frame_thresholds(bg, noise, quantum, peak, cfg)
    if peak <= thr0:
        return _empty(bg, noise, thr0)
    bands = np.flatnonzero(bmax > thr0)
    rows = (bands[:, None] * _BAND + _BAND_ROWS).ravel()
    if rows[-1] >= H:
        rows = rows[rows < H]
    sub = img[rows]
    if img.dtype == np.uint8:
        _, mask = cv2.threshold(sub, thr0, 255, cv2.THRESH_BINARY)
    else:
        mask = cv2.compare(sub, thr0, cv2.CMP_GT)
    pts = cv2.findNonZero(mask)
    if pts is None:
        return _empty(bg, noise, thr0)
    if len(pts) > cfg.max_bright_pixels:
        return _empty(bg, noise, thr0, flooded=True)
    pts = pts.reshape(-1, 2)
    if thr > thr0:
        pts = pts[sub[pts[:, 1], pts[:, 0]] > thr]
        if len(pts) == 0:
            return _empty(bg, noise, thr)

    # -- regions on the occupancy grid ------------------------------------
    sh = int(cfg.grid).bit_length() - 1
    g = 1 << sh
    gx = pts[:, 0] >> sh
    rpb = _BAND >> sh  # grid rows per band
    if rpb >= 1 and _BAND == rpb << sh:
        # compact grid: the bright bands only, consecutive bands adjacent, one empty
        # band between the others (the same regions as on the full grid, at a
        # fraction of its size); the few bands in plain Python
        bl = bands.tolist()
        first = []  # compact grid row of each band's first row
        shl = []  # per compact band: grid rows removed above it
        prev = None
        for bd in bl:
            if prev is not None and bd > prev + 1:
                shl.append(0)  # the empty band
            first.append(len(shl) * rpb)
            shl.append((bd - len(shl)) * rpb)
            prev = bd
        yy = pts[:, 1]
        gy = np.array(first)[yy >> _BAND_SHIFT] + ((yy & (_BAND - 1)) >> sh)
        grid = np.zeros((len(shl) * rpb + 1, (W >> sh) + 1), np.uint8)
    else:
        gy = rows[pts[:, 1]] >> sh
        grid = np.zeros(((H >> sh) + 1, (W >> sh) + 1), np.uint8)
        shl = None
    grid[gy, gx] = 255
    nlab, lab = cv2.connectedComponents(grid, connectivity=8, ltype=cv2.CV_32S)
    cells = cv2.findNonZero(grid).reshape(-1, 2)
    lbs = lab[cells[:, 1], cells[:, 0]]
    if len(cells) <= 48:
        # cell boxes per region: a plain loop over the few dozen occupied cells
        # beats numpy's per-call cost here
        cb = [[1 << 30, 1 << 30, -1, -1] for _ in range(nlab - 1)]
        for (cx, cy), lb in zip(cells.tolist(), lbs.tolist()):
            r = cb[lb - 1]
            if cx < r[0]:
                r[0] = cx
            if cx > r[2]:
                r[2] = cx
            if cy < r[1]:
                r[1] = cy
            if cy > r[3]:
                r[3] = cy
    else:
        # many cells (large spots): per-label reductions over the cells sorted by label
        o = np.argsort(lbs, kind="stable")
        cs = cells[o]
        starts = np.searchsorted(lbs[o], np.arange(1, nlab))
        cb = np.stack([np.minimum.reduceat(cs[:, 0], starts), np.minimum.reduceat(cs[:, 1], starts),
                       np.maximum.reduceat(cs[:, 0], starts), np.maximum.reduceat(cs[:, 1], starts)], 1).tolist()
    if shl is not None:  # back to rows of the full grid
        for r in cb:
            r[1] += shl[r[1] // rpb]
            r[3] += shl[r[3] // rpb]
    # pixel boxes (inclusive) of each region
    boxes = [(x0 * g, y0 * g, min(x1 * g + g - 1, W - 1), min(y1 * g + g - 1, H - 1)) for x0, y0, x1, y1 in cb]
    limit = 2 * cfg.window_cap - 6
    keep = [bx for bx in boxes if max(bx[2] - bx[0], bx[3] - bx[1]) + 1 <= limit]
    rejected = len(boxes) - len(keep)
    if not keep:
        return _empty(bg, noise, thr, rejected)
    res = _measure(img, keep, boxes, thr, tc, cfg, W, H, bg)
    return _assemble(res, bg, noise, thr, rejected)


_BASES: dict = {}
#: Rows per band of the first pass (band maxima).
_BAND_SHIFT = 3
_BAND = 1 << _BAND_SHIFT
_BAND_ROWS = np.arange(_BAND)


def _bases(h: int, W: int):
    """Flat offsets and moment bases of a (2h+1)^2 window in an image of width W."""
    key = (h, W)
    b = _BASES.get(key)
    if b is None:
        off = np.arange(-h, h + 1)
        dy, dx = np.meshgrid(off, off, indexing="ij")
        dx = dx.ravel().astype(np.float64)
        dy = dy.ravel().astype(np.float64)
        flat = (dy * W + dx).astype(np.int64)
        ring = ((np.abs(dx) == h) | (np.abs(dy) == h)).astype(np.float64)
        B = np.stack([np.ones_like(dx), dx, dy, dx * dx, dy * dy, dx * dy, ring], 1)
        b = (flat, B)
        if len(_BASES) > 64:
            _BASES.clear()
        _BASES[key] = b
    return b


def _measure(img, boxes, all_boxes, thr, tc, cfg, W, H, bg_level=0.0):
    """Measure candidate regions on square windows around their boxes (copied into one array).

    ``boxes`` and ``all_boxes`` are lists of inclusive pixel boxes ``(x0, y0, x1, y1)``.

    Regions whose window leaves the image, holds another region, or does not
    hold the whole blob (weight on its outer ring) go to the exact per-ROI path.
    Returns (accepted rows (cx, cy, area, peak), extra rows from the exact path, rejected count).
    The per-region arithmetic is plain Python: for the handful of regions of
    a frame it costs less than numpy's per-call overhead.
    """
    bl = boxes
    others = all_boxes
    cen = [((x0 + x1) // 2, (y0 + y1) // 2, max(x1 - (x0 + x1) // 2, y1 - (y0 + y1) // 2)) for x0, y0, x1, y1 in bl]
    h = int(min(max(c[2] for c in cen) + 5, cfg.window_cap))
    b = cfg.border
    fast, slow = [], []
    for k, (ix, iy, _) in enumerate(cen):
        inside = ix - h >= b and iy - h >= b and ix + h < W - b and iy + h < H - b
        wx0, wx1, wy0, wy1 = ix - h, ix + h, iy - h, iy + h
        hits = 0
        for ox0, oy0, ox1, oy1 in others:
            if ox0 <= wx1 and ox1 >= wx0 and oy0 <= wy1 and oy1 >= wy0:
                hits += 1
        (fast if inside and hits == 1 else slow).append(k)
    out = []
    rejected = 0
    if fast:
        _, B = _bases(h, W)
        nf = len(fast)
        win = np.empty((nf, 2 * h + 1, 2 * h + 1), np.float64)
        for j, k in enumerate(fast):
            ix, iy, _ = cen[k]
            win[j] = img[iy - h:iy + h + 1, ix - h:ix + h + 1]
        patch = win.reshape(nf, -1)
        # three weightings of every window, one product with the moment bases:
        # max(I - T_c, 0); the pixels above the threshold; the top 15 % of the window
        # (a saturated plateau, or the crest of one spot: at the spot's centre unless
        # a second spot overlaps)
        Z = np.empty((3, nf, patch.shape[1]), np.float64)
        pmax = patch.max(1)
        local, frac, offset = _centre_args(cfg)
        if local:  # the level from the window's peak and the median of its outer ring
            bl = np.median(patch[:, B[:, 6] > 0], axis=1)
            lev = bl + np.maximum(frac * (pmax - bl), tc - bg_level)
            off = bl + offset * (lev - bl)
            np.subtract(patch, off[:, None], out=Z[0])
            Z[0][patch <= lev[:, None]] = 0.0
        else:
            np.subtract(patch, tc, out=Z[0])
            np.maximum(Z[0], 0, out=Z[0])
        np.greater(patch, thr, out=Z[1])
        np.greater_equal(patch, (pmax - 0.15 * (pmax - tc))[:, None], out=Z[2])
        mom = (Z.reshape(3 * nf, -1) @ B).tolist()  # 1, dx, dy, dx^2, dy^2, dx dy, ring
        mw = [(r[0], r[1], r[2], r[6]) for r in mom[:nf]]  # m0, sum dx w, sum dy w, ring weight
        md = [r[:6] for r in mom[nf:2 * nf]]
        crest = [r[:3] for r in mom[2 * nf:]]
        peaks = pmax.tolist()
        max_e2 = cfg.max_elongation ** 2
        for j, (k, (m0, sx, sy, ring), (a, dx, dy, dxx, dyy, dxy), pk) in enumerate(zip(fast, mw, md, peaks)):
            # every window holds its own region's pixels (> thr > tc): m0 > 0 and a >= 1
            ok = cfg.min_area <= a <= cfg.max_area and ring <= 1e-3 * m0 and m0 > 0
            if ok and a >= 8:
                # the kernel's own Python source (one shape filter for both backends)
                ok, cxx, cyy, cxy, lam1, lam2 = _region_shape.py_func(
                    float(a), float(dx), float(dy), float(dxx), float(dyy), float(dxy), float(max_e2),
                    float(cfg.min_compactness))
                if ok and a >= cfg.deblend_min_area:
                    # the brightest pixel (the middle of a saturated plateau) of one spot is
                    # at its centroid; far from it, or an elongated region: maybe two spots
                    nt, tx, ty = crest[j]
                    off_x, off_y = tx / nt, ty / nt
                    two = (off_x - sx / m0) ** 2 + (off_y - sy / m0) ** 2 > cfg.deblend_offset_px ** 2 or \
                        lam1 > cfg.deblend_elongation ** 2 * lam2
                else:
                    two = False
                if two:
                    ix, iy, _ = cen[k]
                    split = _deblend(img, ix, iy, h, bg_level, tc, (ix + sx / m0, iy + sy / m0),
                                     (cxx, cyy, cxy, lam1, lam2), W, H)
                    if split is not None:
                        out.extend((x, y, a, pk) for x, y in split)
                        continue
            if ok:
                ix, iy, _ = cen[k]
                out.append((ix + sx / m0, iy + sy / m0, a, pk))
            elif cfg.min_area <= a <= 2 * cfg.max_area:
                slow.append(k)  # merged pair or larger than its window: exact path
            else:
                rejected += 1
    extra = []
    for k in slow:
        ix, iy, hr = cen[k]
        hk = int(min(max(hr + 5, 2 * hr + 2), cfg.window_cap))
        found, rej = _exact_regions(img, thr, tc, ix - hk, iy - hk, ix + hk, iy + hk, cfg, W, H, bg_level)
        extra.extend(found)
        rejected += rej
    return out, extra, rejected


def _deblend(img, ix, iy, h, bg, tc, c0, moments, W, H):
    """Two overlapping spots or one? Fit one and two pixel-integrated Gaussians.

    Saturated pixels are left out of the fit (they only bound the signal). The
    fit runs on ``(I - bg) / (tc - bg)``: the same numbers at any gain of the image.
    Returns the two centres when two spots explain the window far better
    (residual below half of the single spot's) and lie more than 1 px apart;
    otherwise None (keep the centroid).
    """
    from scipy.optimize import least_squares
    from scipy.special import ndtr

    x0, x1 = max(ix - h, 0), min(ix + h + 1, W)
    y0, y1 = max(iy - h, 0), min(iy + h + 1, H)
    raw = img[y0:y1, x0:x1]
    # saturated: at full scale (of the image's quantum: an 8-bit image x 256 saturates at 255 x 256)
    top = np.iinfo(img.dtype).max
    q = max(int(np.gcd.reduce(raw.astype(np.int64).ravel())), 1)
    use = raw < top - top % q
    roi = (raw.astype(np.float64) - bg) / max(tc - bg, 1e-300)
    bg = 0.0
    xs = np.arange(x0, x1, dtype=np.float64)
    ys = np.arange(y0, y1, dtype=np.float64)
    data = roi[use]

    def spots(p, k):
        # p: (cx, cy, energy, sigma) per spot, then the background
        m = np.full(roi.shape, p[4 * k])
        for j in range(k):
            cx, cy, a, sg = p[4 * j], p[4 * j + 1], p[4 * j + 2], abs(p[4 * j + 3]) + 0.3
            gx = ndtr((xs + 0.5 - cx) / sg) - ndtr((xs - 0.5 - cx) / sg)
            gy = ndtr((ys + 0.5 - cy) / sg) - ndtr((ys - 0.5 - cy) / sg)
            m += a * np.outer(gy, gx)
        return m[use] - data

    cxx, cyy, cxy, lam1, lam2 = moments
    ang = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    e = np.array([np.cos(ang), np.sin(ang)])
    sig = max(np.sqrt(lam2) * 0.8, 0.7)
    energy = max(float((roi - bg).clip(0).sum()), 1.0)
    one = least_squares(spots, [c0[0], c0[1], energy, sig, bg], args=(1,), method="lm", max_nfev=400)
    d = np.sqrt(max(lam1 - lam2, 0.25))
    p2 = [c0[0] + d * e[0], c0[1] + d * e[1], 0.5 * energy, sig, c0[0] - d * e[0], c0[1] - d * e[1], 0.5 * energy,
          sig, bg]
    two = least_squares(spots, p2, args=(2,), method="lm", max_nfev=1200)
    a1, a2 = two.x[2], two.x[6]
    sep = np.hypot(two.x[0] - two.x[4], two.x[1] - two.x[5])
    inside = all(x0 <= two.x[i] < x1 and y0 <= two.x[i + 1] < y1 for i in (0, 4))
    if two.success and inside and a1 > 0 and a2 > 0 and sep > 1.0 and two.cost < 0.5 * one.cost and \
            _two_peaks(two.x):
        return [(float(two.x[0]), float(two.x[1])), (float(two.x[4]), float(two.x[5]))]
    return None


def _two_peaks(p) -> bool:
    """Whether two fitted spots ``p`` (``cx, cy, energy, sigma`` each, as :func:`_deblend`'s) make
    two peaks: a dip of at least 5 % between their centres. One spot that is no Gaussian (a
    saturated or elongated disk) fits two overlapping Gaussians better than one, without a dip."""
    s = np.linspace(0.0, 1.0, 41)
    x = p[0] + s * (p[4] - p[0])
    y = p[1] + s * (p[5] - p[1])
    v = np.zeros_like(s)
    for j in (0, 4):
        sg = abs(p[j + 3]) + 0.3
        v += p[j + 2] / (sg * sg) * np.exp(-0.5 * ((x - p[j]) ** 2 + (y - p[j + 1]) ** 2) / (sg * sg))
    return bool(v.min() < 0.95 * min(v[0], v[-1]))


def _assemble(res, bg, noise, thr, rejected) -> Blobs:
    out, extra, rej = res
    rows = np.array(out + list(extra), dtype=np.float64).reshape(-1, 4)
    if extra and len(rows) > 1:
        # a blob found twice (the exact path's ROI holds a neighbour): keep the first
        d = np.abs(rows[:, None, :2] - rows[None, :, :2]).max(-1)
        d[np.tril_indices(len(rows))] = np.inf
        rows = rows[~(d < 0.5).any(0)]
    return Blobs(rows[:, :2].copy(), rows[:, 2].astype(int), rows[:, 3].copy(), float(bg), float(noise), float(thr),
                 int(rejected + rej))


def _exact_regions(img, thr, tc, x0, y0, x1, y1, cfg, W, H, bg):
    """Exact connected regions above ``thr`` in a ROI, each centred on its own
    region above ``tc`` (or above ``thr`` where neighbours merge at ``tc``)."""
    import cv2

    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, W - 1), min(y1, H - 1)
    roi = img[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    n, lab, stats, _ = cv2.connectedComponentsWithStats((roi > thr).astype(np.uint8), connectivity=8)
    local, frac, offset = _centre_args(cfg)
    if not local:
        _, lablo = cv2.connectedComponents((roi > tc).astype(np.uint8), connectivity=8)
    found, rejected = [], 0
    h, w = roi.shape
    for k in range(1, n):
        a = int(stats[k, cv2.CC_STAT_AREA])
        sx, sy, sw, shh = (int(v) for v in stats[k, :4])
        ys, xs = np.nonzero(lab == k)
        gx0, gy0 = x0 + sx, y0 + sy
        touches = gx0 < cfg.border or gy0 < cfg.border or gx0 + sw > W - cfg.border or gy0 + shh > H - cfg.border
        # region cut by the ROI (not the image): it belongs to another window
        cut = (sx == 0 and x0 > 0) or (sy == 0 and y0 > 0) or (sx + sw == w and x1 < W - 1) or \
              (sy + shh == h and y1 < H - 1)
        if touches or cut or not (cfg.min_area <= a <= cfg.max_area):
            rejected += 0 if cut else 1
            continue
        xf, yf = xs.astype(float), ys.astype(float)
        cov = np.cov(np.stack([xf, yf]), bias=True) + np.eye(2) / 12.0 if a > 1 else np.eye(2) / 12.0
        ev = np.linalg.eigvalsh(cov)
        if a >= 8 and (np.sqrt(ev[1] / max(ev[0], 1e-12)) > cfg.max_elongation
                       or a / (4 * np.pi * np.sqrt(max(np.linalg.det(cov), 1e-12))) < cfg.min_compactness):
            rejected += 1
            continue
        if local:  # the level of the region: its peak over the median of the ring 3 px outside its box
            bx0, by0, bx1, by1 = max(sx - 3, 0), max(sy - 3, 0), min(sx + sw + 2, w - 1), min(sy + shh + 2, h - 1)
            ring = np.concatenate([roi[by0, bx0:bx1 + 1], roi[by1, bx0:bx1 + 1], roi[by0 + 1:by1, bx0],
                                   roi[by0 + 1:by1, bx1]])
            bl = float(np.median(ring))
            top = int(np.argmax(roi[ys, xs]))
            lev = bl + max(frac * (float(roi[ys[top], xs[top]]) - bl), tc - bg)
            off = bl + offset * (lev - bl)
            _, lablo = cv2.connectedComponents((roi > lev).astype(np.uint8), connectivity=8)
            own_lo = lablo == lablo[ys[top], xs[top]]
        else:
            lev = off = tc
            own_lo = lablo == lablo[ys[0], xs[0]]
        # the low-level region must hold this region only and not reach the ROI edge
        others = np.unique(lab[own_lo])
        lo_ok = len(others) <= 2 and not (own_lo[0].any() or own_lo[-1].any() or own_lo[:, 0].any()
                                         or own_lo[:, -1].any())
        if lo_ok:
            yy, xx = np.nonzero(own_lo)
            wts = roi[yy, xx] - off
        else:
            yy, xx = ys, xs
            wts = roi[yy, xx] - max(thr, lev) if local else roi[yy, xx] - thr
            keep = wts > 0
            yy, xx, wts = yy[keep], xx[keep], wts[keep]
        s = wts.sum()
        if not s > 0:  # no pixel above its local background's level: a bump on a neighbour's halo
            rejected += 1
            continue
        found.append((x0 + (wts @ xx) / s, y0 + (wts @ yy) / s, a, float(roi[ys, xs].max())))
    return found, rejected


def _detect_compiled(img, cfg: BlobConfig) -> Blobs:
    """:func:`detect_blobs` in one call of :func:`_frame_regions`; the rare regions
    that may be two spots or need the exact pass go through :func:`_deblend` and
    :func:`_exact_regions` as in the reference path."""
    if not img.flags.c_contiguous:
        img = np.ascontiguousarray(img)
    H, W = img.shape
    args = _KERNEL_ARGS.get(cfg)
    if args is None:
        args = _kernel_args(cfg)
    step = max(16, int(np.sqrt(H * W / 1700.0)))  # as frame_levels
    code, rows, h, rejected, bg, noise, thr0, thr, tc = _frame_regions(img, step, *args)
    if code == _DARK:
        return _empty(bg, noise, thr0)
    if code == _FLOODED:
        return _empty(bg, noise, thr0, flooded=True)
    if code == _NOTHING:
        return _empty(bg, noise, thr)
    if code == _ALL_TOO_LARGE:
        return _empty(bg, noise, thr, int(rejected))
    status = rows[:, 0]
    if not (status != _ACCEPTED).any():
        return Blobs(rows[:, 1:3].copy(), rows[:, 3].astype(int), rows[:, 4].copy(), float(bg), float(noise),
                     float(thr), int(rejected))
    out, slow = [], []
    for r in rows.tolist():
        st, cx, cy, a, pk, ix, iy, hr = r[:8]
        ix, iy = int(ix), int(iy)
        if st == _DEBLEND:
            split = _deblend(img, ix, iy, h, bg, tc, (cx, cy), tuple(r[8:13]), W, H)
            if split is not None:
                out.extend((x, y, a, pk) for x, y in split)
                continue
        if st == _ACCEPTED or st == _DEBLEND:
            out.append((cx, cy, a, pk))
        elif st == _SLOW:
            slow.append((ix, iy, int(hr)))
        else:
            rejected += 1
    extra = []
    for ix, iy, hr in slow:
        hk = int(min(max(hr + 5, 2 * hr + 2), cfg.window_cap))
        found, rej = _exact_regions(img, thr, tc, ix - hk, iy - hk, ix + hk, iy + hk, cfg, W, H, bg)
        extra.extend(found)
        rejected += rej
    return _assemble((out, extra, 0), bg, noise, thr, rejected)


#: :func:`_scan_regions` frame codes and region states.
_REGIONS, _FLOODED, _NOTHING, _ALL_TOO_LARGE, _DARK = 0, 1, 2, 3, 4
_ACCEPTED, _DEBLEND, _SLOW, _REJECTED = 0.0, 1.0, 2.0, 3.0
_KERNEL_ARGS: dict = {}


def _centre_args(cfg: BlobConfig) -> tuple[float, float, float]:
    """``(centre_local, centre_fraction, centre_offset)`` of the kernels: 1 for the local
    background's level, the level's least fraction of the blob's height, and the weights'
    offset as a fraction of the way from the background to the level."""
    if cfg.centre_weights not in ("level", "background"):
        raise HandeyeError(f"centre_weights: expected level or background, got {cfg.centre_weights!r}")
    if cfg.centre_background not in ("local", "frame"):
        raise HandeyeError(f"centre_background: expected local or frame, got {cfg.centre_background!r}")
    f = float(cfg.centre_fraction)
    if not 0.0 <= f < 1.0:
        raise HandeyeError(f"centre_fraction: expected a number in [0, 1), got {cfg.centre_fraction!r}")
    return float(cfg.centre_background == "local"), f, 1.0 if cfg.centre_weights == "level" else 0.0


def _kernel_args(cfg: BlobConfig) -> tuple:
    """The scalar arguments of :func:`_frame_regions` after the image and the sample step (cached)."""
    args = (float(cfg.k_detect), float(cfg.detect_fraction), float(cfg.k_centroid), _BAND_SHIFT,
            int(cfg.grid).bit_length() - 1, int(cfg.max_bright_pixels), int(cfg.border), int(cfg.window_cap),
            float(cfg.min_area), float(cfg.max_area), float(cfg.max_elongation) ** 2, float(cfg.min_compactness),
            float(cfg.deblend_min_area), float(cfg.deblend_offset_px) ** 2, float(cfg.deblend_elongation) ** 2,
            *_centre_args(cfg))
    if len(_KERNEL_ARGS) > 64:
        _KERNEL_ARGS.clear()
    _KERNEL_ARGS[cfg] = args
    return args


@njit
def _region_shape(a, dx, dy, dxx, dyy, dxy, max_e2, min_compactness):
    """Shape filter of a region from its pixel sums (area a, first and second moments about the window
    origin, pixel-integrated: +1/12 per axis). Returns (passes the elongation and compactness filters,
    cxx, cyy, cxy, larger and smaller principal variance)."""
    mx, my = dx / a, dy / a
    cxx = dxx / a - mx * mx + 1.0 / 12.0
    cyy = dyy / a - my * my + 1.0 / 12.0
    cxy = dxy / a - mx * my
    det = max(cxx * cyy - cxy * cxy, 1e-12)
    half_tr = 0.5 * (cxx + cyy)
    disc = max(half_tr * half_tr - det, 0.0) ** 0.5
    lam1, lam2 = half_tr + disc, max(half_tr - disc, 1e-12)
    ok = lam1 <= max_e2 * lam2 and a >= min_compactness * 4.0 * np.pi * det ** 0.5
    return ok, cxx, cyy, cxy, lam1, lam2


@njit
def _order_statistics(sample, ks):
    """The ``ks[j]``-th smallest values of ``sample`` (integers in [0, 65536), ``ks``
    ascending), as ``np.partition`` would place them: a two-level radix select, the
    high bytes, then the low bytes of the (at most ``len(ks)``) buckets that hold them.
    Four interleaved histograms keep a flat background (every sample in one bin) from
    serialising the counts."""
    n = sample.shape[0]
    nk = ks.shape[0]
    hist = np.zeros((4, 256), np.int64)
    for i in range(n):
        hist[i & 3, sample[i] >> 8] += 1
    bucket = np.empty(nk, np.int64)
    rank = np.empty(nk, np.int64)  # rank of ks[j] within its bucket
    b = 0
    below = 0
    for j in range(nk):
        while below + hist[0, b] + hist[1, b] + hist[2, b] + hist[3, b] <= ks[j]:
            below += hist[0, b] + hist[1, b] + hist[2, b] + hist[3, b]
            b += 1
        bucket[j] = b
        rank[j] = ks[j] - below
    lo = np.zeros((nk, 4, 256), np.int64)
    for i in range(n):
        v = sample[i]
        hb = v >> 8
        for j in range(nk):
            if hb == bucket[j]:
                lo[j, i & 3, v & 255] += 1
                break  # the first of equal buckets holds the counts
    out = np.empty(nk, np.int64)
    for j in range(nk):
        u = j
        while u > 0 and bucket[u - 1] == bucket[j]:
            u -= 1
        c = 0
        below = 0
        while below + lo[u, 0, c] + lo[u, 1, c] + lo[u, 2, c] + lo[u, 3, c] <= rank[j]:
            below += lo[u, 0, c] + lo[u, 1, c] + lo[u, 2, c] + lo[u, 3, c]
            c += 1
        out[j] = (bucket[j] << 8) | c
    return out


@njit
def _frame_regions(img, step, k_detect, detect_fraction, k_centroid, band_shift, sh, max_bright, border, window_cap,
                   min_area, max_area, max_e2, min_compactness, deblend_min_area, deblend_off2, deblend_e2,
                   centre_local, centre_fraction, centre_offset):
    """Steps 1-4 of :func:`detect_blobs`, compiled: one sweep over the image (two row
    streams, the top and the bottom half in turn) for the band maxima that also collects
    the background sample (every ``step``-th pixel of every
    ``step``-th row, as :func:`frame_levels`), the frame statistics and thresholds by
    the reference's arithmetic, then :func:`_scan_regions` on the bright bands.

    Returns
    -------
    code, rows, h, rejected : as :func:`_scan_regions`, and ``_DARK`` when no pixel
        exceeds ``thr0``.
    bg, noise, thr0, thr, tc : float, the frame statistics and thresholds.
    """
    H, W = img.shape
    band = 1 << band_shift
    nb = (H + band - 1) >> band_shift
    bmax = np.zeros(nb, img.dtype)
    sample = np.empty(((H + step - 1) // step) * ((W + step - 1) // step), img.dtype)
    ns = 0
    # two streams, a row of the top half and one of the bottom half in turn: twice
    # the reads in flight of one stream (on a cold cache the sweep waits on memory)
    half = (nb + 1) // 2
    for jj in range(half):
        for yy in range(band):
            for j in (jj, jj + half):
                y = j * band + yy
                if j >= nb or y >= H:
                    continue
                r = img[y]
                m = bmax[j]
                for x in range(W):  # (this form of the maximum is vectorised)
                    v = r[x]
                    m = m if m >= v else v
                bmax[j] = m
                if y % step == 0:
                    for x in range(0, W, step):
                        sample[ns] = r[x]
                        ns += 1
    peak = 0.0
    for j in range(nb):
        peak = max(peak, float(bmax[j]))
    k16, k50, k84 = int(0.16 * ns), ns // 2, int(0.84 * ns)
    q = _order_statistics(sample[:ns], np.array([k16, k50, k84]))
    bg = float(q[1])
    noise = 0.5 * (float(q[2]) - float(q[0]))
    # the quantum: gcd of the sample and the peak (as frame_levels)
    quantum = int(peak)
    for i in range(ns):
        if quantum == 1:
            break
        a, b = quantum, int(sample[i])
        while b != 0:
            a, b = b, a % b
        quantum = a
    quantum = max(quantum, 1)
    noise_f = max(noise, 0.5 * quantum)
    thr0 = bg + max(k_detect * noise_f, 3.0 * quantum)
    contrast = max(k_detect * noise_f, detect_fraction * (peak - bg), 3.0 * quantum)
    thr = bg + contrast
    tc = bg + min(k_centroid * noise_f, 0.5 * contrast)
    if peak <= thr0:
        return _DARK, np.zeros((0, 13)), 0, 0, bg, noise, thr0, thr, tc
    nbright = 0
    for j in range(nb):
        nbright += bmax[j] > thr0
    bands = np.empty(nbright, np.int64)
    nbright = 0
    for j in range(nb):
        if bmax[j] > thr0:
            bands[nbright] = j
            nbright += 1
    code, rows, h, rejected = _scan_regions(img, bands, bg, thr0, thr, tc, band_shift, sh, max_bright, border,
                                            window_cap, min_area, max_area, max_e2, min_compactness,
                                            deblend_min_area, deblend_off2, deblend_e2, centre_local,
                                            centre_fraction, centre_offset)
    return code, rows, h, rejected, bg, noise, thr0, thr, tc


@njit
def _scan_regions(img, bands, bg, thr0, thr, tc, band_shift, sh, max_bright, border, window_cap, min_area, max_area,
                  max_e2, min_compactness, deblend_min_area, deblend_off2, deblend_e2, centre_local, centre_fraction,
                  centre_offset):
    """Steps 2-4 of :func:`detect_blobs` for the bright bands ``bands`` (band index, ascending).

    The same rules as the reference path (``cv2.threshold``, ``cv2.findNonZero``,
    ``cv2.connectedComponents`` on the compact occupancy grid, ``_measure``'s
    windows), in one pass: per band, the column maxima of its rows (vectorised),
    then the columns above ``thr0`` only, pixel by pixel, marking grid cells of
    pixels above ``thr``; 8-connected regions of the cells by flood fill; and
    each region's window moments in float64 straight from the image.

    Returns
    -------
    code : int
        ``_REGIONS``, or ``_FLOODED`` (more than ``max_bright`` pixels above
        ``thr0``), ``_NOTHING`` (no pixel above ``thr``), ``_ALL_TOO_LARGE``.
    rows : (k, 13) float64
        Per region that fits a window: state (``_ACCEPTED``, ``_DEBLEND``: maybe two
        spots, ``_SLOW``: exact pass, ``_REJECTED``), centre x, y (pixels), area,
        peak, window centre ix, iy, box half-size, then the pixel second moments
        cxx, cyy, cxy and their eigenvalues lam1 >= lam2 (px^2; for ``_DEBLEND``).
    h : int
        Half-size of the common window.
    rejected : int
        Regions too large for a window.
    """
    H, W = img.shape
    band = 1 << band_shift
    g = 1 << sh
    rpb = band >> sh
    nb = bands.shape[0]
    # compact grid: the bright bands, one empty band between non-consecutive ones
    first = np.empty(nb, np.int64)
    shl = np.zeros(2 * nb + 1, np.int64)  # per compact band: grid rows removed above it
    ncb = 0
    for j in range(nb):
        if j > 0 and bands[j] > bands[j - 1] + 1:
            ncb += 1  # the empty band (shift 0, never occupied)
        first[j] = ncb * rpb
        shl[ncb] = (bands[j] - ncb) * rpb
        ncb += 1
    GH = ncb * rpb + 1
    GW = (W >> sh) + 1
    grid = np.zeros((GH, GW), np.int32)  # 0 empty, -1 occupied, > 0 region label
    cells = np.empty(GH * GW, np.int64)  # occupied cells, gy * GW + gx
    ncell = 0
    cm = np.empty(W, img.dtype)
    nbright = 0
    for j in range(nb):
        y0 = bands[j] * band
        y1 = min(y0 + band, H)
        for x in range(W):
            cm[x] = img[y0, x]
        for y in range(y0 + 1, y1):
            for x in range(W):  # (this form of the maximum is vectorised)
                v = img[y, x]
                c = cm[x]
                cm[x] = c if c >= v else v
        for x in range(W):
            if cm[x] > thr0:
                gx = x >> sh
                for y in range(y0, y1):
                    v = img[y, x]
                    if v > thr0:
                        nbright += 1
                        if v > thr:
                            gy = first[j] + ((y - y0) >> sh)
                            if grid[gy, gx] == 0:
                                grid[gy, gx] = -1
                                cells[ncell] = gy * GW + gx
                                ncell += 1
        if nbright > max_bright:
            return _FLOODED, np.zeros((0, 13)), 0, 0
    if ncell == 0:
        return _NOTHING, np.zeros((0, 13)), 0, 0
    # 8-connected regions, labelled in raster order of their first cell
    order = np.sort(cells[:ncell])
    stack = np.empty(ncell, np.int64)
    boxes = np.empty((ncell, 4), np.int64)  # inclusive pixel boxes x0, y0, x1, y1
    nlab = 0
    for c in order:
        cy0, cx0 = c // GW, c % GW
        if grid[cy0, cx0] != -1:
            continue
        nlab += 1
        grid[cy0, cx0] = nlab
        bx0, by0, bx1, by1 = cx0, cy0, cx0, cy0
        stack[0] = c
        top = 1
        while top > 0:
            top -= 1
            cc = stack[top]
            cy, cx = cc // GW, cc % GW
            bx0 = min(bx0, cx)
            bx1 = max(bx1, cx)
            by0 = min(by0, cy)
            by1 = max(by1, cy)
            for ny in range(max(cy - 1, 0), min(cy + 2, GH)):
                for nx in range(max(cx - 1, 0), min(cx + 2, GW)):
                    if grid[ny, nx] == -1:
                        grid[ny, nx] = nlab
                        stack[top] = ny * GW + nx
                        top += 1
        by0 += shl[by0 // rpb]  # back to rows of the full grid
        by1 += shl[by1 // rpb]
        k = nlab - 1
        boxes[k, 0] = bx0 * g
        boxes[k, 1] = by0 * g
        boxes[k, 2] = min(bx1 * g + g - 1, W - 1)
        boxes[k, 3] = min(by1 * g + g - 1, H - 1)
    limit = 2 * window_cap - 6
    keep = np.empty(nlab, np.int64)
    nk = 0
    for k in range(nlab):
        if max(boxes[k, 2] - boxes[k, 0], boxes[k, 3] - boxes[k, 1]) + 1 <= limit:
            keep[nk] = k
            nk += 1
    rejected = nlab - nk
    if nk == 0:
        return _ALL_TOO_LARGE, np.zeros((0, 13)), 0, rejected
    # one window size for the frame: the largest kept box's half-size + 5 (capped)
    cen = np.empty((nk, 3), np.int64)
    hmax = 0
    for i in range(nk):
        k = keep[i]
        ix = (boxes[k, 0] + boxes[k, 2]) // 2
        iy = (boxes[k, 1] + boxes[k, 3]) // 2
        hr = max(boxes[k, 2] - ix, boxes[k, 3] - iy)
        cen[i, 0], cen[i, 1], cen[i, 2] = ix, iy, hr
        hmax = max(hmax, hr)
    h = min(hmax + 5, window_cap)
    ringv = np.empty(8 * h + 4)
    centre_floor = tc - bg
    rows = np.zeros((nk, 13))
    for i in range(nk):
        ix, iy, hr = cen[i, 0], cen[i, 1], cen[i, 2]
        rows[i, 5], rows[i, 6], rows[i, 7] = ix, iy, hr
        wx0, wx1, wy0, wy1 = ix - h, ix + h, iy - h, iy + h
        inside = wx0 >= border and wy0 >= border and wx1 < W - border and wy1 < H - border
        hits = 0
        for o in range(nlab):
            if boxes[o, 0] <= wx1 and boxes[o, 2] >= wx0 and boxes[o, 1] <= wy1 and boxes[o, 3] >= wy0:
                hits += 1
        if not (inside and hits == 1):
            rows[i, 0] = _SLOW
            continue
        # the centre's level and weight offset (:func:`centre_level`): from the window's peak and
        # the median of its outer ring (the local background)
        pk = 0.0
        if centre_local > 0 and centre_fraction > 0:  # the level needs the peak first
            for y in range(wy0, wy1 + 1):
                r = img[y]
                for x in range(wx0, wx1 + 1):
                    v = float(r[x])
                    if v > pk:
                        pk = v
        lev, off = tc, tc
        if centre_local > 0:
            nr = 0
            for y in range(wy0, wy1 + 1):
                r = img[y]
                if y == wy0 or y == wy1:
                    for x in range(wx0, wx1 + 1):
                        ringv[nr] = r[x]
                        nr += 1
                else:
                    ringv[nr] = r[wx0]
                    ringv[nr + 1] = r[wx1]
                    nr += 2
            ring_v = ringv[:nr]
            ring_v.sort()  # in place (np.median would copy): the median as numpy's
            bl = 0.5 * (ring_v[(nr - 1) // 2] + ring_v[nr // 2])
            lev = bl + max(centre_fraction * (pk - bl), centre_floor)
            off = bl + centre_offset * (lev - bl)
        # window moments: weights I - off above lev (centre, outer ring), pixels above thr (area, shape)
        m0 = sx = sy = ring = 0.0
        a = dx = dy = dxx = dyy = dxy = 0.0
        for y in range(wy0, wy1 + 1):
            r = img[y]
            fy = float(y - iy)
            edge_row = y == wy0 or y == wy1
            for x in range(wx0, wx1 + 1):
                v = float(r[x])
                if v > pk:
                    pk = v
                fx = float(x - ix)
                if v > lev:
                    w = v - off
                    m0 += w
                    sx += w * fx
                    sy += w * fy
                    if edge_row or x == wx0 or x == wx1:
                        ring += w
                if v > thr:
                    a += 1.0
                    dx += fx
                    dy += fy
                    dxx += fx * fx
                    dyy += fy * fy
                    dxy += fx * fy
        rows[i, 3], rows[i, 4] = a, pk
        ok = min_area <= a <= max_area and ring <= 1e-3 * m0 and m0 > 0
        two = False
        if ok and a >= 8:
            ok, cxx, cyy, cxy, lam1, lam2 = _region_shape(a, dx, dy, dxx, dyy, dxy, max_e2, min_compactness)
            if ok and a >= deblend_min_area:
                # the crest (pixels within 15 % of the peak) of one spot is at its centroid
                lo = pk - 0.15 * (pk - tc)
                nt = tx = ty = 0.0
                for y in range(wy0, wy1 + 1):
                    r = img[y]
                    for x in range(wx0, wx1 + 1):
                        if r[x] >= lo:
                            nt += 1.0
                            tx += x - ix
                            ty += y - iy
                two = (tx / nt - sx / m0) ** 2 + (ty / nt - sy / m0) ** 2 > deblend_off2 or \
                    lam1 > deblend_e2 * lam2
                rows[i, 8], rows[i, 9], rows[i, 10], rows[i, 11], rows[i, 12] = cxx, cyy, cxy, lam1, lam2
        if ok:
            rows[i, 0] = _DEBLEND if two else _ACCEPTED
            rows[i, 1] = ix + sx / m0
            rows[i, 2] = iy + sy / m0
        elif min_area <= a <= 2 * max_area:
            rows[i, 0] = _SLOW  # merged pair or larger than its window: exact pass
        else:
            rows[i, 0] = _REJECTED
    return _REGIONS, rows, h, rejected
