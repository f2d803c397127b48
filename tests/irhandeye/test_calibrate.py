"""handeye calibrate: live record + track + calibrate, stopping at the target or on Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from rtde_harness import write_hold_trajectory

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-b")

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "fixtures" / "approach-35"


def _argv(tmp_path, *extra):
    traj = tmp_path / "hold.csv"
    # stations held 0.4 s: calibrate tracks each frame before it looks for the next station, and on a
    # loaded machine (or while the kernels compile, on numpy) that takes a good part of a station
    write_hold_trajectory(FIXTURE / "robot.csv", traj, first_hold=0.6, hold=0.4)
    return [sys.executable, "-m", "irhandeye", "calibrate", "--out", str(tmp_path / "cal.json"),
            "--robot", f"sim://{traj}", "--left", str(FIXTURE / "frames" / "%06d_left.png"),
            "--right", str(FIXTURE / "frames" / "%06d_right.png"), "--rig", str(FIXTURE / "rig.yaml"),
            "--marker", str(FIXTURE / "marker.yaml"), "--still-time", "0.05", *extra]


def _errors(X):
    X_true = np.array(yaml.safe_load((FIXTURE / "truth.yaml").read_text())["cam2gripper"])
    dR = Rotation.from_matrix(X[:3, :3]) * Rotation.from_matrix(X_true[:3, :3]).inv()
    return float(np.degrees(dR.magnitude())), float(1000 * np.linalg.norm(X[:3, 3] - X_true[:3, 3]))


def test_stops_at_the_target_with_the_result_written(tmp_path):
    argv = _argv(tmp_path, "--target-rotation-deg", "0.06", "--target-translation-mm", "0.7",
                 "--session", str(tmp_path / "s"))
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "stopped: target uncertainty reached" in p.stderr
    res = json.loads((tmp_path / "cal.json").read_text())
    fused = res["fused"]
    assert fused["converged"] and fused["std_rotation_deg"] <= 0.06 and fused["std_translation_mm"] <= 0.7
    n = (res["frames_used"] + res["frames_skipped"] + res["frames_without_marker"]
         + res["frames_outside_robot_span"])
    assert 3 <= n < 35  # stopped before the cameras ran out
    # each station weighted by its pose's covariance, as replay does: the vision pipeline gives one to every pose
    assert fused["weighting"] == "covariance"
    # a "fused after" line for each fused update; the result is the batch of every station (the 6-dof
    # whitening), printed in the summary, within 3 std of the last running estimate, the std it printed
    fused_lines = [ln for ln in p.stdout.splitlines() if ln.startswith("fused after")]
    assert len(fused_lines) == len(res["fused_history"])
    t_mm = np.array(res["cam2gripper"])[:3, 3] * 1000
    assert f"translation [{t_mm[0]:.3f}, {t_mm[1]:.3f}, {t_mm[2]:.3f}] mm" in p.stdout
    last = np.array([float(v) for v in fused_lines[-1].split("t = [")[1].split("]")[0].split(",")])
    running_std_mm = float(fused_lines[-1].split(" deg ")[1].split(" mm")[0])
    assert np.linalg.norm(last - t_mm) < 3 * running_std_mm
    assert sum(ln.startswith("calibration ") for ln in p.stdout.splitlines()) == res["calibrations"]
    rot, trans = _errors(np.array(res["cam2gripper"]))
    print(f"calibrate stopped after {n} frames: {rot:.4f} deg, {trans:.3f} mm")
    assert rot < 0.1 and trans < 1.5
    # the session recorded alongside holds the same frames
    assert len((tmp_path / "s" / "frames.csv").read_text().strip().splitlines()) - 1 == n


def test_ctrl_c_stops_cleanly_and_keeps_the_result(tmp_path):
    argv = _argv(tmp_path, "--target-rotation-deg", "1e-6", "--target-translation-mm", "1e-6")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = 0
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("fused after"):
            seen = int(line.split()[2])
            if seen >= 8:
                break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert seen >= 8
    assert "Traceback" not in err and "stopped: stopped by signal" in err
    res = json.loads((tmp_path / "cal.json").read_text())
    assert 8 <= res["frames_used"] < 35
    assert not list(tmp_path.glob(".cal.json*"))  # no temporary file left behind
    rot, trans = _errors(np.array(res["cam2gripper"]))
    assert rot < 0.1 and trans < 1.5


@pytest.mark.parametrize("out, match", [
    ("missing/cal.json", "directory {tmp}/missing does not exist"),
    ("adir", "is a directory"),
    ("fifo", "not a regular file"),
    ("", "expected a file name"),
])
def test_out_is_checked_before_anything_is_opened(tmp_path, capsys, out, match):
    """A bad --out is refused in one line at once: no session recorded, no robot waited for (the
    robot here is an address where nothing answers, which would take --timeout to fail)."""
    import os

    from irhandeye.cli import main

    (tmp_path / "adir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    argv = _argv(tmp_path, "--session", str(tmp_path / "s"), "--timeout", "30")[3:]
    argv[argv.index("--out") + 1] = str(tmp_path / out) if out else ""
    argv[argv.index("--robot") + 1] = "ur://127.0.0.97"
    t0 = time.monotonic()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and match.format(tmp=tmp_path) in err[0], err
    assert time.monotonic() - t0 < 10 and not (tmp_path / "s").exists()


def test_a_robot_reading_the_stations_contradict_stops_the_run_and_names_the_fix(tmp_path):
    # The served robot gives gripper2base; told it is base2gripper, calibrate must not return an X.
    argv = _argv(tmp_path, "--robot-poses", "base2gripper", "--target-rotation-deg", "1e-6",
                 "--target-translation-mm", "1e-6")
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("handeye calibrate: error:") and "--robot-poses gripper2base" in last, last
    assert not (tmp_path / "cal.json").exists()


def test_exchanged_cameras_stop_the_run_naming_the_fix(tmp_path):
    """--left and --right exchanged (USB cameras renumbered): three frames without the marker that find it
    swapped stop the run with one line naming the fix, nothing written."""
    argv = _argv(tmp_path)
    i, j = argv.index("--left") + 1, argv.index("--right") + 1
    argv[i], argv[j] = argv[j], argv[i]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("handeye calibrate: error: the left and right images look exchanged"), p.stderr
    assert "exchange --left and --right" in last
    assert sum("no marker" in line for line in p.stderr.splitlines()) == 5  # found on the 3rd-5th
    assert not (tmp_path / "cal.json").exists()
