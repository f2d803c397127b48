import os
import stat

import pytest

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import atomic_write, check_output_path, write_text_atomic


def test_write_replaces_atomically_with_the_umask_mode(tmp_path):
    p = tmp_path / "out.txt"
    write_text_atomic(p, "one")
    write_text_atomic(p, "two")
    assert p.read_text() == "two"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    assert sorted(os.listdir(tmp_path)) == ["out.txt"]


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(p) as f:
            f.write("half")
            raise KeyboardInterrupt
    assert p.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["out.txt"]


def test_a_planted_temporary_name_link_is_never_followed(tmp_path):
    # The old writers used ".<name>.tmp<pid>": a link planted under that name redirected the write.
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    for name in (f".out.csv.tmp{os.getpid()}", ".out.csv.tmp", f".out.csv.{os.getpid()}.tmp"):
        os.symlink(victim, tmp_path / name)
    write_text_atomic(tmp_path / "out.csv", "data")
    assert victim.read_text() == "precious"
    assert (tmp_path / "out.csv").read_text() == "data" and not (tmp_path / "out.csv").is_symlink()


@pytest.mark.parametrize("kind", ["symlink", "fifo", "directory", "device", "empty", "no-directory"])
def test_a_path_that_is_not_a_regular_file_is_refused_in_one_line(tmp_path, kind):
    target = tmp_path / "out.json"
    if kind == "symlink":
        (tmp_path / "real.json").write_text("keep")
        os.symlink(tmp_path / "real.json", target)
    elif kind == "fifo":
        os.mkfifo(target)
    elif kind == "directory":
        target.mkdir()
    elif kind == "device":
        target = "/dev/null"
    elif kind == "empty":
        target = ""
    else:
        target = tmp_path / "missing" / "out.json"
    with pytest.raises(HandeyeError) as exc:
        check_output_path(target, "--out")
    msg = str(exc.value)
    assert msg.startswith("--out:") and "\n" not in msg
    if kind == "symlink":
        assert (tmp_path / "real.json").read_text() == "keep" and os.path.islink(target)
    if kind == "fifo":
        assert stat.S_ISFIFO(os.lstat(target).st_mode)
