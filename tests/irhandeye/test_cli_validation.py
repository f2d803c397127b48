"""The held-out validation block and the point std in the result of ``handeye solve``, and their summary lines."""

import json

import numpy as np
import pytest

from irhandeye.calib import transforms as tf
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.cli import main

from smooth_path import smooth_path

KEYS = {"method", "stations", "rms_mm", "p95_mm", "rms_deg", "p95_deg", "expected_rms_mm", "expected_rms_deg",
        "ratio_mm", "ratio_deg", "worst"}


def write_csv(path, header, rows):
    with open(path, "w") as f:
        f.write(header + "\n")
        for r in rows:
            f.write(",".join(repr(float(v)) for v in r) + "\n")


def write_pair(tmp_path, t, P, Q):
    write_csv(tmp_path / "poses.csv", "t,ok,x,y,z,rx,ry,rz",
              [[a, 1, *v] for a, v in zip(t, tf.matrix_to_pose_vector(P))])
    write_csv(tmp_path / "robot.csv", "t,x,y,z,rx,ry,rz", [[a, *v] for a, v in zip(t, tf.matrix_to_pose_vector(Q))])
    return str(tmp_path / "poses.csv"), str(tmp_path / "robot.csv"), str(tmp_path / "result.json")


def gliding(seed, late=0.0, n=60, knots=12):
    """A robot gliding through the knots of calib.synthetic's paper walk; its log read ``late`` (knot intervals)."""
    t, Q, P = smooth_path(seed, n=n, knots=knots, late=late)
    return t, P, Q


@pytest.fixture(scope="module")
def stream():
    return simulate_stream(np.random.default_rng(5), 40, motion="paper", rot_noise=0.0005, trans_noise=0.001)


def test_solve_result_holds_the_validation_block_and_the_summary_its_line(tmp_path, stream, capsys):
    poses, robot, out = write_pair(tmp_path, stream.t, stream.cam2marker, stream.gripper2base)
    assert main(["solve", poses, robot, "--out", out]) == 0
    r = json.loads(open(out).read())
    v = r["validation"]
    assert set(v) >= KEYS
    assert v["method"] == "leave-one-out" and v["stations"] == r["fused"]["stations_used"]
    assert 0.7 < v["ratio_mm"] < 1.5 and 0.7 < v["ratio_deg"] < 1.5
    assert v["ratio_mm"] == pytest.approx(v["rms_mm"] / v["expected_rms_mm"])
    assert 1 <= len(v["worst"]) <= 5 and set(v["worst"][0]) == {"t", "mm", "deg"}
    assert set(w["t"] for w in v["worst"]) <= set(stream.t.tolist())
    # the marker's mean position in the camera frame, from the measured poses
    mean = 1e3 * np.mean(tf.invert(stream.cam2marker)[:, :3, 3], axis=0)
    assert np.allclose(r["fused"]["point_mm"], mean, atol=0.05 * np.linalg.norm(mean))
    assert r["fused"]["std_at_point_mm"] > 0
    text = capsys.readouterr().out
    line = next(s for s in text.splitlines() if s.startswith("validation"))
    assert "held-out stations" in line and f"{v['rms_mm']:.3g} mm RMS ({v['expected_rms_mm']:.3g} expected)" in line
    assert "warning" not in text
    assert f"at point    {r['fused']['std_at_point_mm']:.3f} mm" in text


def test_tool_point_is_the_point_of_the_std(tmp_path, stream, capsys):
    poses, robot, out = write_pair(tmp_path, stream.t, stream.cam2marker, stream.gripper2base)
    assert main(["solve", poses, robot, "--out", out]) == 0
    near = json.loads(open(out).read())["fused"]
    assert main(["solve", poses, robot, "--out", out, "--tool-point-mm", "0,0,3000"]) == 0
    far = json.loads(open(out).read())["fused"]
    assert far["point_mm"] == [0.0, 0.0, 3000.0] and far["point_source"] == "--tool-point-mm"
    assert far["std_at_point_mm"] > near["std_at_point_mm"]  # X's rotation error grows with the lever arm
    assert main(["solve", poses, robot, "--out", out, "--tool-point-mm", "0,0,0"]) == 0
    origin = json.loads(open(out).read())["fused"]
    assert origin["std_at_point_mm"] == pytest.approx(origin["std_translation_mm"], rel=1e-6)


@pytest.mark.parametrize("value", ["1,2", "a,b,c", "1,2,nan", "1,2,3,4", ""])
def test_bad_tool_point_is_one_line_naming_the_option(tmp_path, stream, capsys, value):
    poses, robot, out = write_pair(tmp_path, stream.t, stream.cam2marker, stream.gripper2base)
    with pytest.raises(SystemExit) as exc:
        main(["solve", poses, robot, "--out", out, "--tool-point-mm", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--tool-point-mm" in err and "three numbers" in err


def test_an_uncorrected_time_offset_is_a_warning_line_naming_time(tmp_path, capsys):
    t, P, Q = gliding(21, late=0.05)
    poses, robot, out = write_pair(tmp_path, t, P, Q)
    assert main(["solve", poses, robot, "--out", out, "--time-offset", "0"]) == 0
    r = json.loads(open(out).read())
    assert max(r["validation"]["ratio_mm"], r["validation"]["ratio_deg"]) > 1.5
    text = capsys.readouterr().out
    warn = [s for s in text.splitlines() if s.startswith("warning") and "held-out" in s]
    assert len(warn) == 1 and "time offset" in warn[0]
    assert r["validation"]["warning"] in warn[0]


def test_eye_to_hand_results_hold_the_block_too(tmp_path, stream, capsys):
    # a static camera: the file's cam2marker is the inverse of the eye-in-hand stream's (marker2cam there)
    poses, robot, out = write_pair(tmp_path, stream.t, tf.invert(stream.cam2marker), stream.gripper2base)
    assert main(["solve", poses, robot, "--out", out, "--setup", "eye-to-hand"]) == 0
    r = json.loads(open(out).read())
    assert r["setup"] == "eye-to-hand" and set(r["validation"]) >= KEYS
    assert 0.5 < r["validation"]["ratio_mm"] < 2.0
