"""Output files: the checks of a path the user gave, and the one way every writer replaces a file.

Every file the tool writes (the track CSV, the result JSON, a session's files,
``simulate --json``, a report image) goes through :func:`check_output_path`
and :func:`atomic_write`:

* the path must name a regular file (or nothing yet) in an existing
  directory: an empty name, a directory, a device, a FIFO or a socket is
  refused with one line, before any long work starts;
* a symbolic link is refused too: replacing it would silently turn it into a
  regular file, and writing through it could reach any file of the machine;
* the new content goes to a temporary file created *exclusively* in the
  destination directory (``tempfile.mkstemp``: an unpredictable name,
  ``O_EXCL``, no symlink followed), with the mode a plain ``open`` would give
  under the umask, flushed and fsynced, then renamed over the target: a
  reader never sees a half-written file and an interrupted run leaves the old
  file whole.
"""

from __future__ import annotations

import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

from calib.errors import HandeyeError

__all__ = ["check_output_path", "atomic_write", "write_text_atomic", "write_bytes_atomic"]


def check_output_path(path, what: str = "output") -> Path:
    """Check that ``path`` may be written as a regular file; return it as a ``Path``.

    Parameters
    ----------
    path : str or Path
        The file to write. It may not exist yet; its directory must.
    what : str
        What the file is, for the message (``"--out"``, ``"result JSON"``).

    Raises
    ------
    HandeyeError
        Empty name, missing directory, or an existing path that is not a
        regular file (a directory, device, FIFO, socket or symbolic link).
    """
    text = os.fspath(path) if path is not None else ""
    if not str(text).strip():
        raise HandeyeError(f"{what}: expected a file name, got an empty one")
    p = Path(text)
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise HandeyeError(f"{what}: {p}: cannot check the path: {exc.strerror or exc}") from None
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise HandeyeError(f"{what}: {p} is a symbolic link: give the file it points to, "
                               f"or another name (a link is never replaced)")
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise HandeyeError(f"{what}: {p} is {kind}: expected a regular file to write")
    directory = p.parent if str(p.parent) else Path(".")
    if not directory.is_dir():
        raise HandeyeError(f"{what}: {p}: directory {directory} does not exist")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise HandeyeError(f"{what}: {p}: directory {directory} is not writable")
    return p


@contextmanager
def atomic_write(path, what: str = "output", *, mode: str = "w", newline: str | None = None, fsync: bool = True):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``.

    Usage: ``with atomic_write(out, "--out") as f: f.write(text)``. On an
    exception (or Ctrl-C) the temporary file is removed and ``path`` is left
    as it was.

    Parameters
    ----------
    path : str or Path
    what : str
        For the messages of :func:`check_output_path`.
    mode : str
        ``"w"`` (text, UTF-8) or ``"wb"``.
    newline : str, optional
        As for ``open`` (``""`` for the csv module).
    fsync : bool
        Flush the data to the disk before the rename (default True: the new
        file survives a power loss as a whole or not at all). False is for
        many small files where a killed process, not a power loss, is the risk.
    """
    p = check_output_path(path, what)
    directory = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=directory)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp's 0600 -> the mode a plain open() gives
        if "b" in mode:
            f = os.fdopen(fd, mode)
        else:
            f = os.fdopen(fd, mode, encoding="utf-8", newline=newline)
        with f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_text_atomic(path, text: str, what: str = "output") -> Path:
    """Write ``text`` (UTF-8) to ``path`` with :func:`atomic_write`; return the path."""
    with atomic_write(path, what) as f:
        f.write(text)
    return Path(path)


def write_bytes_atomic(path, data: bytes, what: str = "output", *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` with :func:`atomic_write`; return the path."""
    with atomic_write(path, what, mode="wb", fsync=fsync) as f:
        f.write(data)
    return Path(path)
