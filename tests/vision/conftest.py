"""Helpers of the vision tests."""

import numpy as np

from centre_oracle import component_centroids


def render_spots(shape, centers, sigma, amplitude, *, background=10.0, noise=0.0, dtype=np.uint8,
                 rng=None, full_scale=None) -> np.ndarray:
    """Analytic test image: pixel-integrated Gaussian spots on a flat background.

    Pixel ``(i, j)`` covers ``[j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]``, so a
    spot's true centre is exactly ``centers[k]`` in the convention of
    :func:`irhandeye.vision.blobs.detect_blobs` (pixel centres at integer coordinates). Values are
    clipped to ``full_scale`` (saturation) and rounded.

    Parameters
    ----------
    shape : (h, w)
    centers : (n, 2) float, pixels.
    sigma : float or (n,) float, pixels.
    amplitude : float or (n,) float
        Peak of the continuous Gaussian above the background (image units).
    background, noise : float
        Flat level and Gaussian noise sigma (image units).
    dtype : numpy dtype, uint8 or uint16.
    rng : numpy Generator, for the noise.
    full_scale : float, default the dtype maximum.
    """
    from scipy.special import erf

    h, w = shape
    c = np.asarray(centers, dtype=float).reshape(-1, 2)
    n = len(c)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n,))
    amp = np.broadcast_to(np.asarray(amplitude, dtype=float), (n,))
    img = np.full((h, w), float(background))
    for (cx, cy), s, a in zip(c, sig, amp):
        r = int(np.ceil(6 * s + 2))
        x0, x1 = max(int(cx) - r, 0), min(int(cx) + r + 1, w)
        y0, y1 = max(int(cy) - r, 0), min(int(cy) + r + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs = np.arange(x0, x1, dtype=float)
        ys = np.arange(y0, y1, dtype=float)
        k = np.sqrt(2.0) * s
        gx = 0.5 * (erf((xs + 0.5 - cx) / k) - erf((xs - 0.5 - cx) / k))
        gy = 0.5 * (erf((ys + 0.5 - cy) / k) - erf((ys - 0.5 - cy) / k))
        img[y0:y1, x0:x1] += a * 2 * np.pi * s * s * np.outer(gy, gx)
    if noise > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        img += rng.normal(0.0, noise, img.shape)
    top = float(np.iinfo(dtype).max) if full_scale is None else float(full_scale)
    return np.clip(np.rint(img), 0, top).astype(dtype)


def iso_level_centres(img, fraction=0.25):
    """The plain reference of the centre estimators: threshold (6 noise sigmas over the
    median, the noise as half the 16-84 % spread of the image), connected components
    (``cv2.connectedComponentsWithStats``), and per component the intensity centroid,
    weights ``I - b``, of its pixels more than ``fraction`` of its height above the local
    background ``b`` (the median of the ring 3 px outside its box). Returns (n, 2) x, y."""
    f = img.astype(np.float64)
    q16, q50, q84 = np.percentile(f, [16, 50, 84])
    return component_centroids(img, q50 + max(6.0 * 0.5 * (q84 - q16), 3.0), fraction)


def centre_errors(centres, truth_uv, tol=1.5):
    """Distances (px) from each true centre (k, 2) to the nearest of ``centres`` (n, 2), for
    the true centres that have one within ``tol``."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    if len(centres) == 0:
        return np.zeros(0)
    d = np.hypot(*(centres[None, :, :] - np.asarray(truth_uv, dtype=float)[:, None, :]).transpose(2, 0, 1)).min(1)
    return d[d < tol]
