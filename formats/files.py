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

import functools
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

from irhandeye.calib.errors import HandeyeError

__all__ = ["check_output_path", "atomic_write", "write_text_atomic", "write_bytes_atomic", "check_input_file",
           "read_input_bytes", "read_input_text", "load_yaml", "check_not_an_input", "yaml_flow_depth",
           "MAX_YAML_DEPTH", "MAX_INPUT_BYTES", "MAX_YAML_BYTES"]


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


def check_not_an_input(path, inputs, what: str = "--out") -> None:
    """Refuse to write ``path`` where it is one of the ``inputs`` (the same file, whatever the spelling).

    ``replay s --out s/robot.csv`` would replace the recorded robot log with a result:
    a recording lost. Raises :class:`HandeyeError` naming both.
    """
    target = os.path.realpath(os.fspath(path))
    for inp in inputs:
        if inp is not None and os.path.realpath(os.fspath(inp)) == target:
            raise HandeyeError(f"{what} {path} is the input file {inp}: give another name "
                               f"(an input is never overwritten)")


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


# --------------------------------------------------------------------------- input files
#: Largest input file read whole (a session's CSV files, a result JSON, pose files): hours of a
#: 500 Hz robot log stay far below; a link to /dev/zero is refused before (not a regular file).
MAX_INPUT_BYTES = 1 << 30
#: Largest YAML file (session.yaml, rig.yaml, marker.yaml, truth.yaml): a few kB in practice;
#: PyYAML reads about a megabyte a second, so the bound is also the longest wait.
MAX_YAML_BYTES = 1 << 20


def check_input_file(path, what: str = "input") -> Path:
    """Check that ``path`` names a regular file (symbolic links followed); return it as a ``Path``.

    A FIFO, a device, a socket or a directory would hang a reader or feed it
    endless bytes: each is refused with one line naming the path.

    Raises
    ------
    HandeyeError
        Empty name, missing file, or not a regular file.
    """
    text = os.fspath(path) if path is not None else ""
    if not str(text).strip():
        raise HandeyeError(f"{what}: expected a file name, got an empty one")
    p = Path(text)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if os.path.islink(p):
            raise HandeyeError(f"{p}: {what} is a symbolic link to a missing file") from None
        raise HandeyeError(f"{p}: file not found (expected the {what})") from None
    except OSError as exc:
        raise HandeyeError(f"{p}: cannot open {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise HandeyeError(f"{p}: {what} is {kind}, expected a regular file")
    return p


def read_input_bytes(path, what: str = "input", limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular input file of at most ``limit`` bytes, or one line naming it.

    Raises
    ------
    HandeyeError
        See :func:`check_input_file`; larger than ``limit``; unreadable.
    """
    p = check_input_file(path, what)
    try:
        with open(p, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # replaced since the check
                raise HandeyeError(f"{p}: {what} is not a regular file")
            data = f.read(limit + 1)
    except OSError as exc:
        raise HandeyeError(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise HandeyeError(f"{p}: {what} is larger than {limit / 2**20:.0f} MiB: not a file of this kind")
    return data


def read_input_text(path, what: str = "input", limit: int = MAX_INPUT_BYTES) -> str:
    """The text of a regular UTF-8 input file (an optional BOM dropped), or one line naming it.

    Raises
    ------
    HandeyeError
        See :func:`read_input_bytes`; not UTF-8 (the offset of the first bad byte is named);
        NUL bytes (a binary file).
    """
    data = read_input_bytes(path, what, limit)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        hint = " (UTF-16: save it as UTF-8)" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        raise HandeyeError(f"{Path(path)}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
                           f"{hint}: expected a {what}") from None
    k = text.find("\x00")
    if k >= 0:
        raise HandeyeError(f"{Path(path)}: a NUL byte at offset {k} (a binary file): expected a {what} (text)")
    return text


#: Deepest nesting of flow collections (``[`` / ``{``) a YAML input may have: a 4x4 matrix needs 2.
#: PyYAML's scanner takes seconds per thousand levels and its composer recurses.
MAX_YAML_DEPTH = 64


def yaml_flow_depth(text: str) -> int:
    """Deepest nesting of ``[``/``{`` in ``text`` (quotes not parsed: an upper bound of the YAML's)."""
    import re

    depth = deepest = 0
    for m in re.finditer(r"[\[\]{}]", text):
        depth = depth + 1 if m.group() in "[{" else max(0, depth - 1)
        deepest = max(deepest, depth)
    return deepest


def load_yaml(path, what: str = "YAML file", limit: int = MAX_YAML_BYTES):
    """``yaml.safe_load`` of a regular UTF-8 file, every failure one line naming the file.

    Aliases (``*name``) are refused: no file of the session format uses them, and
    a few nested ones make a document that expands into billions of nodes.

    Raises
    ------
    HandeyeError
        See :func:`read_input_text`; not valid YAML; aliases; nested too deeply.
    """
    import yaml

    text = read_input_text(path, what, limit)
    depth = yaml_flow_depth(text)
    if depth > MAX_YAML_DEPTH:
        raise HandeyeError(f"{Path(path)}: {what} nests {depth} levels of [ or {{: expected at most "
                           f"{MAX_YAML_DEPTH} (not a file of this kind)")
    loader = _no_alias_loader()(text)
    try:
        return loader.get_single_data()
    except _AliasFound as exc:
        raise HandeyeError(f"{Path(path)}: {what} uses a YAML alias (*{exc}): expected plain values") from None
    except yaml.YAMLError as exc:
        raise HandeyeError(f"{Path(path)}: {what} is not valid YAML ({' '.join(str(exc).split())[:160]})") from None
    except RecursionError:
        raise HandeyeError(f"{Path(path)}: {what} is nested too deeply to be a file of this kind") from None
    finally:
        loader.dispose()


class _AliasFound(Exception):
    pass


@functools.lru_cache(maxsize=1)
def _no_alias_loader():
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        """SafeLoader that stops at the first alias (a few nested ones expand into billions of nodes)."""

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                raise _AliasFound(self.peek_event().anchor)
            return super().compose_node(parent, index)

    return NoAliasLoader
