"""Blob segmentation and sub-pixel centres against analytic spots."""

import numpy as np
import pytest

from irhandeye.vision.blobs import BlobConfig, _detect, detect_blobs

from .conftest import render_spots

SHAPE = (582, 752)


def _match(true, found):
    d = np.linalg.norm(true[:, None, :] - found[None, :, :], axis=2)
    return d.min(axis=1)


def _spread_centres(rng, n, margin=40, min_sep=40):
    pts = []
    while len(pts) < n:
        p = rng.uniform([margin, margin], [SHAPE[1] - margin, SHAPE[0] - margin])
        if all(np.hypot(*(p - q)) > min_sep for q in pts):
            pts.append(p)
    return np.array(pts)


@pytest.mark.parametrize(
    "sigma, amplitude, dtype, noise, background",
    [
        (0.9, 180.0, np.uint8, 1.0, 4.0),  # small, unsaturated
        (1.6, 220.0, np.uint8, 1.5, 10.0),
        (1.4, 900.0, np.uint8, 1.0, 4.0),  # saturated flat tops
        (2.0, 50000.0, np.uint16, 200.0, 1000.0),
        (1.2, 300000.0, np.uint16, 100.0, 500.0),  # saturated 16 bit
    ],
)
def test_centres_are_unbiased_on_analytic_spots(sigma, amplitude, dtype, noise, background):
    rng = np.random.default_rng(7)
    errs = []
    for _ in range(6):
        c = _spread_centres(rng, 6)
        img = render_spots(SHAPE, c, sigma, amplitude, background=background, noise=noise, dtype=dtype, rng=rng)
        b = detect_blobs(img)
        assert len(b) == 6
        errs.extend(_match(c, b.centers))
    errs = np.array(errs)
    assert np.median(errs) < 0.03, np.median(errs)
    assert errs.max() < 0.12


def test_plain_centroid_of_thresholded_pixels_is_worse():
    """The threshold-subtracted weights matter: a plain mean of the bright pixels is biased."""
    rng = np.random.default_rng(1)
    c = _spread_centres(rng, 6)
    img = render_spots(SHAPE, c, 1.3, 200.0, background=4.0, noise=0.5, rng=rng)
    b = detect_blobs(img)
    ours = np.median(_match(c, b.centers))
    ys, xs = np.nonzero(img > b.threshold)
    plain = []
    for p in c:
        sel = np.hypot(xs - p[0], ys - p[1]) < 8
        plain.append(np.hypot(xs[sel].mean() - p[0], ys[sel].mean() - p[1]))
    assert ours < 0.5 * np.median(plain)


def test_border_blobs_are_rejected_and_empty_frames_give_nothing():
    c = np.array([[1.0, 300.0], [400.0, 580.5], [300.0, 200.0]])
    img = render_spots(SHAPE, c, 1.5, 200.0, background=4.0)
    b = detect_blobs(img)
    assert len(b) == 1
    np.testing.assert_allclose(b.centers[0], c[2], atol=0.03)
    assert b.rejected >= 2
    rng = np.random.default_rng(0)
    assert len(detect_blobs(render_spots(SHAPE, np.zeros((0, 2)), 1.0, 0.0, noise=1.0, rng=rng))) == 0
    assert len(detect_blobs(np.zeros(SHAPE, np.uint16))) == 0


def test_neighbours_closer_than_the_grid_are_split():
    # 6 px apart: one region on the coarse grid, two blobs after the exact pass
    c = np.array([[200.3, 100.6], [206.4, 100.9], [500.0, 400.0]])
    img = render_spots(SHAPE, c, 0.9, 200.0, background=2.0)
    b = detect_blobs(img)
    assert len(b) == 3
    assert _match(c, b.centers).max() < 0.15


def test_elongated_streak_is_rejected():
    c = np.column_stack([np.linspace(300, 330, 31), np.full(31, 250.0)])
    img = render_spots(SHAPE, c, 1.0, 120.0, background=2.0)
    spot = render_spots(SHAPE, [[100.0, 100.0]], 1.2, 200.0, background=0.0)
    b = detect_blobs(np.maximum(img, spot))
    assert len(b) == 1 and np.allclose(b.centers[0], [100, 100], atol=0.05)


def test_flooded_frame_is_flagged():
    img = np.full(SHAPE, 5, np.uint8)
    img[100:300, 100:300] = 250
    b = detect_blobs(img, BlobConfig(max_bright_pixels=10000))
    assert b.flooded and len(b) == 0


