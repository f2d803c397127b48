"""``handeye track``: output file, progress on stderr, exit 2 on a damaged session."""

import csv

import pytest

from irhandeye.cli import main


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_track") / "s"
    assert main(["render", str(out), "--frames", "5", "--seed", "3001", "--rectified"]) == 0
    return out


def test_track_writes_poses_and_reports_on_stderr(session_dir, tmp_path, capsys):
    out = tmp_path / "poses.csv"
    capsys.readouterr()
    assert main(["track", str(session_dir), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 5 and sum(r["ok"] == "1" for r in rows) >= 4
    assert cap.out == ""
    assert "track: 5/5 frames" in cap.err and "0 skipped" in cap.err


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda s: (s / "rig.yaml").write_text("%YAML:1.0\nimage_width: 752\n"), ["rig.yaml", "K1"]),
        (lambda s: (s / "marker.yaml").write_text("points: [[0, 0, 0], [0.1, 0, 0], [0, 0.07, 0]]\n"),
         ["marker.yaml", "4 LEDs"]),
        (lambda s: (s / "session.yaml").unlink(), ["session.yaml", "not found"]),
    ],
)
def test_damaged_session_exits_2_with_one_line(session_dir, tmp_path, capsys, damage, words):
    import shutil

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    damage(s)
    capsys.readouterr()
    assert main(["track", str(s), "--out", str(tmp_path / "p.csv")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert all(w in err for w in words)
    assert not (tmp_path / "p.csv").exists()


def test_damaged_frame_warns_and_goes_on(session_dir, tmp_path, capsys):
    import shutil

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    next((s / "frames").glob("*left*.png")).unlink()
    capsys.readouterr()
    assert main(["track", str(s), "--out", str(tmp_path / "p.csv"), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "skipped" in err[0] and "1 skipped" in err[1]
    assert len(list(csv.DictReader(open(tmp_path / "p.csv")))) == 4


def test_track_on_a_rendered_session_reports_the_pose_error_against_its_truth(tmp_path, capsys):
    import re

    import numpy as np
    from scipy.spatial.transform import Rotation

    from irhandeye.formats.track_csv import read_poses_csv
    from irhandeye.cli import main

    fixture = "fixtures/stopgo-raw"
    assert main(["track", fixture, "--out", str(tmp_path / "p.csv")]) == 0
    line = [ln for ln in capsys.readouterr().err.splitlines() if "truth_frames.csv" in ln][-1]
    rot, trans, n = re.search(r"p95 ([\d.]+) deg, ([\d.]+) mm over (\d+) poses", line).groups()
    # independent recomputation from the two files (SciPy for the rotation angle)
    poses = read_poses_csv(tmp_path / "p.csv", warn=lambda s: None)
    truth = np.loadtxt(f"{fixture}/truth_frames.csv", delimiter=",", skiprows=1)
    by_t = {row[0]: row for row in truth}
    r_err, t_err = [], []
    for t, P in zip(poses.t, poses.cam2marker):
        row = by_t[t]
        R_true = Rotation.from_rotvec(row[4:7])
        r_err.append(np.degrees((Rotation.from_matrix(P[:3, :3]) * R_true.inv()).magnitude()))
        t_err.append(1e3 * np.linalg.norm(P[:3, 3] - row[1:4]))
    assert int(n) == len(r_err)
    assert float(rot) == pytest.approx(np.percentile(r_err, 95), abs=1e-4)
    assert float(trans) == pytest.approx(np.percentile(t_err, 95), abs=2e-3)


@pytest.mark.parametrize("rectified", [True, False])
def test_exchanged_cameras_are_named_with_the_fix(tmp_path, capsys, rectified):
    """frames.csv with its left and right columns exchanged (USB cameras renumbered): replay's error
    says so and names the fix; exchanged back, the same frames give the marker."""
    session = tmp_path / "s"
    assert main(["render", str(session), "--frames", "8", "--seed", "3002", "--mode", "stopgo",
                 *(["--rectified"] if rectified else ["--distortion"])]) == 0
    rows = list(csv.reader(open(session / "frames.csv", newline="")))
    with open(session / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows([rows[0]] + [[t, right, left] for t, left, right in rows[1:]])
    capsys.readouterr()
    assert main(["replay", str(session), "--out", str(tmp_path / "r.json"), "--quiet"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "left and right images look exchanged" in err[0], err
    assert str(session / "frames.csv") in err[0] and "--left and --right" in err[0]
    assert main(["track", str(session), "--out", str(tmp_path / "p.csv"), "--quiet"]) == 0
    assert "look exchanged" in capsys.readouterr().err
    with open(session / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    assert main(["track", str(session), "--out", str(tmp_path / "p.csv"), "--quiet"]) == 0
    assert "look exchanged" not in capsys.readouterr().err
    assert sum(r["ok"] == "1" for r in csv.DictReader(open(tmp_path / "p.csv"))) >= 6
