"""Compiled inner loops: ``numba.njit`` with an on-disk cache that may be missing.

The per-frame kernels of ``vision.blobs``, ``vision.identify`` and
``vision.pose`` are compiled on first use and cached next to their sources
(``__pycache__``) or, where that is read-only, in numba's user-wide cache
directory (``NUMBA_CACHE_DIR`` overrides both). Where no cache can be written
at all the kernels are still compiled, in memory, once per process: the
package works from a read-only install, only the first frame is slower.
"""

from __future__ import annotations

__all__ = ["njit"]


def njit(fn):
    """``numba.njit(cache=True, nogil=True, error_model="numpy")``, or without the cache
    where none can be written.

    numpy's error model: a division by zero gives inf or nan as in numpy code,
    instead of raising (and the kernels compile faster without those branches).

    Parameters
    ----------
    fn : function
        A function in numba's nopython subset.

    Returns
    -------
    numba Dispatcher
        Compiled lazily, per argument types, on the first call.
    """
    import numba

    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(cache=False, nogil=True, error_model="numpy")(fn)
