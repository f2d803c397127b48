"""SessionRecorder: the spec's layout, exact image round trip, and survival of SIGKILL."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.recorder import SessionRecorder

RIG = "%YAML:1.0\n---\nimage_width: 64\nimage_height: 48\n"
MARKER = "name: test\npoints:\n  - [0, 0, 0]\n  - [0.05, 0, 0]\n  - [0, 0.07, 0]\n  - [0.03, 0.04, 0.02]\n"


def _inputs(tmp_path):
    rig = tmp_path / "in_rig.yaml"
    marker = tmp_path / "in_marker.yaml"
    rig.write_text(RIG)
    marker.write_text(MARKER)
    return rig, marker


def _frame(i):
    """Deterministic frame i: images (one 8-bit, one 16-bit) and a gripper pose."""
    rng = np.random.default_rng(1000 + i)
    left = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    right = rng.integers(0, 65536, (48, 64), dtype=np.uint16)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix()
    pose[:3, 3] = rng.normal(size=3)
    return left, right, pose


def _check_session(path: Path, *, complete_frames: int | None = None):
    """Check every invariant a reader relies on; return the number of frame rows."""
    rows = list(csv.reader(open(path / "frames.csv", newline="")))
    assert rows[0] == ["t", "left", "right"]
    robot = list(csv.reader(open(path / "robot.csv", newline="")))
    assert robot[0] == ["t", "x", "y", "z", "rx", "ry", "rz"]
    robot_t = [float(r[0]) for r in robot[1:]]
    for r in robot[1:]:
        assert len(r) == 7 and all(np.isfinite(float(v)) for v in r)
    for k, row in enumerate(rows[1:]):
        t = float(row[0])
        assert t == pytest.approx(0.1 * k, abs=1e-12)
        assert t in robot_t  # the frame's robot row came before it
        left, right, pose = _frame(k)
        np.testing.assert_array_equal(cv2.imread(str(path / row[1]), cv2.IMREAD_UNCHANGED), left)
        got = cv2.imread(str(path / row[2]), cv2.IMREAD_UNCHANGED)
        assert got.dtype == np.uint16
        np.testing.assert_array_equal(got, right)
        r = robot[1 + robot_t.index(t)]
        rotvec = np.array([float(v) for v in r[4:7]])
        np.testing.assert_allclose(Rotation.from_rotvec(rotvec).as_matrix(), pose[:3, :3], atol=1e-12)
        np.testing.assert_allclose([float(v) for v in r[1:4]], pose[:3, 3], atol=1e-12)
    # no file was left half-written under its final name
    assert not [p for p in (path / "frames").iterdir() if p.suffix == ".png" and
                cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is None]
    if complete_frames is not None:
        assert len(rows) - 1 == complete_frames
    return len(rows) - 1


@pytest.mark.parametrize("background", [False, True])
def test_layout_and_round_trip(tmp_path, background):
    rig, marker = _inputs(tmp_path)
    out = tmp_path / "s"
    with SessionRecorder(out, rig_path=rig, marker_path=marker, description="a: b",
                         metadata={"mode": "stopgo", "still_time": 0.5}, background=background,
                         queue_bytes=1) as rec:
        for i in range(5):
            left, right, pose = _frame(i)
            assert rec.add_frame(0.1 * i, left, right, robot=[(0.1 * i, pose)]) == i
    import yaml

    meta = yaml.safe_load((out / "session.yaml").read_text())
    assert meta["format"] == "handeye-session/1"
    assert meta["frames_rectified"] is False and meta["setup"] == "eye-in-hand"
    assert meta["description"] == "a: b" and meta["mode"] == "stopgo" and meta["still_time"] == 0.5
    assert (out / "rig.yaml").read_text() == RIG
    assert (out / "marker.yaml").read_text() == MARKER
    assert _check_session(out, complete_frames=5) == 5


def test_refuses_bad_input(tmp_path):
    rig, marker = _inputs(tmp_path)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(ValueError, match="not empty"):
        SessionRecorder(tmp_path / "full", rig_path=rig, marker_path=marker)
    with pytest.raises(OSError):
        SessionRecorder(tmp_path / "s2", rig_path=tmp_path / "nope.yaml", marker_path=marker)
    rec = SessionRecorder(tmp_path / "s", rig_path=rig, marker_path=marker)
    left, right, pose = _frame(0)
    with pytest.raises(ValueError, match="single-channel"):
        rec.add_frame(0.0, np.zeros((4, 4, 3), np.uint8), right)
    with pytest.raises(ValueError, match="single-channel"):
        rec.add_frame(0.0, left.astype(np.float32), right)
    rec.add_frame(1.0, left, right, robot=[(1.0, pose)])
    with pytest.raises(ValueError, match="must increase"):
        rec.add_frame(1.0, left, right)
    with pytest.raises(ValueError, match="non-decreasing"):
        rec.add_robot(0.5, pose)
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.add_frame(2.0, left, right)
    rows = (tmp_path / "s" / "frames.csv").read_text().splitlines()
    assert rows == ["t,left,right", "1.0,frames/000000_left.png,frames/000000_right.png"]


CHILD = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from test_recorder import _frame
    from irhandeye.recorder import SessionRecorder
    rec = SessionRecorder({out!r}, rig_path={rig!r}, marker_path={marker!r}, durable={durable},
                          background={background}, queue_bytes=1)
    i = 0
    while True:
        left, right, pose = _frame(i)
        rec.add_frame(0.1 * i, left, right, robot=[(0.1 * i, pose)])
        print(i, flush=True)
        i += 1
    """
)


