"""The numba helper: cached where a cache can be written, compiled in memory where not."""

import numpy as np

from vision.jit import njit


def _band_max(a):
    m = a[0]
    for x in a:
        m = max(m, x)
    return m


def test_kernel_from_a_file_is_cached_and_correct():
    f = njit(_band_max)
    a = np.random.default_rng(0).integers(0, 65535, 1000).astype(np.uint16)
    assert f(a) == a.max()
    assert f._cache.__class__.__name__ == "FunctionCache"  # numba's on-disk cache


def test_kernel_without_a_cache_location_still_compiles():
    """Source without a file (numba finds no cache locator): compiled in memory instead of failing."""
    ns = {}
    exec("def g(a):\n    s = 0.0\n    for x in a:\n        s += x\n    return s\n", ns)
    g = njit(ns["g"])
    a = np.arange(10.0)
    assert g(a) == 45.0
    assert g._cache.__class__.__name__ == "NullCache"
