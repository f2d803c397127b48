"""Damaged frames are skipped and counted; damaged sessions stop with one line, for track, solve and replay."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from irhandeye.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[2]
STOPGO = ROOT / "fixtures" / "stopgo-raw"
APPROACH = ROOT / "fixtures" / "approach-35"
HAVE_SOLVE = any(name == "solve" for name, _ in COMMANDS) and \
    (ROOT / "irhandeye" / "cmd_solve.py").is_file()

pytestmark = pytest.mark.skipif(not (STOPGO / "session.yaml").is_file() or not (APPROACH / "session.yaml").is_file(),
                                reason="fixtures not present")


def _errors(X, session):
    X_true = np.array(yaml.safe_load((session / "truth.yaml").read_text())["cam2gripper"])
    dR = Rotation.from_matrix(X[:3, :3]) * Rotation.from_matrix(X_true[:3, :3]).inv()
    return np.degrees(dR.magnitude()), 1000.0 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])


def _copy(src: Path, dst: Path, *, link_frames: bool = False) -> Path:
    if link_frames:
        dst.mkdir()
        for p in src.iterdir():
            if p.name == "frames":
                (dst / "frames").symlink_to(p, target_is_directory=True)
            elif p.is_file():
                shutil.copy(p, dst / p.name)
    else:
        shutil.copytree(src, dst)
    return dst


def _rows(path: Path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _write_rows(path: Path, rows):
    path.write_text("".join(",".join(r) + "\n" for r in rows))


# ---------------------------------------------------------------------------
# damaged frames: skipped, counted, one warning each; X still right
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean_ok_frames(tmp_path_factory):
    """Indices of the stop-and-go fixture's frames whose marker is found (from a clean track)."""
    out = tmp_path_factory.mktemp("clean") / "poses.csv"
    assert main(["track", str(STOPGO), "--out", str(out)]) == 0
    rows = _rows(out)[1:]
    return [k for k, r in enumerate(rows) if r[1] == "1"]


def test_damaged_frames_are_skipped_and_counted(tmp_path, capfd, clean_ok_frames):
    s = _copy(STOPGO, tmp_path / "s")
    frames = _rows(s / "frames.csv")
    robot = _rows(s / "robot.csv")
    pick = clean_ok_frames[2::4][:9]  # nine distinct frames whose marker is found when intact
    assert len(pick) == 9
    f = [frames[1 + k] for k in pick]
    (s / f[0][1]).write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")          # unreadable
    (s / f[1][2]).unlink()                                                          # missing
    img = cv2.imread(str(s / f[2][1]), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(s / f[2][1]), img[:-10, :-10])                                  # wrong size
    img = cv2.imread(str(s / f[3][2]), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(s / f[3][2]), img.astype(np.uint16) * 256)                      # wrong bit depth
    frames[1 + pick[4]] = frames[1 + pick[4]][:2]                                   # frames.csv: 2 columns
    frames[1 + pick[5]] = ["not-a-time"] + frames[1 + pick[5]][1:]                  # frames.csv: bad t
    # robot.csv: in this stop-and-go session row k is frame k's pose
    robot[1 + pick[6]] = robot[1 + pick[6]][:4] + ["nan"] + robot[1 + pick[6]][5:]  # non-finite
    robot[1 + pick[7]] = robot[1 + pick[7]][:2] + ["x"] + robot[1 + pick[7]][3:]    # not a number
    robot[1 + pick[8]] = robot[1 + pick[8]][:6]                                     # 6 columns
    _write_rows(s / "frames.csv", frames)
    _write_rows(s / "robot.csv", robot)

    out = tmp_path / "result.json"
    capfd.readouterr()
    assert main(["replay", str(s), "--out", str(out), "--quiet"]) == 0
    err = capfd.readouterr().err.strip().splitlines()  # file-descriptor level: OpenCV's logs too
    assert len(err) == 9, err  # one warning line per damaged item, nothing else
    assert all(line.startswith("warning:") for line in err)
    res = json.loads(out.read_text())
    by = res["frames_unused_by_reason"]
    assert by["damaged image (unreadable, missing, wrong size or depth)"] == 4
    assert by["damaged frames.csv row"] == 2
    assert by["no robot row at the frame time (stop-and-go)"] == 3
    assert res["robot_rows_skipped"] == 3
    n_clean_bad = 50 - len(clean_ok_frames)
    assert res["frames_skipped"] == 9
    assert res["frames_without_marker"] == n_clean_bad and res["frames_outside_robot_span"] == 0
    assert res["frames_used"] == 50 - 9 - n_clean_bad
    rot, trans = _errors(np.array(res["cam2gripper"]), STOPGO)
    assert rot < 0.1 and trans < 1.5

    # track on the same session: exit 0, the 6 frames with damaged images/rows have no row
    poses = tmp_path / "poses.csv"
    assert main(["track", str(s), "--out", str(poses)]) == 0
    err = [line for line in capfd.readouterr().err.strip().splitlines() if not line.startswith("track:")]
    assert len(err) == 6, err  # progress lines aside
    assert len(_rows(poses)) - 1 == 50 - 6


