"""Stereo candidates on rectified rows: both backends, the same pairs."""

import numpy as np
import pytest

from irhandeye.vision.stereo import StereoConfig, disparity_range, plausible_pairs

B = 0.12 * 800.0  # f * baseline, px * m


@pytest.fixture(params=["compiled", "numpy"])
def backend(request):
    return request.param


def _pairs(L, R, backend, baseline_px=B, config=None):
    cfg = config or StereoConfig()
    lo, hi = disparity_range(baseline_px, 0.0, cfg)
    il, ir = plausible_pairs(np.asarray(L, float), np.asarray(R, float), lo, hi, cfg.row_tol_px, backend=backend)
    assert il.dtype == np.int64 and ir.dtype == np.int64
    return sorted(zip(il.tolist(), ir.tolist()))


def test_pairs_on_rows_with_positive_disparity(backend):
    L = np.array([[400.0, 100.0], [300.0, 250.0], [350.0, 400.0]])
    z = np.array([0.8, 1.0, 1.2])
    R = L - np.column_stack([B / z, np.zeros(3)])
    R = R[[2, 0, 1]] + [[0, 0.3], [0, -0.2], [0, 0.1]]
    assert _pairs(L, R, backend) == [(0, 1), (1, 2), (2, 0)]


def test_negative_disparity_and_far_rows_are_not_pairs(backend):
    L = np.array([[400.0, 100.0]])
    assert _pairs(L, L + [[30.0, 0.0]], backend) == []  # xr > xl: behind the rig
    assert _pairs(L, L - [[60.0, 5.0]], backend) == []  # 5 rows apart
    assert len(_pairs(L, L - [[60.0, 1.0]], backend)) == 1
    # swapped cameras (baseline of the other sign) accept the mirrored disparity
    assert len(_pairs(L, L + [[60.0, 0.0]], backend, baseline_px=-B)) == 1
    # depth range: 960 px disparity is 0.1 m away
    assert _pairs(L, L - [[B / 0.05, 0.0]], backend) == []


def test_ambiguous_blobs_keep_every_candidate(backend):
    # two left blobs on one row, two right blobs on that row: four plausible pairs, the marker decides
    L = np.array([[400.0, 200.0], [300.0, 200.4]])
    R = np.array([[280.0, 200.2], [240.0, 200.3]])
    assert _pairs(L, R, backend) == [(0, 0), (0, 1), (1, 0), (1, 1)]


def test_row_tolerance_is_configurable(backend):
    L = np.array([[400.0, 100.0]])
    R = L - [[60.0, 2.5]]
    assert _pairs(L, R, backend) == []
    assert len(_pairs(L, R, backend, config=StereoConfig(row_tol_px=3.0))) == 1


def test_the_backends_give_the_same_pairs_in_the_same_order():
    rng = np.random.default_rng(14)
    lo, hi = disparity_range(B, 3.0)
    for _ in range(30):
        L = rng.uniform([0, 0], [1280, 1024], (int(rng.integers(0, 12)), 2))
        R = np.vstack([L[: len(L) // 2] - [rng.uniform(20, 400), 0] + rng.normal(0, 1.0, (len(L) // 2, 2)),
                       rng.uniform([0, 0], [1280, 1024], (int(rng.integers(0, 6)), 2))])
        a = plausible_pairs(L, R, lo, hi, 2.0, backend="compiled")
        b = plausible_pairs(L, R, lo, hi, 2.0, backend="numpy")
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_unknown_backend_is_a_clear_error():
    with pytest.raises(ValueError, match="backend: expected one of numpy, compiled, got 'gpu'"):
        plausible_pairs(np.zeros((1, 2)), np.zeros((1, 2)), 0.0, 1.0, 2.0, backend="gpu")