def test_rejects_colour_and_float_images():
    with pytest.raises(ValueError, match="uint8 or uint16"):
        detect_blobs(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8 or uint16"):
        detect_blobs(np.zeros((10, 10), np.float32))


def test_stray_glint_on_an_led_is_deblended():
    """A sharp saturated glint 3-5 px from a broad LED spot: one region, two spots after the fit."""
    rng = np.random.default_rng(5)
    for offset in ([3.2, -2.1], [-4.0, 1.5], [2.5, 3.0]):
        led = np.array([[400.3, 300.6]])
        glint = led + offset
        img = np.maximum(render_spots(SHAPE, led, 2.4, 70.0, background=2.0, noise=1.0, rng=rng),
                         render_spots(SHAPE, glint, 0.8, 600.0, background=2.0))
        b = detect_blobs(img)
        assert len(b) == 2
        assert _match(led, b.centers)[0] < 0.25
        assert _match(glint, b.centers)[0] < 0.25


def _sorted(b):
    o = np.lexsort(b.centers.T[::-1])
    return b.centers[o], b.area[o], b.peak[o]


def _scenes():
    """Frames that take every branch of the detector: plain spots (8 and 16 bit, saturated),
    a pair on one grid cell (exact pass), a glint on an LED (two-spot fit), border spots,
    a streak, spots in consecutive and in distant bands, and a flooded frame."""
    rng = np.random.default_rng(11)
    yield render_spots(SHAPE, _spread_centres(rng, 8), 1.3, 220.0, background=6.0, noise=1.2, rng=rng), None
    yield render_spots(SHAPE, _spread_centres(rng, 8), 1.8, 400000.0, background=800.0, noise=150.0,
                       dtype=np.uint16, rng=rng), None
    yield render_spots(SHAPE, [[200.3, 100.6], [206.4, 100.9], [500.0, 400.0], [1.0, 300.0], [400.0, 580.5]],
                       0.9, 200.0, background=2.0), None
    led = np.array([[400.3, 300.6]])
    yield np.maximum(render_spots(SHAPE, led, 2.4, 70.0, background=2.0, noise=1.0, rng=rng),
                     render_spots(SHAPE, led + [3.2, -2.1], 0.8, 600.0, background=2.0)), None
    streak = np.column_stack([np.linspace(300, 330, 31), np.full(31, 250.0)])
    yield np.maximum(render_spots(SHAPE, streak, 1.0, 120.0, background=2.0),
                     render_spots(SHAPE, [[100.0, 100.0], [100.0, 109.0], [100.0, 117.0]], 1.2, 200.0)), None
    img = np.full(SHAPE, 5, np.uint8)
    img[100:300, 100:300] = 250
    yield img, BlobConfig(max_bright_pixels=10000)
    yield img, BlobConfig()  # the same square, allowed: too large for a window


@pytest.mark.parametrize("rule", [{}, {"centre_background": "frame"}, {"centre_fraction": 0.25,
                                                                      "centre_weights": "background"}])
@pytest.mark.parametrize("case", range(7))
def test_compiled_detector_matches_the_opencv_reference(case, rule):
    """The compiled pass gives the blobs of the reference path (cv2.threshold, findNonZero,
    connectedComponents and the float64 window moments), with every centre rule."""
    import dataclasses

    img, cfg = list(_scenes())[case]
    cfg = dataclasses.replace(cfg or BlobConfig(), **rule)
    fast, ref = _detect(img, cfg, True), _detect(img, cfg, False)
    assert (len(fast), fast.rejected, fast.flooded) == (len(ref), ref.rejected, ref.flooded)
    assert fast.threshold == ref.threshold and fast.background == ref.background
    cf, af, pf = _sorted(fast)
    cr, ar, pr = _sorted(ref)
    np.testing.assert_allclose(cf, cr, atol=1e-6)
    np.testing.assert_array_equal(af, ar)
    np.testing.assert_array_equal(pf, pr)


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
@pytest.mark.parametrize("weights", ["level", "background"])
def test_centroid_is_the_iso_level_centroid_over_the_local_background(backend, weights):
    """Against a plain numpy formula on each blob's neighbourhood (a flat background: the
    window's ring median is the background): the pixels above ``b + f (peak - b)``, weights
    ``I`` minus that level (or minus ``b``)."""
    rng = np.random.default_rng(4)
    c = _spread_centres(rng, 6)
    img = render_spots(SHAPE, c, rng.uniform(1.0, 2.5, 6), rng.uniform(80.0, 400.0, 6), background=6.0)
    cfg = BlobConfig(centre_fraction=0.2, centre_weights=weights)
    b = detect_blobs(img, cfg, backend=backend)
    assert len(b) == 6
    ys, xs = np.mgrid[:SHAPE[0], :SHAPE[1]]
    f = img.astype(float)
    for x, y in b.centers:
        near = (np.abs(xs - x) <= 12) & (np.abs(ys - y) <= 12)
        peak = f[near].max()
        level = 6.0 + 0.2 * (peak - 6.0)
        w = np.where(near & (f > level), f - (level if weights == "level" else 6.0), 0.0)
        np.testing.assert_allclose([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()], [x, y], atol=1e-9)
    assert _match(c, b.centers).max() < 0.1


def test_compiled_centroid_is_the_thresholded_intensity_centroid():
    """Against a plain numpy formula on each blob's neighbourhood: weights max(I - T_c, 0)
    (the frame's noise-floor rule, ``centre_background="frame"``)."""
    rng = np.random.default_rng(3)
    c = _spread_centres(rng, 6)
    img = render_spots(SHAPE, c, 1.5, 3000.0, background=300.0, noise=20.0, dtype=np.uint16, rng=rng)
    cfg = BlobConfig(centre_background="frame")
    b = detect_blobs(img, cfg)
    assert len(b) == 6
    contrast = b.threshold - b.background
    tc = b.background + min(cfg.k_centroid * max(b.noise, 0.5), 0.5 * contrast)
    ys, xs = np.mgrid[:SHAPE[0], :SHAPE[1]]
    for x, y in b.centers:
        near = (np.abs(xs - x) <= 9) & (np.abs(ys - y) <= 9)
        w = np.where(near, np.maximum(img.astype(float) - tc, 0.0), 0.0)
        np.testing.assert_allclose([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()], [x, y], atol=1e-9)
    assert _match(c, b.centers).max() < 0.1


@pytest.mark.parametrize("dtype, hi", [(np.uint8, 256), (np.uint16, 65536), (np.uint16, 1200)])
def test_compiled_order_statistics_are_numpys_partition(dtype, hi):
    """The radix select of the background sample against np.partition: spread, flat
    (one value, the dark frame's case) and two-valued samples, odd and even sizes."""
    from irhandeye.vision.blobs import _order_statistics

    rng = np.random.default_rng(8)
    samples = [rng.integers(0, hi, n).astype(dtype) for n in (1, 2, 7, 1700, 1739)]
    samples += [np.full(1700, hi // 3, dtype), rng.choice(np.array([5, hi - 1], dtype), 999)]
    samples += [(rng.normal(hi / 2, hi / 50, 1521).clip(0, hi - 1)).astype(dtype)]
    for x in samples:
        n = len(x)
        ks = np.array([int(0.16 * n), n // 2, int(0.84 * n)])
        np.testing.assert_array_equal(_order_statistics(x, ks), np.partition(x, ks)[ks])


def test_views_of_an_image_give_the_blobs_of_its_copy():
    """A strided view (every other column) and a Fortran-ordered image: the kernel gets a
    C-contiguous copy, the blobs are those of the copy."""
    rng = np.random.default_rng(12)
    big = render_spots((582, 1504), _spread_centres(rng, 6) * [2, 1], 1.6, 220.0, background=5.0, noise=1.0, rng=rng)
    for view in (big[:, ::2], np.asfortranarray(big[:, :752])):
        a, b = detect_blobs(view), detect_blobs(np.ascontiguousarray(view))
        assert len(a) == len(b) > 0
        np.testing.assert_array_equal(a.centers, b.centers)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("case", range(6))
def test_an_integer_gain_gives_the_same_blobs(case, compiled):
    """8-bit frames and their copies x 2, x 16, x 256 and x 257 (the 16-bit copy of an 8-bit
    image): the thresholds and weights scale with the image, so the centres agree to 1e-6 px.
    Case 2 has a flat background (no measured noise: the floors decide), case 3 a glint on an
    LED (the two-spot fit), case 4 a pair in one grid cell (the exact pass)."""
    img, cfg = list(_scenes())[case]
    cfg = cfg or BlobConfig()
    if img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8)
    ref = _detect(img, cfg, compiled)
    assert len(ref) > 0 or case == 5
    saturated = (img == 255).any()
    for gain in (256, 257) if saturated else (2, 16, 256, 257):
        b = _detect(img.astype(np.uint16) * np.uint16(gain), cfg, compiled)
        assert (len(b), b.rejected, b.flooded) == (len(ref), ref.rejected, ref.flooded)
        np.testing.assert_allclose(b.threshold, gain * ref.threshold, rtol=1e-12)
        c, a, _ = _sorted(b)
        cr, ar, _ = _sorted(ref)
        np.testing.assert_allclose(c, cr, atol=1e-6, rtol=0)
        np.testing.assert_array_equal(a, ar)


def test_quantum_of_a_scaled_image():
    from irhandeye.vision.blobs import frame_levels

    rng = np.random.default_rng(3)
    img = render_spots(SHAPE, _spread_centres(rng, 4), 1.3, 200.0, background=6.0, noise=1.5, rng=rng)
    assert frame_levels(img)[2] == 1
    bg, noise, q = frame_levels(img.astype(np.uint16) * np.uint16(257))
    assert q == 257 and (bg, noise) == (257 * frame_levels(img)[0], 257 * frame_levels(img)[1])
    assert frame_levels(np.zeros((64, 64), np.uint8))[2] == 1


@pytest.mark.parametrize("spot", ["gaussian", "disk-halo", "oblique", "crowded", "defocus", "glare"])
def test_centres_beat_the_plain_iso_level_centroid_on_every_spot_model(spot):
    """On rendered frames of each spot model (a quiet and a noisy sensor), the detector's centres
    are no farther from the truth than the plain reference's (the iso-level centroid above a
    quarter of each blob's height over its local background), in the median."""
    from scipy.spatial.transform import Rotation

    from irhandeye.vision.render import RenderConfig, default_marker, default_rig, render_views

    from .conftest import centre_errors, iso_level_centres

    rig, pts = default_rig(distortion=True), np.asarray(default_marker(5).points)
    ours, ref = [], []
    for k, (distance, noise) in enumerate([(0.6, 0.2), (0.9, 1.5), (1.3, 0.2), (1.0, 1.5)]):
        R = Rotation.from_euler("xyz", [180.0 + 25.0 * (k % 2 * 2 - 1), 20.0, 40.0 * k], degrees=True).as_matrix()
        cam2marker = np.eye(4)
        cam2marker[:3, :3] = R
        cam2marker[:3, 3] = pts.mean(0) - distance * R[:, 2] - 0.07 * R[:, 0]
        cfg = RenderConfig(spot=spot, read_noise=noise)
        left, right, blobs = render_views(rig, pts, cam2marker, np.random.default_rng([31, k]), config=cfg)
        for cam, img in ((0, left), (1, right)):
            uv = np.array([(u, v) for c, _, stray, u, v, vis in blobs if c == cam and vis and not stray])
            ours.append(centre_errors(detect_blobs(img).centers, uv))
            ref.append(centre_errors(iso_level_centres(img), uv))
    ours, ref = np.concatenate(ours), np.concatenate(ref)
    assert len(ours) >= 0.9 * len(ref) and len(ref) >= 30
    assert np.median(ours) <= 1.05 * np.median(ref), (np.median(ours), np.median(ref))


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_a_bump_on_a_halo_below_its_local_level_is_no_blob(backend):
    """A 3-pixel bump above the detection threshold on the wide halo of a saturated LED, but not
    above the halo around it by the centre's contrast: rejected, not a centre of NaN; the LED stays."""
    rng = np.random.default_rng(3)
    led = np.array([[300.4, 250.7]])
    img = np.maximum(render_spots(SHAPE, led, 60.0, 29.0, background=2.0),  # the halo: under the threshold
                     render_spots(SHAPE, led, 2.0, 3000.0, background=2.0))
    yy, xx = np.mgrid[:SHAPE[0], :SHAPE[1]]
    far = np.hypot(xx - led[0, 0], yy - led[0, 1]) > 180  # the frame's noise, measured away from the halo
    img[far] = np.clip(np.round(2.0 + rng.normal(0.0, 1.5, far.sum())), 0, 255).astype(np.uint8)
    clean = detect_blobs(img, backend=backend)
    assert len(clean) == 1
    thr = clean.threshold
    r = np.arange(80.0)
    halo = 2.0 + 29.0 * np.exp(-r ** 2 / (2 * 60.0 ** 2))
    d = int(r[np.argmax(halo < thr - 3)])  # the halo 3 units (2 noise sigmas) under the threshold
    x, y = int(led[0, 0]) + d, int(led[0, 1])
    img[y, x:x + 2] = img[y + 1, x] = np.uint8(np.ceil(thr + 1))
    b = detect_blobs(img, backend=backend)
    assert np.isfinite(b.centers).all(), b.centers
    assert len(b) == 1 and _match(led, b.centers)[0] < 0.1
    assert b.rejected > clean.rejected
