"""The numba helper: cached where a cache can be written, compiled in memory where not."""

import numpy as np

from irhandeye.vision.jit import njit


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


def test_cache_state_reads_the_index_of_a_kernel(tmp_path):
    """cold before the first call, cached after it (with the signature asked for), cold again
    when the source changes; "none" without an on-disk cache."""
    import importlib.util

    from irhandeye.vision.jit import cache_state

    src = tmp_path / "kern_mod.py"
    src.write_text("from vision.jit import njit\n\n\n@njit\ndef f(a):\n    return a.sum()\n")

    def load():
        spec = importlib.util.spec_from_file_location("kern_mod", src)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    mod = load()
    assert cache_state(mod.f) == "cold"
    assert mod.f(np.arange(3.0)) == 3.0
    assert cache_state(mod.f) == "cached"
    assert cache_state(mod.f, "array(float64, 1d, C)") == "cached"
    assert cache_state(mod.f, "array(uint16, 1d, C)") == "cold"
    assert cache_state(load().f) == "cached"  # another process would see it too
    src.write_text(src.read_text() + "\n# changed\n")
    import os

    os.utime(src, (1, 1))
    assert cache_state(load().f) == "cold"
    ns = {}
    exec("def g(a):\n    return a\n", ns)
    assert cache_state(njit(ns["g"])) == "none"


def test_one_cache_warmer_at_a_time(tmp_path, monkeypatch):
    """The background compilation runs in its own process, holds a lock in the cache
    directory, and a second warmer started meanwhile exits at once (status 3)."""
    import time
    from types import SimpleNamespace

    from irhandeye.vision.jit import start_cache_warmer

    (tmp_path / "warm_mod.py").write_text(
        "import pathlib, time\n"
        f"D = pathlib.Path({str(tmp_path)!r})\n"
        "def run():\n"
        "    (D / 'started').write_text('1')\n"
        "    t0 = time.monotonic()\n"
        "    while not (D / 'release').exists() and time.monotonic() - t0 < 30:\n"
        "        time.sleep(0.05)\n"
        "    return True\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    kernel = SimpleNamespace(_cache=SimpleNamespace(cache_path=str(tmp_path)))
    first = start_cache_warmer(kernel, "warm_mod:run")
    try:
        t0 = time.monotonic()
        while not (tmp_path / "started").exists() and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        assert (tmp_path / "started").exists()
        second = start_cache_warmer(kernel, "warm_mod:run")
        assert second.wait(timeout=30) == 3
    finally:
        (tmp_path / "release").write_text("1")
    assert first.wait(timeout=30) == 0