@pytest.mark.skipif(not HAVE_SOLVE, reason="handeye solve not available")
def test_solve_skips_damaged_pose_and_robot_rows(tmp_path, capsys, clean_ok_frames):
    poses = tmp_path / "poses.csv"
    assert main(["track", str(STOPGO), "--out", str(poses)]) == 0
    rows = _rows(poses)
    ok = [k for k in range(1, len(rows)) if rows[k][1] == "1"]
    rows[ok[3]][3] = "inf"                      # non-finite pose
    rows[ok[8]] = rows[ok[8]][:5]               # wrong width
    _write_rows(poses, rows)
    robot = tmp_path / "robot.csv"
    rr = _rows(STOPGO / "robot.csv")
    rr[ok[12]][2] = "nan"
    _write_rows(robot, rr)
    capsys.readouterr()
    out = tmp_path / "r.json"
    assert main(["solve", str(poses), str(robot), "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3, err
    res = json.loads(out.read_text())
    rot, trans = _errors(np.array(res["cam2gripper"]), STOPGO)
    assert rot < 0.1 and trans < 1.5


# ---------------------------------------------------------------------------
# damaged sessions: exit 2, exactly one line on stderr naming the file
# ---------------------------------------------------------------------------
def _drop_k1(text: str) -> str:
    out, skip = [], False
    for line in text.splitlines():
        if line.startswith("K1:"):
            skip = True
            continue
        if skip and line.startswith((" ", "\t")):
            continue
        skip = False
        out.append(line)
    return "\n".join(out) + "\n"


SESSION_CASES = {
    # name: (file, mutation or None to delete, words the line must contain, applies to track)
    "session.yaml missing": ("session.yaml", None, ["session.yaml"], True),
    "session.yaml wrong format": ("session.yaml", lambda t: t.replace("handeye-session/1", "other/9"),
                                  ["session.yaml", "format"], True),
    "session.yaml not yaml": ("session.yaml", lambda t: "format: [unclosed\n", ["session.yaml"], True),
    "rig.yaml missing": ("rig.yaml", None, ["rig.yaml"], True),
    "rig.yaml without K1": ("rig.yaml", _drop_k1, ["rig.yaml", "K1"], True),
    "rig.yaml garbage": ("rig.yaml", lambda t: "\x00\x01 not a rig {{{\n", ["rig.yaml"], True),
    "marker.yaml missing": ("marker.yaml", None, ["marker.yaml"], True),
    "marker.yaml 3 points": ("marker.yaml", lambda t: "\n".join(t.splitlines()[:-1]) + "\n",
                             ["marker.yaml", "4"], True),
    "marker.yaml not yaml": ("marker.yaml", lambda t: "points: [[0, 0\n", ["marker.yaml"], True),
    "frames.csv missing": ("frames.csv", None, ["frames.csv"], True),
    "frames.csv wrong header": ("frames.csv", lambda t: "time,a,b\n" + t.split("\n", 1)[1],
                                ["frames.csv", "header"], True),
    "robot.csv missing": ("robot.csv", None, ["robot.csv"], True),
    "robot.csv wrong header": ("robot.csv", lambda t: "t,x,y,z,a,b,c\n" + t.split("\n", 1)[1],
                               ["robot.csv", "header"], False),
    "robot.csv one row": ("robot.csv", lambda t: "\n".join(t.splitlines()[:2]) + "\n", ["robot.csv"], False),
}


def _one_line(capsys, rc, words):
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, cap.err
    assert len(lines) == 1, lines
    assert "Traceback" not in cap.err and not cap.out.strip()
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize("case", sorted(SESSION_CASES))
def test_damaged_session_is_one_line_exit_2(tmp_path, capsys, case):
    name, mutate, words, for_track = SESSION_CASES[case]
    s = _copy(APPROACH, tmp_path / "s", link_frames=True)
    if mutate is None:
        (s / name).unlink()
    else:
        (s / name).write_text(mutate((s / name).read_text()))
    commands = [["replay", str(s), "--out", str(tmp_path / "r.json")]]
    if for_track:
        commands.append(["track", str(s), "--out", str(tmp_path / "p.csv")])
    for argv in commands:
        _one_line(capsys, main(argv), words)
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "p.csv").exists()


def test_missing_session_dir(tmp_path, capsys):
    for argv in (["replay", str(tmp_path / "nope"), "--out", str(tmp_path / "r.json")],
                 ["track", str(tmp_path / "nope"), "--out", str(tmp_path / "p.csv")]):
        _one_line(capsys, main(argv), ["nope"])


SOLVE_CASES = {
    "poses missing": ("poses", None, ["poses.csv"]),
    "poses wrong header": ("poses", lambda t: "a,b,c\n" + t.split("\n", 1)[1], ["poses.csv"]),
    "robot missing": ("robot", None, ["robot.csv"]),
    "robot wrong header": ("robot", lambda t: "t,x,y\n" + t.split("\n", 1)[1], ["robot.csv", "header"]),
}


@pytest.mark.skipif(not HAVE_SOLVE, reason="handeye solve not available")
@pytest.mark.parametrize("case", sorted(SOLVE_CASES))
def test_damaged_solve_inputs_are_one_line_exit_2(tmp_path, capsys, case):
    which, mutate, words = SOLVE_CASES[case]
    poses, robot = tmp_path / "poses.csv", tmp_path / "robot.csv"
    assert main(["track", str(APPROACH), "--out", str(poses)]) == 0
    shutil.copy(APPROACH / "robot.csv", robot)
    capsys.readouterr()
    target = poses if which == "poses" else robot
    if mutate is None:
        target.unlink()
    else:
        target.write_text(mutate(target.read_text()))
    _one_line(capsys, main(["solve", str(poses), str(robot), "--out", str(tmp_path / "r.json")]), words)
    assert not (tmp_path / "r.json").exists()


def test_unreadable_png_is_one_warning_line_at_process_level(tmp_path):
    """In a fresh process (OpenCV's own log not yet silenced): one line per damaged image, nothing else."""
    import subprocess
    import sys

    s = _copy(APPROACH, tmp_path / "s")
    (s / "frames" / "000003_left.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    p = subprocess.run([sys.executable, "-m", "irhandeye", "replay", str(s), "--out", str(tmp_path / "r.json"),
                        "--quiet"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "000003_left.png" in lines[0], lines


@pytest.mark.parametrize("command", ["replay", "track", "solve"])
def test_damaged_session_is_one_line_at_process_level(tmp_path, command):
    """A fresh process each (so OpenCV's own logging is as a user gets it): one line, exit 2."""
    import subprocess
    import sys

    s = _copy(APPROACH, tmp_path / "s", link_frames=True)
    if command == "solve":
        (tmp_path / "poses.csv").write_text("t,ok,x,y,z,rx,ry,rz\n1.0,1,0,0,0,0,0,0\n")
        (s / "robot.csv").write_bytes(b"\x00\x01\x02 garbage\n")
        argv = ["solve", str(tmp_path / "poses.csv"), str(s / "robot.csv")]
        word = "robot.csv"
    else:
        (s / "rig.yaml").write_bytes(b"\x00\x01 not a rig {{{\n")
        argv = [command, str(s)]
        word = "rig.yaml"
    p = subprocess.run([sys.executable, "-m", "irhandeye", *argv, "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and word in lines[0], p.stderr
    assert not (tmp_path / "out").exists()
