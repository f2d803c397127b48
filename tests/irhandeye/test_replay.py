"""handeye replay on the bundled fixtures: X against truth.yaml, the result file and the summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from irhandeye.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ["stopgo-raw", "continuous-rectified", "approach-35"]


def _truth(session: Path) -> np.ndarray:
    return np.array(yaml.safe_load((session / "truth.yaml").read_text())["cam2gripper"], dtype=float)


def _errors(X, X_true):
    dR = Rotation.from_matrix(X[:3, :3]) * Rotation.from_matrix(X_true[:3, :3]).inv()
    return np.degrees(dR.magnitude()), 1000.0 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])


@pytest.mark.parametrize("name", FIXTURES)
def test_replay_gives_the_true_X(tmp_path, capsys, name):
    session = ROOT / "fixtures" / name
    if not (session / "session.yaml").is_file():
        pytest.skip(f"fixture {name} not present")
    out = tmp_path / "result.json"
    assert main(["replay", str(session), "--out", str(out), "--quiet"]) == 0
    cap = capsys.readouterr()
    res = json.loads(out.read_text())
    X = np.array(res["cam2gripper"])
    rot_deg, trans_mm = _errors(X, _truth(session))
    print(f"{name}: {rot_deg:.4f} deg, {trans_mm:.3f} mm")
    assert rot_deg < 0.1 and trans_mm < 1.5

    # the file is self-consistent, per the session format
    assert res["format"] == "handeye-result/1"
    np.testing.assert_allclose(res["translation_m"], X[:3, 3], atol=1e-12)
    q = Rotation.from_quat(res["quaternion_xyzw"]).as_matrix()  # SciPy: scalar last
    np.testing.assert_allclose(q, X[:3, :3], atol=1e-9)
    n_frames = len((session / "frames.csv").read_text().strip().splitlines()) - 1
    unused = res["frames_skipped"] + res["frames_without_marker"] + res["frames_outside_robot_span"]
    assert res["frames_used"] + unused == n_frames
    assert sum(res["frames_unused_by_reason"].values()) == unused
    assert res["frames_skipped"] == 0 and res["frames_outside_robot_span"] == 0  # nothing damaged here
    assert res["calibrations"] == sum(1 for e in res["history"] if e.get("event") == "calibration")
    fh = res["fused_history"]
    assert fh and fh[-1]["translation_m"] == pytest.approx(X[:3, 3].tolist(), abs=1e-12)
    assert all(b["station"] > a["station"] for a, b in zip(fh, fh[1:]))
    assert fh[-1]["error_rotation_deg"] == pytest.approx(rot_deg, abs=1e-6)  # truth known: error recorded
    assert fh[-1]["error_translation_mm"] == pytest.approx(trans_mm, abs=1e-6)

    # the summary on stdout shows the same X in mm, and the error against truth
    t_mm = X[:3, 3] * 1000.0
    assert f"[{t_mm[0]:.3f}, {t_mm[1]:.3f}, {t_mm[2]:.3f}] mm" in cap.out
    assert f"{rot_deg:.4f} deg" in cap.out
    assert "Traceback" not in cap.err


def test_unknown_policy_is_one_line(tmp_path, capsys):
    session = ROOT / "fixtures" / "approach-35"
    assert main(["replay", str(session), "--out", str(tmp_path / "r.json"), "--policy", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "adaptive" in err[0]
    assert not (tmp_path / "r.json").exists()


def test_replay_is_track_then_solve(tmp_path, capsys):
    """The same X as running the two stages by hand (the pose CSV rounds to 9 digits)."""
    session = ROOT / "fixtures" / "stopgo-raw"
    poses, r1, r2 = tmp_path / "poses.csv", tmp_path / "r1.json", tmp_path / "r2.json"
    for policy in ("adaptive", "adaptive+"):
        assert main(["replay", str(session), "--out", str(r1), "--quiet", "--policy", policy,
                     "--poses", str(poses)]) == 0
        assert main(["solve", str(poses), str(session / "robot.csv"), "--out", str(r2), "--policy", policy]) == 0
        a, b = json.loads(r1.read_text()), json.loads(r2.read_text())
        rot, trans = _errors(np.array(a["cam2gripper"]), np.array(b["cam2gripper"]))
        assert rot < 1e-4 and trans < 1e-3
        assert a["calibrations"] == b["calibrations"]
        for key in ("frames_used", "frames_skipped", "frames_without_marker", "frames_outside_robot_span"):
            assert a[key] == b[key], key


def _row(t, ok=True):
    from irhandeye.vision.track import TrackRow

    return TrackRow(t, ok, np.eye(4) if ok else None, 0.0, "" if ok else "3 points, 4 LEDs needed")


def _track(ts):
    from irhandeye.robot.track import PoseTrack

    poses = np.repeat(np.eye(4)[None], len(ts), axis=0)
    poses[:, 0, 3] = np.asarray(ts)  # x = t: the interpolated pose says where it came from
    return PoseTrack(np.asarray(ts, dtype=float), poses)


def test_join_stop_and_go_never_interpolates_a_missing_station():
    from irhandeye.solving import join_robot

    frames = [1.0, 1.2, 1.4, 1.6]
    robot = _track([1.0, 1.2, 1.6])  # the row of the frame at 1.4 was damaged
    pairs, skipped = join_robot([_row(t) for t in frames] + [_row(1.8, ok=False)], robot)
    assert [p[0] for p in pairs] == [1.0, 1.2, 1.6]
    assert skipped == {"no robot row at the frame time (stop-and-go)": 1, "3 points, 4 LEDs needed": 1}
    # told it is continuous, the same frame is interpolated halfway
    pairs, _ = join_robot([_row(1.4)], robot, stopgo=False)
    assert pairs[0][2][0, 3] == pytest.approx(1.4)


def test_join_continuous_interpolates_even_where_times_coincide():
    from irhandeye.solving import join_robot

    robot = _track(np.arange(0, 126) / 125.0)  # 125 Hz for a second
    frames = sorted([0.04 * k for k in range(1, 10)] + [0.05])  # all but one are also robot times
    pairs, skipped = join_robot([_row(t) for t in frames] + [_row(1.5)], robot)
    assert [p[0] for p in pairs] == frames and len(pairs) == 10
    assert skipped == {"no robot pose at the frame time (outside the log or in a gap)": 1}
    for t, _, pose in pairs:
        assert pose[0, 3] == pytest.approx(t, abs=1e-12)
