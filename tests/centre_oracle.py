"""The plain reference of the blob-centre estimators, independent of ``vision.blobs``.

The vision tests (``tests/vision/conftest.py``) and ``benchmarks/bench_vision.py`` /
``bench_centres.py`` measure the product's centres against it; they choose the threshold.
Tests import it as ``centre_oracle``, the benchmarks as ``tests.centre_oracle``.
"""

import numpy as np


def component_centroids(img, threshold, fraction=0.25):
    """Blob centres (n, 2) x, y in pixels: connected components of ``img > threshold``
    (``cv2.connectedComponentsWithStats``, 8-connected, at least 3 pixels), and per component the
    intensity centroid, weights ``I - b``, of its pixels more than ``fraction`` of its height above
    the local background ``b`` (the median of the ring 3 px outside its box)."""
    import cv2

    f = img.astype(np.float64)
    n, lab, stats, _ = cv2.connectedComponentsWithStats((f > threshold).astype(np.uint8), connectivity=8)
    H, W = img.shape
    out = []
    for k in range(1, n):
        x, y, w, h, a = stats[k]
        if a < 3:
            continue
        x0, y0, x1, y1 = max(x - 3, 0), max(y - 3, 0), min(x + w + 3, W), min(y + h + 3, H)
        win = f[y0:y1, x0:x1]
        b = float(np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])))
        lab_w = lab[y0:y1, x0:x1]
        peak = float(win[lab_w == k].max())
        sel = (win - b > fraction * (peak - b)) & ((lab_w == k) | (lab_w == 0))
        wts = np.where(sel, win - b, 0.0)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        s = wts.sum()
        out.append(((wts * xx).sum() / s, (wts * yy).sum() / s))
    return np.array(out).reshape(-1, 2)
