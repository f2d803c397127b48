"""Compiled inner loops: ``numba.njit`` with an on-disk cache that may be missing, and the
choice of backend (numpy or compiled) of the per-frame steps.

The per-frame kernels of ``vision.blobs``, ``vision.stereo``,
``vision.triangulation``, ``vision.identify`` and ``vision.pose`` are compiled
on first use and cached next to their sources (``__pycache__``) or, where that
is read-only, in numba's user-wide cache directory (``NUMBA_CACHE_DIR``
overrides both). Where no cache can be written at all the kernels are still
compiled, in memory, once per process: the package works from a read-only
install, only the first frame is slower.

Every step also has a numpy/OpenCV implementation (``backend="numpy"``), the
same rules in vectorised calls, tested against the kernel and against OpenCV.
Compiling the kernels takes 20-40 s on the first run of an install; loading
them from the cache ~0.5 s. ``backend="auto"`` (:class:`BackendChoice`) runs
numpy while the cache is cold and compiles the kernels meanwhile in a
background process (:func:`start_cache_warmer`), then switches to the kernels.
"""

from __future__ import annotations

import os
import subprocess
import sys

from irhandeye.calib.errors import HandeyeError

__all__ = ["njit", "BACKENDS", "check_backend", "cache_state", "start_cache_warmer", "BackendChoice"]

#: Backends of the per-frame steps; ``"auto"`` is resolved by :class:`BackendChoice`.
BACKENDS = ("numpy", "compiled", "auto")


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


def check_backend(name, allowed=("numpy", "compiled")) -> str:
    """``name`` if it is one of ``allowed``, else a one-line HandeyeError."""
    if name not in allowed:
        raise HandeyeError(f"backend: expected one of {', '.join(allowed)}, got {name!r}")
    return name


def cache_state(kernel, *needles) -> str:
    """Whether numba's on-disk cache holds ``kernel`` compiled for its current source.

    Reads the kernel's cache index only (no compilation, no loading of code).

    Parameters
    ----------
    kernel : numba Dispatcher made by :func:`njit`
    needles : str
        Each must appear in the signature of some cached specialisation, e.g.
        ``"array(uint16, 2d, C)"``.

    Returns
    -------
    ``"cached"``, ``"cold"`` (nothing usable cached yet) or ``"none"`` (no
    on-disk cache for this kernel: compiled in memory each process).
    """
    cache = getattr(kernel, "_cache", None)
    index_file = getattr(cache, "_cache_file", None)
    if index_file is None:
        return "none"
    try:
        index = index_file._load_index()  # {(signature, magic tuple, code hash): data file}
    except Exception:  # an unreadable or foreign index: numba recompiles too
        return "cold"
    sigs = [", ".join(str(t) for t in key[0]) for key in index]  # "array(uint8, 2d, C), int64, ..."
    if not sigs or not all(any(n in s for s in sigs) for n in needles):
        return "cold"
    return "cached"


def _cache_dir(kernel) -> str | None:
    return getattr(getattr(kernel, "_cache", None), "cache_path", None)


def start_cache_warmer(kernel, entry: str):
    """Compile the kernels in a background process (lower priority, one BLAS thread).

    The process runs ``entry`` (``"module:function"``, no arguments) and outlives
    its parent if need be: a short first run finishes on numpy while the
    kernels compile, and the next run loads them. At most one warmer runs per
    cache directory (an exclusive lock in it); a second one exits at once.

    Parameters
    ----------
    kernel : numba Dispatcher whose cache directory holds the lock.
    entry : str

    Returns
    -------
    subprocess.Popen or None (no cache directory, or the process could not start).
    """
    where = _cache_dir(kernel)
    if where is None:
        return None
    module, func = entry.split(":")
    env = dict(os.environ)  # the same interpreter and environment: the same install of the package
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env[v] = "1"
    code = (f"import sys; from {__name__} import _warm_locked; "
            f"sys.exit(_warm_locked({where!r}, {module!r}, {func!r}))")
    try:
        return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, env=env, close_fds=True, start_new_session=True)
    except OSError:
        return None


def _warm_locked(where: str, module: str, func: str) -> int:
    """Body of the warmer process: lock, lower the priority, compile. Exit 0 when compiled,
    3 when another warmer holds the lock, 1 on failure."""
    import fcntl
    import importlib

    try:
        os.nice(10)
    except OSError:
        pass
    try:
        fd = os.open(os.path.join(where, "handeye-warm.lock"), os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    except OSError:
        return 1
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return 3
    try:
        ok = getattr(importlib.import_module(module), func)()
    finally:
        os.close(fd)
    return 0 if ok else 1


class BackendChoice:
    """The backend a tracker runs now: ``"numpy"`` or ``"compiled"``, from the name asked for.

    ``"numpy"`` and ``"compiled"`` stay as asked. ``"auto"``: compiled when the
    kernels are cached (``is_cached()``), else numpy while a background process
    (``start()``) compiles them; :meth:`current` switches to compiled once the
    cache holds them (looked at every ``poll_every`` calls: a few small index
    files; whoever compiled them, this run's warmer or another's) and
    ``preload()`` has loaded them in a thread of this process (so that no frame
    waits the ~0.7 s of loading; the frames meanwhile stay on numpy).

    Parameters
    ----------
    name : {"numpy", "compiled", "auto"}
    is_cached : callable() -> str, a :func:`cache_state` value
    start : callable() -> Popen-like with ``poll()``, or None
    poll_every : int
    preload : callable(), optional
        Loads the kernels (runs in a daemon thread once they are cached).
    """

    def __init__(self, name: str, is_cached, start, poll_every: int = 16, preload=None):
        self.requested = check_backend(name, BACKENDS)
        self.warmer = None
        self.waiting = False
        self._countdown = 0
        self._poll_every = int(poll_every)
        self._is_cached = is_cached
        self._preload = preload
        self._loader = None
        if name != "auto":
            self.backend = name
            return
        state = is_cached()
        if state == "cached":
            self.backend = "compiled"
        else:
            self.backend = "numpy"
            if state == "cold":
                self.waiting = True
                self.warmer = start()

    def pin(self, name: str) -> None:
        """Use ``name`` from now on (a background compilation already started goes on, for
        the runs after this one)."""
        self.backend = check_backend(name)
        self.waiting = False

    def current(self) -> str:
        """The backend to use for the next frame."""
        if self.waiting:
            self._countdown -= 1
            if self._countdown <= 0:
                self._countdown = self._poll_every
                self._poll()
        return self.backend

    def _poll(self) -> None:
        if self._loader is not None:
            if not self._loader.is_alive():
                self._loader = None
                self.waiting = False
                self.backend = "compiled"
            return
        if self.warmer is not None and self.warmer.poll() is not None:
            self.warmer = None  # reaped
        if self._is_cached() != "cached":
            return
        if self._preload is None:
            self.waiting = False
            self.backend = "compiled"
            return
        import threading

        self._loader = threading.Thread(target=self._preload, name="load-kernels", daemon=True)
        self._loader.start()
