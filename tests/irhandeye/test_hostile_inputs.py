"""Hostile inputs for every command: damaged, absurd and non-regular files and options.

A generated suite of several hundred cases the rest of the tests do not cover
(issue 11, "Must show"). Each case builds its inputs in ``tmp_path`` from a
tiny rendered session (4 frames of 160x120), runs ``irhandeye.cli.main(argv)``
in-process (stderr captured at the file-descriptor level, so OpenCV's and
libpng's own lines count too) or, where a hang or a signal matters, as a
subprocess, and checks the boundary's contract:

* bad input: exit status 2 and exactly one ``handeye CMD: error: ...`` line
  (the last line on stderr) that names the file or the option; before it
  only ``warning:`` and progress lines;
* a damaged frame or row where the run can go on: exit status 0, the damage
  named in warning lines;
* never exit status 1, a traceback, a numpy ``RuntimeWarning`` or a libpng line;
* nothing written outside the paths the command was given (the trees of
  ``tmp_path`` and of the input sessions are compared before and after;
  a failing run writes nothing at all), no temporary file left behind;
* no hang: every in-process case runs under an alarm, every subprocess under
  a timeout; reading from ``/dev/zero`` runs with a bounded address space.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import signal
import stat
import struct
import subprocess
import sys
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from irhandeye.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "fixtures"
HANDEYE = [sys.executable, "-m", "irhandeye"]

# --------------------------------------------------------------------------- special file contents
FIFO = "<fifo>"          # a named pipe nobody writes to
DIRECTORY = "<directory>"  # a directory in place of the file
DEVZERO = "<devzero>"      # a symbolic link to /dev/zero (endless bytes)
DEVNULL = "<devnull>"      # a symbolic link to /dev/null (an empty character device)
MISSING = "<missing>"      # the file removed
DANGLING = "<dangling>"    # a symbolic link to nothing
LOOP = "<loop>"            # a symbolic link to itself (ELOOP)


class Hang(BaseException):
    """Raised by the alarm: the case ran longer than its timeout."""


@dataclass
class Case:
    """One hostile input.

    ``argv(ctx)`` builds the inputs and returns the command line (without
    ``handeye``); ``expect`` is ``"error"`` (exit 2, one error line holding
    every string of ``names``), ``"ok"`` (exit 0; ``names`` must appear in the
    warning lines) or ``"any"`` (either, each with its contract). ``writes``
    are paths relative to ``tmp_path`` (a trailing ``/``: anything below) the
    command may write when it succeeds.
    """

    id: str
    argv: Callable
    expect: str = "error"
    names: tuple = ()
    writes: tuple = ()
    check: Callable | None = None
    mem: bool = False
    subprocess: bool = False
    timeout: float = 20.0

    @property
    def cmd(self) -> str:
        return self.id.split("/")[0]


# --------------------------------------------------------------------------- building inputs
class Ctx:
    """Inputs of one case, all under ``tmp``."""

    def __init__(self, tmp: Path, base: dict):
        self.tmp = tmp
        self.base = base  # paths of the module's clean inputs (read only)
        self.inputs = tmp / "in"
        self.inputs.mkdir()
        self.outdir = tmp / "out"
        self.outdir.mkdir()
        self.cwd = tmp / "cwd"
        self.cwd.mkdir()

    # files -------------------------------------------------------------
    def put(self, name: str, content) -> str:
        """Write ``content`` (bytes, str or a special marker) at ``in/name``; return its path."""
        return str(place(self.inputs / name, content))

    def out(self, name: str = "result.json") -> str:
        return str(self.outdir / name)

    def session(self, changes: dict | None = None, name: str = "s") -> str:
        """A copy of the clean session with ``changes`` ({relative path: content}) applied."""
        dst = self.tmp / name
        shutil.copytree(self.base["session"], dst)
        for rel, content in (changes or {}).items():
            place(dst / rel, content(dst) if callable(content) else content)
        return str(dst)

    def text(self, key: str, rel: str | None = None) -> str:
        p = self.base[key] if rel is None else self.base[key] / rel
        return p.read_text(encoding="utf-8")


def place(path: Path, content) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)
    if content is MISSING:
        pass
    elif content is FIFO:
        os.mkfifo(path)
    elif content is DIRECTORY:
        path.mkdir()
    elif content is DEVZERO:
        path.symlink_to("/dev/zero")
    elif content is DEVNULL:
        path.symlink_to("/dev/null")
    elif content is DANGLING:
        path.symlink_to(path.parent / "no-such-target")
    elif content is LOOP:
        path.symlink_to(path.name)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- PNG helpers
def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_claiming(width: int, height: int, depth: int = 8, colour: int = 0, rows: int = 2) -> bytes:
    """A PNG whose header claims ``width x height`` and whose data holds only ``rows`` rows."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    row_bytes = max(1, width * depth // 8)
    rows = rows if row_bytes * rows <= 1 << 20 else 0  # a header that lies: no need to fill gigabytes
    raw = b"".join(b"\x00" + bytes(row_bytes) for _ in range(rows))
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b"")


def png_bad_crc(good: bytes) -> bytes:
    b = bytearray(good)
    b[29] ^= 0xFF  # the IHDR CRC
    return bytes(b)


def encode(img: np.ndarray, ext: str = ".png") -> bytes:
    import cv2

    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


# --------------------------------------------------------------------------- damaged text families
BINARY = bytes(range(256)) * 16
HUGE_LINE = "x" * 3_000_000


def _with_nul(text: str) -> bytes:
    b = text.encode()
    k = len(b) // 2
    return b[:k] + b"\x00\x00" + b[k:]