@pytest.mark.parametrize("durable, background", [(True, False), (False, False), (True, True)])
def test_sigkill_at_random_instants_leaves_a_valid_session(tmp_path, durable, background):
    rig, marker = _inputs(tmp_path)
    rng = np.random.default_rng(7)
    kills = 0
    for trial in range(3):
        out = tmp_path / f"killed{trial}"
        code = CHILD.format(tests=str(Path(__file__).parent), out=str(out), rig=str(rig),
                            marker=str(marker), durable=durable, background=background)
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        n_done = 0
        target = 3 + trial
        while n_done < target:
            line = proc.stdout.readline()
            assert line, "child ended early"
            n_done = int(line) + 1
        time.sleep(float(rng.uniform(0.0, 0.02)))  # land somewhere inside a frame
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert proc.returncode == -signal.SIGKILL
        kills += 1
        n = _check_session(out)
        # everything reported done survived; at most the frame in flight was lost (in the
        # background: also the frames queued, two at most with queue_bytes=1)
        assert n >= n_done - (3 if background else 0)
    assert kills == 3


@pytest.mark.parametrize("existed", [False, True])
def test_discard_removes_what_the_recorder_wrote_and_only_before_any_frame(tmp_path, existed):
    rig, marker = _inputs(tmp_path)
    session = tmp_path / "s"
    if existed:
        session.mkdir()  # an empty directory given by the user: it stays
    rec = SessionRecorder(session, rig_path=rig, marker_path=marker)
    assert (session / "session.yaml").exists()
    rec.discard()
    assert session.exists() == existed and (not existed or not any(session.iterdir()))

    rec = SessionRecorder(tmp_path / "t", rig_path=rig, marker_path=marker)
    left, right, _ = _frame(0)
    rec.add_frame(1.0, left, right)
    with pytest.raises(Exception, match="holds recorded data"):
        rec.discard()
    rec.close()
    assert len((tmp_path / "t" / "frames.csv").read_text().splitlines()) == 2  # the frame is kept


def test_background_writer_returns_before_the_disk_and_close_writes_every_frame(tmp_path, monkeypatch):
    """add_frame queues while the writer thread is held in a directory sync; close waits for it."""
    import threading

    import irhandeye.recorder as recorder

    rig, marker = _inputs(tmp_path)
    out = tmp_path / "s"
    rec = SessionRecorder(out, rig_path=rig, marker_path=marker, background=True)
    gate = threading.Event()
    sync = recorder._fsync_dir
    monkeypatch.setattr(recorder, "_fsync_dir", lambda path: (gate.wait(30), sync(path)))
    for i in range(3):
        left, right, pose = _frame(i)
        assert rec.add_frame(0.1 * i, left, right, robot=[(0.1 * i, pose)]) == i
    assert rec.n_frames == 0  # nothing written yet: the writer waits on the disk, the caller did not
    assert (out / "frames.csv").read_text().splitlines() == ["t,left,right"]
    gate.set()
    rec.close()
    assert rec.n_frames == 3 and rec.n_robot_rows == 3
    assert _check_session(out, complete_frames=3) == 3


def test_background_write_error_is_raised_by_the_next_call_and_keeps_the_frames_before(tmp_path):
    import shutil

    rig, marker = _inputs(tmp_path)
    out = tmp_path / "s"
    rec = SessionRecorder(out, rig_path=rig, marker_path=marker, background=True)
    left, right, pose = _frame(0)
    rec.add_frame(0.0, left, right, robot=[(0.0, pose)])
    deadline = time.monotonic() + 30
    while rec.n_frames < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    shutil.rmtree(out / "frames")  # the disk goes away under the writer
    left, right, pose = _frame(1)
    rec.add_frame(0.1, left, right, robot=[(0.1, pose)])
    with pytest.raises(ValueError, match="session: .*frames does not exist"):
        t = 0.1
        while time.monotonic() < deadline:  # raised by the first call after the writer failed
            t += 0.1
            rec.add_frame(t, left, right)
            time.sleep(0.01)
    with pytest.raises(ValueError, match="frames does not exist"):  # and by close, which closes the files still
        rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.add_frame(99.0, left, right)
    rows = (out / "frames.csv").read_text().splitlines()
    assert rows == ["t,left,right", "0.0,frames/000000_left.png,frames/000000_right.png"]