def file_family(valid: str, kind: str):
    """(id, content) of damaged versions of a valid file: the same damage for every text format."""
    out = [
        ("empty", b""),
        ("whitespace", b"\n\n   \n\t\n"),
        ("binary", BINARY),
        ("latin1", (valid.rstrip("\n") + "\n# caf\xe9 na\xefve\n").encode("latin-1")),
        ("latin1-first-line", b"\xe9t\xe9\n" + valid.encode()),
        ("utf16", valid.encode("utf-16")),
        ("utf16be-nobom", valid.encode("utf-16-be")),
        ("nul-bytes", _with_nul(valid)),
        ("truncated-half", valid.encode()[: len(valid) // 2]),
        ("huge-line", (valid + HUGE_LINE + "\n").encode()),
        ("directory", DIRECTORY),
        ("fifo", FIFO),
        ("devzero", DEVZERO),
        ("devnull", DEVNULL),
        ("dangling-link", DANGLING),
        ("link-loop", LOOP),
        ("missing", MISSING),
    ]
    if kind == "yaml":
        out += [
            ("yaml-list", "- 1\n- 2\n"),
            ("yaml-scalar", "just words\n"),
            ("yaml-deep-nesting", "a: " + "[" * 50000 + "]" * 50000 + "\n"),
            ("yaml-deep-mapping", "".join("  " * i + f"k{i}:\n" for i in range(3000)) + "  " * 3000 + "v: 1\n"),
            ("yaml-anchor-bomb", _yaml_bomb(valid)),
            ("yaml-python-tag", valid + "pwn: !!python/object/apply:os.system ['touch PWNED']\n"),
            ("yaml-tab-indent", "a:\n\tb: 1\n"),
            ("yaml-unclosed-quote", valid + 'description: "never closed\n'),
            ("yaml-duplicate-doc", valid + "---\n" + valid),
        ]
    return out


def _yaml_bomb(valid: str) -> str:
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9]"]
    for i in range(1, 9):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n" + valid


def csv_family(header: str, row: str):
    """Damaged CSV files with a valid header/row pattern (the whole file refused or rows skipped)."""
    valid = header + "\n" + row + "\n"
    fam = [(i, c) for i, c in file_family(valid, "csv")]
    fam += [
        ("header-only", header + "\n"),
        ("wrong-header", "a,b,c\n" + row + "\n"),
        ("header-shouting", header.upper() + "\n" + row + "\n"),
        ("unclosed-quote", header + '\n"' + row + "\n" + row + "\n"),
        ("huge-field", header + "\n" + row + "," + "9" * 300_000 + "\n"),
    ]
    return fam


#: The damaged versions a second reader of the same kind is tried with (the first gets them all).
CORE = ("empty", "binary", "latin1", "utf16", "nul-bytes", "huge-line", "directory", "fifo", "devzero", "missing",
        "dangling-link", "yaml-deep-nesting", "yaml-anchor-bomb", "yaml-list", "yaml-python-tag")
SOME = ("binary", "utf16", "fifo", "devzero", "directory", "empty", "yaml-deep-nesting", "yaml-anchor-bomb",
        "yaml-python-tag", "missing")
NUMBERS_BAD = ["nan", "inf", "-inf", "1e308", "-1e308", "1e160", "1e400", "", "abc", "0x10", "1,5"]


# --------------------------------------------------------------------------- the module's clean inputs
@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A tiny rendered session, its track CSV and its result JSON (read only: snapshotted by every case)."""
    root = tmp_path_factory.mktemp("hostile-base")
    s = root / "session"
    assert main(["render", str(s), "--frames", "4", "--size", "160x120", "--truth", "default"]) == 0
    poses = root / "poses.csv"
    assert main(["track", str(s), "--out", str(poses), "--quiet"]) == 0
    result = root / "result.json"
    assert main(["replay", str(s), "--out", str(result), "--quiet"]) == 0
    from rtde_harness import write_hold_trajectory

    hold = root / "hold.csv"  # the stations held still, for sim:// recordings
    write_hold_trajectory(s / "robot.csv", hold)
    # held 1 s each, for the recordings that must see every station: a frame's durable write (fsync)
    # takes 0.1-0.3 s on these machines, more than a station held 0.5 s at speed=8
    slow = root / "hold-1s.csv"
    write_hold_trajectory(s / "robot.csv", slow, first_hold=1.0, hold=1.0)
    return {"hold": hold, "hold_1s": slow, "root": root, "session": s, "poses": poses, "result": result,
            "robot": s / "robot.csv", "truth": s / "truth.yaml", "rig": s / "rig.yaml", "marker": s / "marker.yaml"}


# --------------------------------------------------------------------------- case generators
CASES: list[Case] = []


def case(id, argv, expect="error", names=(), **kw):
    CASES.append(Case(id, argv, expect, tuple(names), **kw))


def _s(changes=None):
    """argv builder: track a damaged copy of the session."""
    return lambda ctx: ["track", ctx.session(changes), "--out", ctx.out("poses.csv"), "--quiet"]


TRACK_WRITES = ("out/poses.csv",)
REPLAY_WRITES = ("out/result.json",)


def _gen_session_files():
    # session.yaml ---------------------------------------------------------
    valid = "format: handeye-session/1\nframes_rectified: false\nsetup: eye-in-hand\ndescription: tiny\n"
    for vid, content in file_family(valid, "yaml"):
        if vid == "latin1":  # a Latin-1 comment: undecodable text, the file named
            pass
        case(f"track/session.yaml/{vid}", _s({"session.yaml": content}), names=["session.yaml"])
    for vid, text in [
        ("format-missing", "frames_rectified: false\n"),
        ("format-v2", "format: handeye-session/2\n"),
        ("format-number", "format: 1\n"),
        ("format-list", "format: [handeye-session/1]\n"),
        ("rectified-string", "format: handeye-session/1\nframes_rectified: 'yes'\n"),
        ("rectified-number", "format: handeye-session/1\nframes_rectified: 2\n"),
        ("rectified-no-R1", "format: handeye-session/1\nframes_rectified: true\n"),  # rig.yaml lacks R1
        ("setup-eye-to-hand", "format: handeye-session/1\nsetup: eye-to-hand\n"),
        ("setup-garbage", "format: handeye-session/1\nsetup: [1, 2]\n"),
        ("description-mapping", "format: handeye-session/1\ndescription: {a: [1, 2]}\n"),
        ("description-huge", "format: handeye-session/1\ndescription: " + "d" * 2_000_000 + "\n"),
    ]:
        exp = "ok" if vid in ("description-mapping",) else "error"
        names = (() if exp == "ok" else ["rig.yaml", "R1"] if vid == "rectified-no-R1"
                 else ["truth.yaml", "cam2base"] if vid == "setup-eye-to-hand" else ["session.yaml"])
        case(f"track/session.yaml/{vid}", _s({"session.yaml": text}), exp, names=names, writes=TRACK_WRITES)
    case("track/session-dir/is-a-file", lambda ctx: ["track", ctx.put("sess", "format: handeye-session/1\n"),
                                                     "--out", ctx.out("poses.csv")], names=["sess"])
    case("track/session-dir/fifo", lambda ctx: ["track", ctx.put("sess", FIFO), "--out", ctx.out("poses.csv")],
         names=["sess"])
    case("track/session-dir/devzero", lambda ctx: ["track", ctx.put("sess", DEVZERO), "--out", ctx.out("p.csv")],
         names=["sess"], mem=True)
    case("track/session-dir/empty-name", lambda ctx: ["track", "", "--out", ctx.out("poses.csv")])
    case("track/session-dir/empty-dir", lambda ctx: ["track", ctx.put("sess", DIRECTORY), "--out", ctx.out("p.csv")],
         names=["session.yaml"])
    case("track/session-dir/session.yaml-given", lambda ctx: ["track", str(Path(ctx.session()) / "session.yaml"),
                                                              "--out", ctx.out("poses.csv"), "--quiet"],
         "ok", writes=TRACK_WRITES)

    # rig.yaml ---------------------------------------------------------------
    rig_valid = None  # read at run time

    def rig(mutate):
        return _s({"rig.yaml": lambda d: mutate((d / "rig.yaml").read_text())})

    for vid, content in file_family("%YAML:1.0\n---\nimage_width: 160\nimage_height: 120\n", "yaml"):
        if vid == "yaml-python-tag" or vid not in CORE:
            continue  # not YAML OpenCV reads
        case(f"track/rig.yaml/{vid}", _s({"rig.yaml": content}), names=["rig.yaml"])

    def set_key(key, value):
        def f(text):
            lines = text.splitlines()
            out, skip = [], False
            for line in lines:
                if re.match(rf"^{key}:", line):
                    out.append(f"{key}: {value}")
                    skip = True
                    continue
                if skip and (line.startswith(" ") or line.startswith("\t")):
                    continue
                skip = False
                out.append(line)
            return "\n".join(out) + "\n"
        return f

    def drop_key(key):
        def f(text):
            return set_key(key, "DROPME")(text).replace(f"{key}: DROPME\n", "")
        return f

    def matrix(rows, cols, data):
        return f"!!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [{data}]"

    for key in ("K1", "D1", "K2", "D2", "R", "T"):
        case(f"track/rig.yaml/missing-{key}", rig(drop_key(key)), names=["rig.yaml", key])
        if key in ("K1", "R"):
            case(f"track/rig.yaml/{key}-a-word", rig(set_key(key, "identity")), names=["rig.yaml", key])
        case(f"track/rig.yaml/{key}-wrong-count", rig(set_key(key, matrix(3, 3, "1, 2, 3, 4"))),
             names=["rig.yaml", key])
        if key != "K1":
            continue
        case(f"track/rig.yaml/{key}-2x7", rig(set_key(key, matrix(2, 7, ", ".join(["0.5"] * 14)))),
             names=["rig.yaml", key])
        case(f"track/rig.yaml/{key}-nan", rig(set_key(key, matrix(3, 3, ", ".join([".nan"] * 9)))),
             names=["rig.yaml", key])
        case(f"track/rig.yaml/{key}-list-of-words", rig(set_key(key, "[a, b, c]")), names=["rig.yaml", key])
        case(f"track/rig.yaml/{key}-mapping", rig(set_key(key, "{x: 1}")), names=["rig.yaml", key])
    for key in ("image_width", "image_height"):
        for val in (("2000000000", "0", "-160", "1.5", "nan", "abc", "1e300", "[160]", "99999999999999999999")
                    if key == "image_width" else ("2000000000", "abc")):
            case(f"track/rig.yaml/{key}={val}", rig(set_key(key, val)), names=["rig.yaml", key])
        case(f"track/rig.yaml/missing-{key}", rig(drop_key(key)), names=["rig.yaml", key])
    for vid, val in [("K1-negative-focal", matrix(3, 3, "-100, 0, 80, 0, -100, 60, 0, 0, 1")),
                     ("K1-1e308", matrix(3, 3, "1e308, 0, 80, 0, 1e308, 60, 0, 0, 1")),
                     ("K1-zero", matrix(3, 3, ", ".join(["0"] * 9))),
                     ("K1-inf-centre", matrix(3, 3, "100, 0, .inf, 0, 100, 60, 0, 0, 1"))]:
        case(f"track/rig.yaml/{vid}", rig(set_key("K1", val)), names=["rig.yaml", "K1"])
    for vid, val in [("T-zero", matrix(3, 1, "0, 0, 0")), ("T-1e160", matrix(3, 1, "1e160, 0, 0")),
                     ("T-1e308", matrix(3, 1, "1e308, 1e308, 0")), ("T-vertical", matrix(3, 1, "0, -0.14, 0"))]:
        case(f"track/rig.yaml/{vid}", rig(set_key("T", val)),
             names=["rig.yaml", "vertical" if vid == "T-vertical" else "T"])
    for vid, val in [("R-not-rotation", matrix(3, 3, "1, 2, 3, 4, 5, 6, 7, 8, 9")),
                     ("R-mirror", matrix(3, 3, "-1, 0, 0, 0, 1, 0, 0, 0, 1")),
                     ("R-rotvec-1e300", matrix(3, 1, "1e300, 0, 0")),
                     ("R-rotvec-nan", matrix(3, 1, ".nan, 0, 0"))]:
        case(f"track/rig.yaml/{vid}", rig(set_key("R", val)), names=["rig.yaml", "R"])
    for vid, val in [("D1-1e308", matrix(1, 5, "1e308, 0, 0, 0, 0")),
                     ("D1-1e160", matrix(1, 5, "1e160, -1e160, 0, 0, 0"))]:
        case(f"track/rig.yaml/{vid}", rig(set_key("D1", val)), names=["rig.yaml", "D1"])
    case("track/rig.yaml/dt-garbage", rig(set_key("K1", "!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: zz\n"
                                                          "   data: [1, 0, 0, 0, 1, 0, 0, 0, 1]")),
         names=["rig.yaml"])
    case("track/rig.yaml/rows-1e9", rig(set_key("K1", matrix(1000000000, 1000000000, "1"))), names=["rig.yaml"])
    case("track/rig.yaml/rows-negative", rig(set_key("K1", matrix(-3, -3, "1"))), names=["rig.yaml"])
    case("track/rig.yaml/plain-yaml-no-header", rig(lambda t: t.replace("%YAML:1.0\n", "").replace("%YAML 1.2\n", "")),
         "any", names=["rig.yaml"], writes=TRACK_WRITES)

    # marker.yaml --------------------------------------------------------------
    m_valid = "name: m\npoints:\n  - [0.0, 0.0, 0.0]\n  - [0.05, 0.0, 0.0]\n  - [0.0, 0.08, 0.0]\n  - [0.07, 0.11, 0.0]\n"
    for vid, content in file_family(m_valid, "yaml"):
        if vid not in CORE:
            continue
        case(f"track/marker.yaml/{vid}", _s({"marker.yaml": content}), names=["marker.yaml"])
    for vid, pts in [
        ("points-missing", "name: m\n"),
        ("points-word", "points: many\n"),
        ("points-mapping", "points: {a: 1}\n"),
        ("points-empty", "points: []\n"),
        ("points-3", "points: [[0,0,0],[0.05,0,0],[0,0.08,0]]\n"),
        ("points-2d", "points: [[0,0],[0.05,0],[0,0.08],[0.07,0.11]]\n"),
        ("points-ragged", "points: [[0,0,0],[0.05,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-words", "points: [[a,b,c],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-nan", "points: [[.nan,0,0],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-inf", "points: [[.inf,0,0],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-1e308", "points: [[1e308,0,0],[-1e308,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-1e160", "points: [[1e160,0,0],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("points-millimetres", "points: [[0,0,0],[50,0,0],[0,80,0],[70,110,0]]\n"),
        ("points-same", "points: [[0,0,0],[0,0,0],[0,0,0],[0,0,0]]\n"),
        ("points-collinear", "points: [[0,0,0],[0.05,0,0],[0.13,0,0],[0.31,0,0]]\n"),
        ("points-ambiguous", "points: [[0,0,0],[0.1,0,0],[0.1,0.1,0],[0,0.1,0]]\n"),
        ("points-100000", "points: [" + ",".join(f"[{i * 1e-5:.6f},{(i * i) % 997 * 1e-5:.6f},0]"
                                                 for i in range(100000)) + "]\n"),
        ("points-alias-bomb", _yaml_bomb("") + "points: *a8\n"),
        ("points-flow-bomb", "points: [" + ",".join(["[0,0,0]"] * 4) + "]\nname: " + "[" * 30 + "]" * 30 + "\n"),
        ("points-bool", "points: [[true,false,true],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n"),
        ("name-huge-mapping", "name: {a: [1, 2]}\n" + m_valid.split("\n", 1)[1]),
    ]:
        exp = "any" if vid in ("name-huge-mapping",) else "error"
        case(f"track/marker.yaml/{vid}", _s({"marker.yaml": pts}), exp, names=["marker.yaml"], writes=TRACK_WRITES)

    # frames.csv -----------------------------------------------------------------
    row = "1.0,frames/000000_left.png,frames/000000_right.png"
    for vid, content in csv_family("t,left,right", row):
        exp = "error"
        if vid in ("huge-line", "huge-field", "unclosed-quote", "nul-bytes", "truncated-half", "latin1"):
            exp = "any"  # the header is intact: damaged rows may be skipped and the run go on
        if vid == "header-only":
            exp = "any"  # no frames: an empty track, or an error saying so
        case(f"track/frames.csv/{vid}", _s({"frames.csv": content}), exp, names=["frames.csv"],
             writes=TRACK_WRITES)

    def frames_row(k, new_row):
        def f(d):
            lines = (d / "frames.csv").read_text().splitlines()
            lines[1 + k] = new_row
            return "\n".join(lines) + "\n"
        return f

    for val in ["nan", "inf", "-1e308", "1e400", "", "abc", "1e-320"]:
        exp = "ok"
        case(f"track/frames.csv/t={val or 'empty'}", _s({"frames.csv": frames_row(1, f"{val},frames/000001_left.png,"
                                                                               "frames/000001_right.png")}),
             exp, names=["frames.csv"] if val not in ("1e-320",) else (), writes=TRACK_WRITES)
    for vid, new in [
        ("left-etc-passwd", "3.0,/etc/passwd,frames/000001_right.png"),
        ("left-escapes", "3.0,../../../../../../../../etc/hostname,frames/000001_right.png"),
        ("left-directory", "3.0,frames,frames/000001_right.png"),
        ("left-empty", "3.0,,frames/000001_right.png"),
        ("left-missing", "3.0,frames/nope.png,frames/000001_right.png"),
        ("left-proc-self-mem", "3.0,/proc/self/mem,frames/000001_right.png"),
        ("left-dev-zero", "3.0,/dev/zero,frames/000001_right.png"),
        ("left-dev-stdin", "3.0,/dev/stdin,frames/000001_right.png"),
        ("same-image-twice", "3.0,frames/000001_left.png,frames/000001_left.png"),
        ("duplicate-t", "1.0,frames/000001_left.png,frames/000001_right.png"),
        ("too-many-columns", "3.0,frames/000001_left.png,frames/000001_right.png,extra"),
        ("too-few-columns", "3.0,frames/000001_left.png"),
        ("quoted-newline", '3.0,"frames/000001\n_left.png",frames/000001_right.png'),
    ]:
        names = () if vid == "same-image-twice" else ("frames",)
        case(f"track/frames.csv/{vid}", _s({"frames.csv": frames_row(1, new)}), "ok", names=names,
             writes=TRACK_WRITES, mem=vid in ("left-dev-zero", "left-proc-self-mem", "left-dev-stdin"))
    case("track/frames.csv/crlf", _s({"frames.csv": lambda d: (d / "frames.csv").read_text().replace("\n", "\r\n")}),
         "ok", writes=TRACK_WRITES)
    case("track/frames.csv/bom", _s({"frames.csv": lambda d: "\ufeff" + (d / "frames.csv").read_text()}),
         "ok", writes=TRACK_WRITES)
    case("track/frames.csv/2000-rows-missing-images",
         _s({"frames.csv": "t,left,right\n" + "".join(f"{k}.0,frames/x{k}.png,frames/y{k}.png\n"
                                                        for k in range(1, 2001))}),
         "ok", names=["x1.png", "x2000.png"], writes=TRACK_WRITES, timeout=30)

    # images ------------------------------------------------------------------------
    def img(content_fn):
        return _s({"frames/000001_left.png": content_fn})

    def read_png(d):
        return (d / "frames/000001_left.png").read_bytes()

    def decoded(d):
        import cv2

        return cv2.imread(str(d / "frames/000001_left.png"), cv2.IMREAD_UNCHANGED)

    images = [
        ("truncated-png", lambda d: read_png(d)[:100]),
        ("truncated-png-8-bytes", lambda d: read_png(d)[:8]),
        ("truncated-png-ihdr-only", lambda d: read_png(d)[:33]),
        ("png-bad-crc", lambda d: png_bad_crc(read_png(d))),
        ("jpeg-in-png", lambda d: encode(decoded(d), ".jpg")),
        ("bmp-in-png", lambda d: encode(decoded(d), ".bmp")),
        ("tiff-in-png", lambda d: encode(decoded(d), ".tiff")),
        ("claims-2^31-pixels", lambda d: png_claiming(46341, 46341)),
        ("claims-2^32-pixels", lambda d: png_claiming(65536, 65536)),
        ("claims-4e8-pixels", lambda d: png_claiming(20000, 20000)),
        ("claims-1x2^31", lambda d: png_claiming(2**31 - 1, 1)),
        ("claims-0x0", lambda d: png_claiming(0, 0)),
        ("colour-png", lambda d: encode(np.dstack([decoded(d)] * 3))),
        ("16-bit-png", lambda d: encode(decoded(d).astype(np.uint16) * 257)),
        ("1-bit-png", lambda d: png_claiming(160, 120, depth=1, rows=120)),
        ("wrong-size", lambda d: encode(decoded(d)[:60, :80])),
        ("bigger-than-rig", lambda d: encode(np.zeros((1200, 1600), np.uint8))),
        ("all-white", lambda d: encode(np.full((120, 160), 255, np.uint8))),
        ("text", b"this is not an image\n"),
        ("empty", b""),
        ("directory", DIRECTORY),
        ("fifo", FIFO),
        ("devzero", DEVZERO),
        ("dangling-link", DANGLING),
        ("link-loop", LOOP),
        ("missing", MISSING),
    ]
    for vid, content in images:
        names = () if vid in ("all-white",) else ("000001_",)
        # a FIFO hangs a reader and a huge header aborts a decoder without returning to Python: a subprocess
        sub = vid in ("fifo", "claims-2^31-pixels", "claims-1x2^31")
        case(f"track/image/{vid}", img(content), "ok", names=names, writes=TRACK_WRITES, subprocess=sub,
             timeout=10 if sub else 20,
             mem=vid in ("devzero", "claims-2^32-pixels", "claims-4e8-pixels"))
    for vid in ("jpeg-in-png", "claims-2^31-pixels", "truncated-png", "fifo"):
        content = dict(images)[vid]
        case(f"replay/image/{vid}", lambda ctx, c=content: ["replay", ctx.session({"frames/000002_right.png": c}),
                                                            "--out", ctx.out(), "--quiet"],
             "ok", names=["000002_right.png"], writes=REPLAY_WRITES, mem=vid.startswith("claims"),
             timeout=5 if vid == "fifo" else 20)
    case("track/image/all-frames-damaged",
         _s({f"frames/{k:06d}_{s}.png": b"junk" for k in range(4) for s in ("left", "right")}),
         "any", names=["000000_left.png"], writes=TRACK_WRITES)


def _gen_robot_csv():
    row = "1.0,0.2,-0.1,1.0,-1.6,-2.5,-0.5"
    header = "t,x,y,z,rx,ry,rz"

    def replay_with(content):
        return lambda ctx: ["replay", ctx.session({"robot.csv": content}), "--out", ctx.out(), "--quiet"]

    for vid, content in csv_family(header, row):
        if vid not in CORE + ("header-only", "wrong-header", "huge-field", "unclosed-quote"):
            continue
        case(f"replay/robot.csv/{vid}", replay_with(content), names=["robot.csv"])

    def robot_row(k, fn):
        def f(d):
            lines = (d / "robot.csv").read_text().splitlines()
            fields = lines[1 + k].split(",")
            lines[1 + k] = ",".join(fn(fields))
            return "\n".join(lines) + "\n"
        return f

    for col, name in ((1, "x"), (4, "rx"), (0, "t")):
        for val in NUMBERS_BAD if name == "x" else ("nan", "1e400", "abc", ""):
            def fn(fields, col=col, val=val):
                fields[col] = val
                return fields
            exp = "ok"
            case(f"replay/robot.csv/{name}={val or 'empty'}", replay_with(robot_row(2, fn)), exp,
                 names=["robot.csv"], writes=REPLAY_WRITES)
    for vid, fn in [
        ("rotation-1e300", lambda f: f[:4] + ["1e300", "1e300", "1e300"]),
        ("rotation-norm-1e10", lambda f: f[:4] + ["1e10", "0", "0"]),
        ("translation-1e160-all", lambda f: [f[0]] + ["1e160"] * 3 + f[4:]),
        ("t-1e300", lambda f: ["1e300"] + f[1:]),
        ("t-negative", lambda f: ["-5"] + f[1:]),
        ("extra-column", lambda f: f + ["7"]),
        ("six-columns", lambda f: f[:6]),
    ]:
        case(f"replay/robot.csv/{vid}", replay_with(robot_row(1, fn)), "ok", names=["robot.csv"],
             writes=REPLAY_WRITES)
    case("replay/robot.csv/every-row-absurd",
         replay_with(lambda d: "t,x,y,z,rx,ry,rz\n" + "".join(f"{k}.0,1e160,0,0,0,0,1e300\n" for k in range(1, 9))),
         names=["robot.csv"])


def _gen_truth():
    valid_truth = None

    def replay_truth(content, extra=()):
        return lambda ctx: ["replay", ctx.session({"truth.yaml": content}), "--out", ctx.out(), "--quiet", *extra]

    for vid, content in file_family("cam2gripper: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "yaml"):
        if vid == "missing" or vid not in CORE:
            continue  # a session without truth.yaml is fine
        case(f"replay/truth.yaml/{vid}", replay_truth(content), names=["truth.yaml"])
    eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
    for vid, text in [
        ("no-cam2gripper", f"marker2base: {eye}\n"),
        ("cam2gripper-3x3", f"cam2gripper: [[1,0,0],[0,1,0],[0,0,1]]\nmarker2base: {eye}\n"),
        ("cam2gripper-words", f"cam2gripper: identity\nmarker2base: {eye}\n"),
        ("cam2gripper-nan", f"cam2gripper: [[.nan,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\nmarker2base: {eye}\n"),
        ("cam2gripper-1e308", f"cam2gripper: [[1,0,0,1e308],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\nmarker2base: {eye}\n"),
        ("cam2gripper-not-rigid", f"cam2gripper: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\nmarker2base: {eye}\n"),
        ("cam2gripper-ragged", f"cam2gripper: [[1,0,0,0],[0,1,0],[0,0,1,0],[0,0,0,1]]\nmarker2base: {eye}\n"),
        ("time-offset-nan", f"cam2gripper: {eye}\nmarker2base: {eye}\ntime_offset_s: .nan\n"),
        ("time-offset-word", f"cam2gripper: {eye}\nmarker2base: {eye}\ntime_offset_s: soon\n"),
    ]:
        exp = "any" if vid.startswith("time-offset") else "error"
        case(f"replay/truth.yaml/{vid}", replay_truth(text), exp, names=["truth.yaml"], writes=REPLAY_WRITES)


def _gen_track_replay_options():
    for cmd, writes in (("track", "poses.csv"), ("replay", "result.json")):
        def av(ctx, out, cmd=cmd):
            return [cmd, str(ctx.base["session"]), "--out", out, "--quiet"]

        for vid, out in _out_family(full=cmd == "track"):
            case(f"{cmd}/--out/{vid}", lambda ctx, out=out, av=av: av(ctx, out(ctx)), names=["--out"])
    for vid, out in _out_family():
        case(f"replay/--poses/{vid}", lambda ctx, out=out: ["replay", str(ctx.base["session"]), "--out", ctx.out(),
                                                             "--poses", out(ctx), "--quiet"], names=["--poses"])
    case("replay/--policy-bogus", lambda ctx: ["replay", str(ctx.base["session"]), "--out", ctx.out(),
                                               "--policy", "best"], names=["--policy"])
    case("replay/--rms-bogus", lambda ctx: ["replay", str(ctx.base["session"]), "--out", ctx.out(),
                                            "--rms", "loud"], names=["--rms"])
    case("replay/--rms-truth-without-truth", lambda ctx: ["replay", ctx.session({"truth.yaml": MISSING}),
                                                          "--out", ctx.out(), "--rms", "truth"], names=["--rms"])
    case("replay/--out-same-as-robot.csv", lambda ctx: ["replay", ctx.session(), "--out",
                                                        str(ctx.tmp / "s" / "robot.csv"), "--quiet"],
         names=["--out", "robot.csv"])
    case("replay/--poses-same-as-frames.csv", lambda ctx: ["replay", ctx.session(), "--out", ctx.out(), "--poses",
                                                           str(ctx.tmp / "s" / "frames.csv"), "--quiet"],
         names=["--poses", "frames.csv"])
    case("replay/--out-an-image", lambda ctx: ["replay", ctx.session(), "--out",
                                               str(ctx.tmp / "s" / "frames" / "000000_left.png"), "--quiet"],
         names=["--out", "000000_left.png"])
    case("replay/--out-in-session-dir", lambda ctx: ["replay", ctx.session(), "--out",
                                                     str(ctx.tmp / "s" / "result.json"), "--quiet"],
         "ok", writes=("s/result.json",))
    case("track/--out-same-as-rig.yaml", lambda ctx: ["track", ctx.session(), "--out",
                                                      str(ctx.tmp / "s" / "rig.yaml"), "--quiet"],
         names=["--out", "rig.yaml"])
    case("solve/--out-same-as-robot", lambda ctx: (lambda r: ["solve", str(ctx.base["poses"]), r, "--out", r])(
        ctx.put("robot.csv", ctx.base["robot"].read_text())), names=["--out", "robot.csv"])
    def fleet(out_dir, *sessions):
        return lambda ctx: ["replay", *(sessions and [f(ctx) for f in sessions] or [str(ctx.base["session"])]),
                            "--out-dir", out_dir(ctx), "--jobs", "1", "--quiet"]

    for vid, out_dir in [("empty", lambda ctx: ""), ("a-file", lambda ctx: ctx.put("f.txt", "x\n")),
                         ("missing", lambda ctx: str(ctx.tmp / "no" / "dir")), ("dev-null", lambda ctx: "/dev/null"),
                         ("fifo", lambda ctx: ctx.put("ff", FIFO))]:
        case(f"replay/--out-dir/{vid}", fleet(out_dir), names=["--out-dir"])
    case("replay/--out-dir/same-name-twice", fleet(lambda ctx: str(ctx.outdir), lambda ctx: ctx.session(name="a/s"),
                                                   lambda ctx: ctx.session(name="b/s")),
         "ok", writes=("out/s.json", "out/s-2.json", "out/summary.csv"))
    case("replay/--out-dir-with-out", lambda ctx: ["replay", str(ctx.base["session"]), "--out-dir", str(ctx.outdir),
                                                   "--out", ctx.out()], names=["--out"])
    case("track/unknown-option", lambda ctx: ["track", str(ctx.base["session"]), "--out", ctx.out(), "--bogus"],
         names=["--bogus"])
    case("track/missing-out", lambda ctx: ["track", str(ctx.base["session"])], names=["--out"])


def _out_family(full=False):
    """Output paths that must be refused, as (id, ctx -> path)."""
    return [o for o in _OUT if full or o[0] in ("empty", "dev-null", "missing-dir", "a-directory", "symlink", "fifo")]


def _out():
    return [
        ("empty", lambda ctx: ""),
        ("blank", lambda ctx: "   "),
        ("dev-null", lambda ctx: "/dev/null"),
        ("missing-dir", lambda ctx: str(ctx.tmp / "no" / "such" / "dir" / "out.file")),
        ("a-directory", lambda ctx: str(ctx.outdir)),
        ("symlink", lambda ctx: (place(ctx.outdir / "target.txt", "keep me\n"),
                                 place(ctx.outdir / "link", DANGLING).unlink(),
                                 (ctx.outdir / "link").symlink_to(ctx.outdir / "target.txt"),
                                 str(ctx.outdir / "link"))[-1]),
        ("fifo", lambda ctx: ctx.put("out.fifo", FIFO)),
        ("under-a-file", lambda ctx: str(Path(ctx.put("plain.txt", "x\n")) / "out.file")),
        ("dangling-symlink", lambda ctx: ctx.put("dangling", DANGLING)),
        ("proc", lambda ctx: "/proc/self/status"),
    ]


_OUT = _out()


def _gen_solve():
    def solve(poses=None, robot=None, extra=()):
        def f(ctx):
            p = poses(ctx) if poses else str(ctx.base["poses"])
            r = robot(ctx) if robot else str(ctx.base["robot"])
            return ["solve", p, r, "--out", ctx.out(), *extra]
        return f

    header = "t,ok,x,y,z,rx,ry,rz,residual_m"
    row = "1.0,1,-0.48,0.25,0.90,2.95,-0.09,0.61,0.0003"
    for vid, content in csv_family(header, row):
        if vid not in CORE + ("header-only", "wrong-header", "huge-field"):
            continue
        exp = "error"
        case(f"solve/poses/{vid}", solve(poses=lambda ctx, c=content: ctx.put("poses.csv", c)), exp,
             names=["poses.csv"], writes=REPLAY_WRITES)

    def pose_row(fn, k=1):
        def f(ctx):
            lines = ctx.base["poses"].read_text().splitlines()
            lines[1 + k] = ",".join(fn(lines[1 + k].split(",")))
            return ctx.put("poses.csv", "\n".join(lines) + "\n")
        return f

    for col, name in ((2, "x"), (5, "rx"), (1, "ok")):
        for val in NUMBERS_BAD if name == "x" else ("nan", "inf", "abc", "2") if name == "ok" else (
                "nan", "inf", "abc", "1e300"):
            def fn(fields, col=col, val=val):
                fields[col] = val
                return fields
            case(f"solve/poses/{name}={val or 'empty'}", solve(poses=pose_row(fn)), "ok", names=["poses.csv"],
                 writes=REPLAY_WRITES)
    for vid, fn in [("rotation-1e300", lambda f: f[:5] + ["1e300", "1e300", "1e300"] + f[8:]),
                    ("duplicate-t", lambda f: ["1.0"] + f[1:]),
                    ("t-back-in-time", lambda f: ["0.5"] + f[1:])]:
        case(f"solve/poses/{vid}", solve(poses=pose_row(fn, 2)), "ok", names=["poses.csv"], writes=REPLAY_WRITES)

    rob_header, rob_row = "t,x,y,z,rx,ry,rz", "1.0,0.2,-0.1,1.0,-1.6,-2.5,-0.5"
    for vid, content in csv_family(rob_header, rob_row):
        if vid not in SOME + ("header-only", "wrong-header", "huge-field"):
            continue
        case(f"solve/robot/{vid}", solve(robot=lambda ctx, c=content: ctx.put("robot.csv", c)), names=["robot.csv"])
    case("solve/robot-and-poses-swapped", lambda ctx: ["solve", str(ctx.base["robot"]), str(ctx.base["poses"]),
                                                       "--out", ctx.out()], names=["robot.csv"])
    case("solve/same-file-twice", lambda ctx: ["solve", str(ctx.base["poses"]), str(ctx.base["poses"]),
                                               "--out", ctx.out()], names=["poses.csv"])
    case("solve/no-time-overlap", solve(robot=lambda ctx: ctx.put(
        "robot.csv", ctx.base["robot"].read_text().replace("\n1.0,", "\n1001.0,").replace("\n3.0,", "\n1003.0,")
        .replace("\n5.0,", "\n1005.0,").replace("\n7.0,", "\n1007.0,"))), names=["robot.csv"])

    # --truth
    eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
    for vid, content in file_family(f"cam2gripper: {eye}\n", "yaml"):
        if vid not in SOME:
            continue
        case(f"solve/--truth/{vid}", solve(extra=()) if False else
             (lambda ctx, c=content: ["solve", str(ctx.base["poses"]), str(ctx.base["robot"]), "--out", ctx.out(),
                                      "--truth", ctx.put("truth.yaml", c)]), names=["truth.yaml"])
    for vid, text in [("3x3", "cam2gripper: [[1,0,0],[0,1,0],[0,0,1]]\n"), ("words", "cam2gripper: eye\n"),
                      ("nan", "cam2gripper: [[.nan,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"),
                      ("1e308", "cam2gripper: [[1,0,0,1e308],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"),
                      ("ragged", "cam2gripper: [[1,0,0,0],[0,1,0],[0,0,1,0],[0,0,0,1]]\n"),
                      ("mapping", "cam2gripper: {a: 1}\n")]:
        case(f"solve/--truth/{vid}", lambda ctx, t=text: ["solve", str(ctx.base["poses"]), str(ctx.base["robot"]),
                                                          "--out", ctx.out(), "--truth", ctx.put("truth.yaml", t)],
             names=["truth.yaml"])
    for val in ("nan", "inf", "-1", "0", "-inf", "1e308", "abc"):
        exp = "any" if val == "1e308" else "error"
        case(f"solve/--max-gap={val}", solve(extra=("--max-gap", val)), exp, names=["--max-gap"],
             writes=REPLAY_WRITES)
    for opt in ("--quaternion-order", "--camera-quaternion-order", "--robot-quaternion-order", "--units",
                "--camera-units", "--robot-units", "--camera-poses", "--robot-poses", "--setup"):
        for val in ("wzyx", "", "XYZW "):
            case(f"solve/{opt}={val!r}", solve(extra=(opt, val)), names=[opt])
    for val in ("1e12", "1.7e18"):        # a header-less file stamped in ms or ns since 1970
        case(f"solve/tum-times-{val}", lambda ctx, v=val: [
            "solve", ctx.put("eye.txt", "".join(f"{float(v) + k} 0 0 0.5 0 0 0 1\n" for k in range(4))),
            str(ctx.base["robot"]), "--out", ctx.out()], names=["eye.txt"])
    for vid, out in _out_family():
        case(f"solve/--out/{vid}", lambda ctx, out=out: ["solve", str(ctx.base["poses"]), str(ctx.base["robot"]),
                                                         "--out", out(ctx)], names=["--out"])
    case("solve/--policy-bogus", solve(extra=("--policy", "x")), names=["--policy"])
    case("solve/--rms-truth-no-truth", solve(extra=("--rms", "truth")), names=["--rms"])
    case("solve/poses-devzero-robot-fifo", solve(poses=lambda ctx: ctx.put("p.csv", DEVZERO),
                                                 robot=lambda ctx: ctx.put("r.csv", FIFO)), names=["p.csv"], mem=True)


def _gen_report():
    def report(result=None, out=None, extra=()):
        def f(ctx):
            r = result(ctx) if result else str(ctx.base["result"])
            o = out(ctx) if out else ctx.out("report.png")
            return ["report", r, "--out", o, *extra]
        return f

    valid = '{"format": "handeye-result/1", "history": []}\n'
    for vid, content in file_family(valid, "json"):
        if vid not in CORE + ("utf16be-nobom", "truncated-half", "link-loop"):
            continue
        case(f"report/result/{vid}", report(result=lambda ctx, c=content: ctx.put("result.json", c)),
             names=["result.json"])
    for vid, text in [
        ("json-deep-nesting", "[" * 100000 + "]" * 100000),
        ("json-deep-object", '{"format": "handeye-result/1", "history": ' + "[" * 100000 + "]" * 100000 + "}"),
        ("json-list", "[1, 2]"),
        ("json-string", '"handeye-result/1"'),
        ("json-no-format", '{"history": []}'),
        ("json-format-v2", '{"format": "handeye-result/2"}'),
        ("json-history-dict", '{"format": "handeye-result/1", "history": {"a": 1}}'),
        ("json-fused-list", '{"format": "handeye-result/1", "fused": [1]}'),
        ("json-trailing-garbage", valid + "garbage"),
        ("json-duplicate-object", valid + valid),
        ("json-1e400", '{"format": "handeye-result/1", "history": [1e400]}'),
    ]:
        exp = "any" if vid in ("json-1e400",) else "error"
        case(f"report/result/{vid}", report(result=lambda ctx, t=text: ctx.put("result.json", t)), exp,
             names=["result.json"], writes=("out/report.png",))
    hist_ok = ("out/report.png",)
    for vid, history in [
        ("history-junk-entries", '[1, "a", null, [], {"station_k": "x"}, {"rms_rotation": {}}]'),
        ("history-nan", '[{"station_k": NaN, "rms_rotation": NaN, "rms_translation": Infinity}]'),
        ("history-1e308", '[{"station_k": 1e308, "rms_rotation": 1e308, "rms_translation": -1e308, "sin_alpha0": 1e308,'
                          ' "beta0": 1e308, "d0": 1e308}]'),
        ("history-bools", '[{"station_k": true, "rms_rotation": false, "rms_translation": true}]'),
    ]:
        text = '{"format": "handeye-result/1", "history": ' + history + "}"
        case(f"report/result/{vid}", report(result=lambda ctx, t=text: ctx.put("result.json", t)), "ok",
             writes=hist_ok)

    def mutate_result(fn):
        def f(ctx):
            res = json.loads(ctx.base["result"].read_text())
            fn(res)
            return ctx.put("result.json", json.dumps(res))
        return f

    for vid, fn in [
        ("fused-history-junk", lambda r: r.__setitem__("fused_history", [1, "x", {"station": "a"}, None])),
        ("fused-history-nan", lambda r: r.__setitem__("fused_history", [{"station": 1, "std_rotation_deg": float("nan"),
                                                                           "std_translation_mm": float("inf")}])),
        ("fused-strings", lambda r: r.__setitem__("fused", {"std_rotation_deg": "small", "converged": "maybe"})),
        ("cam2gripper-1e308", lambda r: r.__setitem__("cam2gripper", [[1e308] * 4] * 4)),
        ("stations-dropped-junk", lambda r: r.__setitem__("stations_dropped", [None, 1, "a"])),
    ]:
        case(f"report/result/{vid}", report(result=mutate_result(fn)), "ok", writes=hist_ok)
    for vid, out in _out_family(full=True):
        case(f"report/--out/{vid}", report(out=out), names=["--out"])
    case("report/--out/unknown-extension", report(out=lambda ctx: ctx.out("report.xyz")), names=["--out", "xyz"])
    case("report/--out/noext", report(out=lambda ctx: ctx.out("noext")), "ok", writes=("out/noext",),
         check=_printed_is_written)
    case("report/--out/relative-noext", lambda ctx: ["report", str(ctx.base["result"]), "--out", "rel"], "ok",
         writes=("cwd/rel",), check=_printed_is_written)
    case("report/--out/uppercase-PNG", report(out=lambda ctx: ctx.out("R.PNG")), "ok", writes=("out/R.PNG",),
         check=_printed_is_written)
    case("report/--out/svg", report(out=lambda ctx: ctx.out("r.svg")), "ok", writes=("out/r.svg",),
         check=_printed_is_written)
    case("report/--out/dot-only", report(out=lambda ctx: ctx.out(".")), names=["--out"])
    case("report/--title-huge", report(extra=("--title", "T" * 100000)), "ok", writes=hist_ok)
    case("report/--title-control-chars", report(extra=("--title", "a\x1b[31m\r\n$\\frac{1}{0}$")), "any",
         writes=hist_ok, names=["--title"])
    case("report/result-is-out", lambda ctx: (lambda p: ["report", p, "--out", p])(
        ctx.put("r.json", ctx.base["result"].read_text())), names=["--out", "r.json"])


def _printed_is_written(ctx, rc, lines, out_text=""):
    """report prints the file it wrote: that file exists (not another name)."""
    m = re.search(r"report\s+(\S.*)$", out_text, re.M)
    if not m:
        return f"no 'report PATH' line on stdout: {out_text!r}"
    printed = m.group(1).strip()
    p = Path(printed) if os.path.isabs(printed) else ctx.cwd / printed
    if not p.is_file():
        return f"report printed {printed!r}, which was not written"
    return None


def _gen_render():
    def render(*extra, out=None):
        def f(ctx):
            o = out(ctx) if out else str(ctx.outdir / "session")
            return ["render", o, "--frames", "2", "--size", "160x120", *extra]
        return f

    ok_w = ("out/session/",)
    for vid, out in [
        ("out-is-file", lambda ctx: ctx.put("file.txt", "x\n")),
        ("out-fifo", lambda ctx: ctx.put("fifo", FIFO)),
        ("out-devnull", lambda ctx: "/dev/null"),
        ("out-devzero-link", lambda ctx: ctx.put("zero", DEVZERO)),
        ("out-empty", lambda ctx: ""),
        ("out-not-empty", lambda ctx: (place(ctx.outdir / "full" / "keep.txt", "x"), str(ctx.outdir / "full"))[1]),
        ("out-missing-parent", lambda ctx: str(ctx.tmp / "no" / "such" / "parent" / "session")),
        ("out-proc", lambda ctx: "/proc/self"),
    ]:
        case(f"render/{vid}", render(out=out), names=["render"] if vid == "out-empty" else ())
    case("render/out-symlink-to-empty-dir", render(out=lambda ctx: (os.symlink(ctx.inputs, ctx.outdir / "ln"),
                                                                     str(ctx.outdir / "ln"))[1]),
         "ok", writes=("in/",))
    case("render/--force-into-planted-symlink", render("--force", out=lambda ctx: (
        place(ctx.outdir / "full" / "robot.csv", DANGLING).unlink(),
        (ctx.outdir / "full" / "robot.csv").symlink_to(ctx.put("victim.txt", "precious\n")),
        str(ctx.outdir / "full"))[-1]), names=["robot.csv"], writes=("out/full/",),
        check=lambda ctx, rc, lines: None if (ctx.inputs / "victim.txt").read_text() == "precious\n"
        else "the file behind the planted link was overwritten")
    bad = {
        "--frames": ["1", "-5", "1000000000", "x"],
        "--size": ["1x1", "2000000000x2000000000", "100000x100000", "axb", "-752x582", "752x582x3"],
        "--baseline": ["0", "nan", "inf", "1e-12"],
        "--toe-in": ["nan", "1e308", "90"],
        "--fps": ["0", "nan", "inf"],
        "--robot-rate": ["nan", "1e7"],
        "--read-noise": ["nan", "-1", "1e308"],
        "--robot-noise-mm": ["nan", "1e308"],
        "--robot-noise-deg": ["-1"],
        "--hidden-prob": ["nan", "2"],
        "--strays": ["-1", "10000000"],
        "--seed": ["-1", "x"],
        "--time-offset": ["nan", "inf", "0.5"],
        "--bit-depth": ["12"],
        "--mode": ["spiral"],
        "--approach-distance": ["nan,0.5", "0.5,0.6", "5,0.5", "x", "1,2,3", "inf,0.5", "1.5,0.1"],
        "--approach-move": ["0,1", "nan,0.1", "x", "0.1", "0.05,1e9"],
        "--approach-lateral": ["0", "-1", "nan", "inf", "x"],
        "--approach-rotation": ["40,10", "nan,10", "0,1000", "-5,10"],
    }
    for opt, values in bad.items():
        for v in values:
            mode = ("continuous" if opt in ("--fps", "--robot-rate", "--time-offset")
                    else "approach" if opt.startswith("--approach-") else None)
            extra = (opt, v) + (("--mode", mode) if mode else ())
            case(f"render/{opt}={v}", render(*extra), names=[opt])
    for opt, v in (("--approach-lateral", "0.06"), ("--approach-move", "free")):
        case(f"render/{opt}-without-approach-mode", render(opt, v), names=[opt])
    case("render/approach-that-cannot-be-placed", render("--mode", "approach", "--approach-lateral", "1e-9"),
         names=["--approach-lateral"])
    case("render/--frames-with-continuous-1e7-fps", render("--mode", "continuous", "--fps", "1e7"), names=["--fps"])
    case("render/ok-small", render(), "ok", writes=ok_w,
         check=lambda ctx, rc, lines: None if (ctx.outdir / "session" / "session.yaml").is_file() else "no session")
    case("render/ok-seed-huge", render("--seed", str(2**70)), "any", names=["--seed"], writes=ok_w)


def _gen_simulate():
    def sim(*extra):
        return lambda ctx: ["simulate", "--trials", "1", "--stations", "10", "--anchor-trials", "0", "--jobs", "1",
                            "--policy", "shi", *extra]

    bad = {
        "--trials": ["0", "-1", "1000000000000", "x"],
        "--stations": ["0", "5", "-10", "1000000000", "1e3"],
        "--anchor-trials": ["-1"],
        "--rot-noise": ["nan", "inf", "-0.1", "1", "1e308"],
        "--trans-noise": ["nan", "-inf", "2"],
        "--jobs": ["-1", "100000"],
        "--policy": ["bogus"],
        "--seed": ["-1"],
        "--motion": ["teleport"],
        "--rms": ["loud"],
    }
    for opt, values in bad.items():
        for v in values:
            case(f"simulate/{opt}={v}", sim(opt, v), names=[opt])
    for vid, out in _out_family():
        case(f"simulate/--json/{vid}", lambda ctx, out=out: sim("--json", out(ctx))(ctx), names=["--json"])
    for vid, out in _out_family():
        if vid in ("proc", "under-a-file", "blank"):
            continue
        case(f"simulate/--plot/{vid}", lambda ctx, out=out: sim("--plot", out(ctx))(ctx), names=["--plot"])
    case("simulate/--plot/unknown-extension", lambda ctx: sim("--plot", ctx.out("fig.xyz"))(ctx), names=["--plot"])
    case("simulate/ok-json", lambda ctx: sim("--json", ctx.out("sim.json"))(ctx), "ok", writes=("out/sim.json",))


def _free_host():
    pid = os.getpid()
    return f"127.{50 + pid % 150}.{(pid // 150) % 250 + 1}.{int(time.time() * 1000) % 250 + 1}"


def _gen_robot_sim():
    def rs(*extra, traj=None):
        def f(ctx):
            src = ["--trajectory", traj(ctx)] if traj else ["--generate", "1"]
            return ["robot-sim", *src, "--host", _free_host(), "--port", "30004", "--quiet", "--duration", "0.05", *extra]
        return f

    def gen(value, *extra):
        return lambda ctx: ["robot-sim", "--generate", value, "--host", _free_host(), "--quiet", "--duration",
                            "0.05", *extra]

    for v in ("1e12", "nan", "inf", "-1", "0", "1e-9", "1e308"):
        case(f"robot-sim/--generate={v}", gen(v), names=["--generate"], timeout=10)
    for v in ("1e7", "nan", "inf", "0", "-1", "1e-9", "1e308"):
        case(f"robot-sim/--rate={v}", gen("1", "--rate", v), names=["--rate"], timeout=10)
    for v in ("nan", "inf", "-1", "1e308"):
        case(f"robot-sim/--duration={v}",
             lambda ctx, v=v: ["robot-sim", "--generate", "1", "--host", _free_host(), "--quiet", "--duration", v],
             names=["--duration"], timeout=10)
    for v in ("-1", "65536", "99999"):
        case(f"robot-sim/--port={v}", rs("--port", v), names=["--port"], timeout=10)
    for v in ("not a host", "999.1.1.1", "", "8.8.8.8"):
        case(f"robot-sim/--host={v or 'empty'}", rs("--host", v), names=["--host"] if v != "8.8.8.8" else ["8.8.8.8"],
             timeout=10)
    for v in ("5:1", "a:b", "nan:1", "1:inf", "1"):
        case(f"robot-sim/--protective-stop={v}", rs("--protective-stop", v), names=["--protective-stop"], timeout=10)
    for opt in ("--drop-after", "--stall-after"):
        case(f"robot-sim/{opt}=-1", rs(opt, "-1"), names=[opt], timeout=10)
    header, row = "t,x,y,z,rx,ry,rz", "1.0,0.2,-0.1,1.0,-1.6,-2.5,-0.5"
    for vid, content in csv_family(header, row):
        if vid not in SOME + ("header-only", "latin1"):
            continue
        case(f"robot-sim/--trajectory/{vid}", rs(traj=lambda ctx, c=content: ctx.put("traj.csv", c)),
             names=["traj.csv"], timeout=10)
    case("robot-sim/--trajectory/all-rows-nan", rs(traj=lambda ctx: ctx.put(
        "traj.csv", header + "\n" + "".join(f"{k},nan,0,0,0,0,0\n" for k in range(5)))), names=["traj.csv"])
    case("robot-sim/--trajectory/rotation-1e300", rs(traj=lambda ctx: ctx.put(
        "traj.csv", header + "\n" + "".join(f"{k},0,0,0,1e300,0,0\n" for k in range(5)))), names=["traj.csv"])
    case("robot-sim/ok-generate", rs(), "ok", timeout=10)
    case("robot-sim/ok-trajectory", rs(traj=lambda ctx: str(ctx.base["robot"])), "ok", timeout=10)


def _gen_record_calibrate():
    def live(cmd, *extra, left=None, right=None, robot=None, rig=None, marker=None, session=None, out=None):
        def f(ctx):
            s = ctx.base["session"]
            argv = [cmd]
            if cmd == "record":
                argv.append(session(ctx) if session else str(ctx.outdir / "rec"))
            else:
                argv += ["--out", out(ctx) if out else ctx.out()]
                if session:
                    argv += ["--session", session(ctx)]
            argv += ["--robot", robot(ctx) if robot else f"sim://{ctx.base['hold']}?speed=8",
                     "--left", left(ctx) if left else str(s / "frames" / "%06d_left.png"),
                     "--right", right(ctx) if right else str(s / "frames" / "%06d_right.png"),
                     "--rig", rig(ctx) if rig else str(s / "rig.yaml"),
                     "--marker", marker(ctx) if marker else str(s / "marker.yaml"),
                     "--mode", "stopgo", "--still-time", "0.02", "--timeout", "1", *extra]
            return argv
        return f

    for cmd in ("record", "calibrate"):
        for vid in (("binary", "utf16", "fifo", "devzero", "directory", "empty", "yaml-deep-nesting")
                    if cmd == "record" else ("fifo", "devzero")):
            content = dict(file_family("%YAML:1.0\n---\nimage_width: 160\n", "yaml"))[vid]
            case(f"{cmd}/--rig/{vid}", live(cmd, rig=lambda ctx, c=content: ctx.put("rig.yaml", c)),
                 names=["rig.yaml"], mem=vid == "devzero")
        for vid in ("binary", "latin1", "fifo", "yaml-anchor-bomb", "missing") if cmd == "record" else ("binary",):
            content = dict(file_family("points: [[0,0,0],[0.05,0,0],[0,0.08,0],[0.07,0.11,0]]\n", "yaml"))[vid]
            case(f"{cmd}/--marker/{vid}", live(cmd, marker=lambda ctx, c=content: ctx.put("marker.yaml", c)),
                 names=["marker.yaml"])
        for vid, url in [("ftp", "ftp://x"), ("empty", ""), ("no-scheme", "robot.csv"), ("ur-no-host", "ur://"),
                         ("ur-bad-port", "ur://127.0.0.1:99999"), ("sim-no-path", "sim://"),
                         ("sim-speed-nan", "sim://{s}/robot.csv?speed=nan"),
                         ("sim-speed-0", "sim://{s}/robot.csv?speed=0"),
                         ("sim-speed-neg", "sim://{s}/robot.csv?speed=-1"),
                         ("sim-loop-2", "sim://{s}/robot.csv?loop=2"),
                         ("sim-unknown-option", "sim://{s}/robot.csv?color=red"),
                         ("sim-directory", "sim://{s}"), ("serial-missing-port", "serial:///dev/nope-hostile")]:
            if cmd == "calibrate" and vid not in ("ftp", "sim-speed-nan", "sim-directory"):
                continue
            case(f"{cmd}/--robot/{vid}",
                 live(cmd, robot=lambda ctx, u=url: u.format(s=ctx.base["session"])),
                 names=[url.split("?")[0][:5]] if url else ["robot"])
        for vid, content in [("fifo", FIFO), ("devzero", DEVZERO), ("binary", BINARY), ("empty", b""),
                             ("header-only", "t,x,y,z,rx,ry,rz\n")]:
            if cmd == "calibrate" and vid != "fifo":
                continue
            case(f"{cmd}/--robot/sim-{vid}", live(cmd, robot=lambda ctx, c=content: "sim://" + ctx.put("r.csv", c)),
                 names=["r.csv"], mem=vid == "devzero", timeout=15)
        for vid, src in [("missing-pattern", "{t}/nope/%06d.png"), ("directory", "{t}"), ("empty", ""),
                         ("device-99", "99"), ("text-file", "{f}")]:
            if cmd == "calibrate" and vid != "text-file":
                continue
            case(f"{cmd}/--left/{vid}",
                 live(cmd, left=lambda ctx, s=src: s.format(t=ctx.inputs, f=ctx.put("x.txt", "x\n"))),
                 names=["left camera"])
        bad_opts = {
            "--timeout": ["inf", "nan", "0", "-1", "1e308"],
            "--rate": ["1e7", "nan", "0", "-1", "inf"],
            "--still-time": ["nan", "-1", "inf"],
            "--still-tol-mm": ["nan", "-1", "inf"],
            "--still-tol-deg": ["nan", "-1"],
            "--camera-latency": ["nan", "-1", "inf", "1e308"],
            "--max-frames": ["0", "-1"],
            "--discard": ["-1", "1000000000"],
            "--mode": ["sometimes"],
            "--camera-set": ["exposure", "shutter=1", "gain=nan", "fourcc=MJPEG", "exposure=-6"],  # the last: a sequence
        }
        for opt, values in bad_opts.items():
            for v in values if cmd == "record" else values[:1]:
                case(f"{cmd}/{opt}={v}", live(cmd, opt, v), names=[opt], timeout=15)
    # record's session directory
    for vid, sess in [("is-a-file", lambda ctx: ctx.put("f.txt", "x\n")), ("fifo", lambda ctx: ctx.put("ff", FIFO)),
                      ("not-empty", lambda ctx: (place(ctx.inputs / "full" / "k.txt", "x"), str(ctx.inputs / "full"))[1]),
                      ("empty-name", lambda ctx: ""), ("dev-null", lambda ctx: "/dev/null"),
                      ("missing-parent", lambda ctx: str(ctx.tmp / "no" / "such" / "rec"))]:
        case(f"record/session/{vid}", live("record", session=sess), names=["session"] if vid == "empty-name" else ())
    # calibrate: --out checked before anything is opened
    for vid, out in _out_family():
        case(f"calibrate/--out/{vid}", live("calibrate", out=out), names=["--out"])
    for opt in ("--target-rotation-deg", "--target-translation-mm"):
        for v in ("nan", "-1", "0", "inf"):
            case(f"calibrate/{opt}={v}", live("calibrate", opt, v), names=[opt])
    case("calibrate/--min-calibrations=-1", live("calibrate", "--min-calibrations", "-1"), names=["--min-calibrations"])
    case("calibrate/--policy-bogus", live("calibrate", "--policy", "best"), names=["--policy"])
    case("calibrate/--rms-truth", live("calibrate", "--rms", "truth"), names=["--rms"])
    case("calibrate/--session-is-a-file", live("calibrate", session=lambda ctx: ctx.put("FILE", "x\n")),
         names=["FILE"])
    case("calibrate/--session-not-empty", live("calibrate", session=lambda ctx: (
        place(ctx.inputs / "full" / "k.txt", "x"), str(ctx.inputs / "full"))[1]), names=["full"])
    # the live runs that work: a corrupt image in the sequence is named and the recording goes on
    every_station = lambda ctx: f"sim://{ctx.base['hold_1s']}?speed=1"  # noqa: E731
    case("record/ok-stopgo", live("record", "--max-frames", "3", robot=every_station), "ok", writes=("out/rec/",),
         timeout=30, check=_recorded(3))

    def corrupt_sequence(side):
        def f(ctx):
            d = ctx.inputs / "seq"
            shutil.copytree(ctx.base["session"] / "frames", d)
            (d / "000001_left.png").write_bytes((d / "000001_left.png").read_bytes()[:100])
            return str(d / f"%06d_{side}.png")
        return f

    case("record/ok-corrupt-image-goes-on",
         live("record", left=corrupt_sequence("left"), right=lambda ctx: str(ctx.inputs / "seq" / "%06d_right.png"),
              robot=every_station),
         "ok", writes=("out/rec/",), timeout=30, check=_recorded(3, damaged_named=True))


def _recorded(n, damaged_named=False):
    """The recording holds ``n`` frames and replays; a damaged camera frame is named, not the end."""
    def check(ctx, rc, lines, out_text=""):
        from irhandeye.vision.session import load_session

        s = load_session(ctx.outdir / "rec")
        if len(s.frames) != n:
            return f"{len(s.frames)} frames recorded, {n} expected"
        if damaged_named and not any("frame" in line and any(w in line for w in (
                "skipped", "unreadable", "corrupt", "damaged", "cannot")) for line in lines):
            return "no line names the damaged camera frame"
        return None
    return check


def _gen_argparse():
    for cmd in ("track", "solve", "replay", "record", "calibrate", "simulate", "render", "robot-sim", "report"):
        case(f"{cmd}/no-arguments", lambda ctx, c=cmd: [c] if c not in ("simulate",) else [c, "--trials", "x"],
             names=[] if cmd != "simulate" else ["--trials"])


_gen_session_files()
_gen_robot_csv()
_gen_truth()
_gen_track_replay_options()
_gen_solve()
_gen_report()
_gen_render()
_gen_simulate()
_gen_robot_sim()
_gen_record_calibrate()
_gen_argparse()

_ids = [c.id for c in CASES]
assert len(_ids) == len(set(_ids)), sorted({i for i in _ids if _ids.count(i) > 1})

# --------------------------------------------------------------------------- running a case
FORBIDDEN = ("Traceback", "RuntimeWarning", "libpng", "internal error", "Warning:", "Warning (", "[ WARN",
             "[ERROR", "Exception", "MemoryError")


def _tree(root: Path) -> dict:
    """Every path below ``root`` with its kind, size and modification time (symlinks not followed)."""
    out = {}
    top = os.fspath(root)
    if not os.path.lexists(top):
        return out

    def walk(path: str, rel: str) -> None:  # os.scandir and strings: run six times a case, over ~400 files
        with os.scandir(path) as entries:
            for e in entries:
                st = e.stat(follow_symlinks=False)
                key = rel + e.name
                if stat.S_ISDIR(st.st_mode):  # a directory changes with its entries: they are compared
                    out[key] = (st.st_mode, 0, 0)
                    walk(e.path, key + os.sep)
                else:
                    out[key] = (st.st_mode, st.st_size, st.st_mtime_ns)

    walk(top, "")
    return out


def _allowed(rel: str, writes) -> bool:
    return any(rel == w or (w.endswith("/") and (rel + "/").startswith(w)) for w in writes)


def _vmsize() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def _alarm(signum, frame):
    raise Hang()


def _run_inprocess(argv, c: Case, capfd):
    old = signal.signal(signal.SIGALRM, _alarm)
    limits = resource.getrlimit(resource.RLIMIT_AS)
    if c.mem:
        resource.setrlimit(resource.RLIMIT_AS, (_vmsize() + (2 << 30), limits[1]))
    signal.setitimer(signal.ITIMER_REAL, c.timeout)
    t0 = time.monotonic()
    hung = False
    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:  # numpy's RuntimeWarning, matplotlib's notes
            warnings.simplefilter("always")
            try:
                rc = main(argv)
            except SystemExit as exc:  # argparse
                rc = exc.code if isinstance(exc.code, int) else 1
    except Hang:
        hung = True
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        if c.mem:
            resource.setrlimit(resource.RLIMIT_AS, limits)
    cap = capfd.readouterr()
    if hung:
        pytest.fail(f"{c.id}: no answer within {c.timeout} s (hang)\n{cap.err[-2000:]}", pytrace=False)
    # a warning would reach the user's stderr beside the tool's lines: count it as such a line
    # (ResourceWarning and DeprecationWarning are hidden by Python's default filters: a user never sees them)
    caught = [w for w in caught if not issubclass(w.category, (ResourceWarning, DeprecationWarning,
                                                                PendingDeprecationWarning))]
    shown = "".join(f"{w.category.__name__}: {w.message} ({Path(w.filename).name}:{w.lineno})\n" for w in caught)
    return rc, cap.out, shown + cap.err, time.monotonic() - t0


def _run_subprocess(argv, c: Case, cwd: Path):
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    t0 = time.monotonic()
    try:
        p = subprocess.run(HANDEYE + argv, capture_output=True, text=True, timeout=c.timeout, cwd=cwd,
                           preexec_fn=limit, env=env, errors="replace")
    except subprocess.TimeoutExpired:
        pytest.fail(f"{c.id}: no answer within {c.timeout} s (hang)")
    return p.returncode, p.stdout, p.stderr, time.monotonic() - t0


def _progress_line(line: str, cmd: str) -> bool:
    return (line.startswith("warning:") or line.startswith(f"{cmd}:") or line.startswith("track:")
            or line.startswith(f"handeye {cmd}: ") and ": error:" not in line
            or "skipped" in line or line.startswith("frame t="))


@pytest.mark.parametrize("c", [pytest.param(c, id=c.id) for c in CASES])
def test_hostile_input(c: Case, base, tmp_path, capfd, monkeypatch):
    ctx = Ctx(tmp_path, base)
    monkeypatch.chdir(ctx.cwd)
    argv = c.argv(ctx)
    before = _tree(tmp_path)
    before_base = _tree(base["root"])
    before_fixtures = _tree(FIXTURES)
    capfd.readouterr()
    if c.subprocess:
        rc, out, err, dt = _run_subprocess(argv, c, ctx.cwd)
    else:
        rc, out, err, dt = _run_inprocess(argv, c, capfd)
    lines = [line for line in err.splitlines() if line.strip()]
    shown = f"{c.id}: argv={[a[:80] for a in argv]!r}\nexit {rc}\nstderr:\n" + "\n".join(
        line[:300] for line in lines[-12:])

    # never a bug's exit, a traceback, numpy's or libpng's own lines
    assert rc in (0, 2), shown
    bad = [line for line in lines if any(f in line for f in FORBIDDEN)]
    assert not bad, shown
    if c.expect == "error":
        assert rc == 2, f"expected exit 2 (bad input)\n{shown}"
    elif c.expect == "ok":
        assert rc == 0, f"expected exit 0 (the run goes on)\n{shown}"

    after = _tree(tmp_path)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    if rc == 2:
        errors = [line for line in lines if line.startswith(f"handeye {c.cmd}: error:")]
        assert len(errors) == 1 and lines[-1] == errors[0], f"expected one error line, last\n{shown}"
        others = [line for line in lines[:-1] if not _progress_line(line, c.cmd)]
        assert not others, f"lines other than warnings/progress before the error\n{shown}"
        for name in c.names:
            assert name in errors[0], f"the error line does not name {name!r}\n{shown}"
        assert len(errors[0]) < 600, shown
        assert not changed, f"a failed run wrote files: {changed}\n{shown}"
    else:
        warn = "\n".join(lines)
        for name in c.names if c.expect == "ok" else ():
            assert name in warn, f"no warning names {name!r}\n{shown}"
        outside = [k for k in changed if not _allowed(k, c.writes)]
        assert not outside, f"written outside the paths given: {outside}\n{shown}"
        leftovers = [k for k in after if k not in before and ".tmp" in Path(k).name]
        assert not leftovers, f"temporary files left: {leftovers}"
    if c.check is not None:
        try:
            why = c.check(ctx, rc, lines, out)
        except TypeError:
            why = c.check(ctx, rc, lines)
        assert not why, f"{why}\n{shown}"
    assert _tree(base["root"]) == before_base, f"the clean inputs were modified\n{shown}"
    assert _tree(FIXTURES) == before_fixtures, f"fixtures/ was modified\n{shown}"
    assert not (ctx.cwd / "PWNED").exists()


def test_suite_is_several_hundred_cases():
    assert len(CASES) >= 300
    assert {c.cmd for c in CASES} >= {"track", "solve", "replay", "record", "calibrate", "simulate", "render",
                                      "robot-sim", "report"}


def test_record_interrupted_by_sigint_keeps_every_frame(base, tmp_path):
    """Ctrl-C (SIGINT) mid-recording: exit 0, every frame written so far is whole and replays."""
    s = base["session"]
    out = tmp_path / "rec"
    argv = HANDEYE + ["record", str(out), "--robot", f"sim://{base['hold']}?speed=2",
                      "--left", str(s / "frames" / "%06d_left.png"), "--right", str(s / "frames" / "%06d_right.png"),
                      "--rig", str(s / "rig.yaml"), "--marker", str(s / "marker.yaml"), "--still-time", "0.05",
                      "--timeout", "2"]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        deadline = time.monotonic() + 60
        frames = out / "frames.csv"
        while time.monotonic() < deadline and p.poll() is None:
            if frames.is_file() and len(frames.read_text().splitlines()) >= 3:  # header + 2 frames
                break
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()[1]
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert "Traceback" not in err
    from irhandeye.vision.session import load_session

    session = load_session(out)
    assert 2 <= len(session.frames) <= 4
    for f in session.frames:
        assert f.left.is_file() and f.right.is_file()
    assert not [q for q in out.rglob("*") if ".tmp" in q.name]
    assert main(["track", str(out), "--out", str(tmp_path / "poses.csv"), "--quiet"]) == 0
    assert len((tmp_path / "poses.csv").read_text().splitlines()) == 1 + len(session.frames)


def test_replay_of_several_sessions_names_the_damaged_one_and_goes_on(base, tmp_path, capfd):
    """replay A B --out-dir: B's damaged rig.yaml is one line naming it; A's result is written; exit 2."""
    a = tmp_path / "a"
    b = tmp_path / "b"
    shutil.copytree(base["session"], a)
    shutil.copytree(base["session"], b)
    (b / "rig.yaml").write_bytes(BINARY)
    out = tmp_path / "out"
    out.mkdir()
    capfd.readouterr()
    assert main(["replay", str(a), str(b), "--out-dir", str(out), "--jobs", "1", "--quiet"]) == 2
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "rig.yaml" in err[0] and str(b) in err[0], err
    assert not any(f in line for line in err for f in FORBIDDEN)
    assert json.loads((out / "a.json").read_text())["format"] == "handeye-result/1"
    assert sorted(p.name for p in out.iterdir()) == ["a.json", "summary.csv"]
