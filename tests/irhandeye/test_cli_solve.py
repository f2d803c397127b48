import json
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.cli import main


def write_csv(path, header, rows):
    with open(path, "w") as f:
        f.write(header + "\n")
        for r in rows:
            f.write(",".join(repr(float(v)) if not isinstance(v, str) else v for v in r) + "\n")


def write_pair(tmp_path, s, t_poses=None, t_robot=None, robot_poses=None):
    t_poses = s.t if t_poses is None else t_poses
    pv = tf.matrix_to_pose_vector(s.cam2marker)
    write_csv(tmp_path / "poses.csv", "t,ok,x,y,z,rx,ry,rz,residual_m",
              [[t, 1, *v, 0.0002] for t, v in zip(t_poses, pv)])
    t_robot = s.t if t_robot is None else t_robot
    rv = tf.matrix_to_pose_vector(s.gripper2base if robot_poses is None else robot_poses)
    write_csv(tmp_path / "robot.csv", "t,x,y,z,rx,ry,rz", [[t, *v] for t, v in zip(t_robot, rv)])
    return str(tmp_path / "poses.csv"), str(tmp_path / "robot.csv"), str(tmp_path / "result.json")


@pytest.fixture(scope="module")
def stream():
    X = tf.make_transform(Rotation.from_quat([0.1, -0.3, 0.2, 0.9]).as_matrix(), [0.03, -0.06, 0.12])
    return simulate_stream(np.random.default_rng(21), 300, motion="bench-sweep", cam2gripper=X)


def test_solve_writes_the_result_and_a_summary(tmp_path, stream, capsys):
    poses, robot, out = write_pair(tmp_path, stream)
    assert main(["solve", poses, robot, "--out", out]) == 0
    r = json.loads(open(out).read())
    for key in ("format", "cam2gripper", "translation_m", "quaternion_xyzw", "calibrations", "frames_used",
                "frames_skipped", "history", "fused"):
        assert key in r
    assert r["format"] == "handeye-result/1" and r["frames_used"] == 300 and r["frames_skipped"] == 0
    assert r["calibrations"] >= 1 and r["cam2gripper_source"] == "fused"
    X = np.array(r["cam2gripper"])
    assert tf.rotation_error_deg(X, stream.cam2gripper) < 0.1
    assert 1000 * tf.translation_error(X, stream.cam2gripper) < 3.0
    assert set(r["fused"]) >= {"std_rotation_deg", "std_translation_mm", "converged"}
    assert r["fused"]["std_rotation_deg"] > 0
    assert any(h["event"] == "calibration" for h in r["history"])
    out_text = capsys.readouterr().out
    assert "calibrations" in out_text and "frames used" in out_text and "300" in out_text


def test_solve_interpolates_the_robot_and_ignores_frames_outside_its_span(tmp_path, stream, capsys):
    # Robot sampled twice per frame (the midpoints are interpolated poses, exact at the frame times);
    # three frames before the robot log starts are not used and are not "skipped".
    n = len(stream.t)
    mid = tf.pose_vector_to_matrix(0.5 * (tf.matrix_to_pose_vector(stream.gripper2base[:-1])
                                         + tf.matrix_to_pose_vector(stream.gripper2base[1:])))
    robot_poses = np.empty((2 * n - 1, 4, 4))
    robot_poses[0::2] = stream.gripper2base
    robot_poses[1::2] = mid
    t_robot = np.arange(2 * n - 1) * 0.5 + 3.0
    t_poses = stream.t + 3.0
    t_poses[:3] = [0.0, 1.0, 2.0]
    poses, robot, out = write_pair(tmp_path, stream, t_poses=t_poses, t_robot=t_robot, robot_poses=robot_poses)
    assert main(["solve", poses, robot, "--out", out, "--policy", "adaptive+"]) == 0
    r = json.loads(open(out).read())
    assert r["frames_used"] == n - 3 and r["frames_outside_robot_span"] == 3 and r["frames_skipped"] == 0
    assert r["policy"] == "adaptive+"
    assert tf.rotation_error_deg(np.array(r["cam2gripper"]), stream.cam2gripper) < 0.1


def test_a_bad_row_is_skipped_counted_and_warned(tmp_path, stream, capsys):
    poses, robot, out = write_pair(tmp_path, stream)
    lines = open(poses).read().splitlines()
    lines[10] = lines[10].split(",", 1)[0] + ",1,nan,0,0,0,0,0,0"
    open(poses, "w").write("\n".join(lines) + "\n")
    rl = open(robot).read().splitlines()
    rl[20] = rl[20].split(",", 1)[0] + ",0,inf,0,0,0,0"
    open(robot, "w").write("\n".join(rl) + "\n")
    assert main(["solve", poses, robot, "--out", out]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "line 11" in err[0] and "poses.csv" in err[0] and "robot.csv" in err[1]
    r = json.loads(open(out).read())
    # One robot row per frame (stop-and-go): the frame whose robot row is damaged has no robot row
    # of its own and is never interpolated between two stations, so it is a damaged frame too.
    assert r["frames_skipped"] == 2 and r["frames_outside_robot_span"] == 0 and r["frames_used"] == 298
    assert r["robot_rows_skipped"] == 1


@pytest.mark.parametrize("case,message", [
    ("missing", "not found"),
    ("header", "expected header t,ok,x,y,z,rx,ry,rz"),
    ("robot-header", "expected header t,x,y,z,rx,ry,rz"),
    ("all-nan", "no usable pose rows"),
    ("policy", "--policy: expected one of"),
    ("truth", "--rms truth needs --truth"),
])
def test_bad_input_one_line_on_stderr_exit_2(tmp_path, stream, capsys, case, message):
    poses, robot, out = write_pair(tmp_path, stream)
    extra = []
    if case == "missing":
        poses = str(tmp_path / "nope.csv")
    elif case == "header":
        text = open(poses).read().replace("t,ok,x", "time,ok,x", 1)
        open(poses, "w").write(text)
    elif case == "robot-header":
        text = open(robot).read().replace("t,x,y,z,rx,ry,rz", "t,x,y,z,r1,r2,r3", 1)
        open(robot, "w").write(text)
    elif case == "all-nan":
        write_csv(tmp_path / "poses.csv", "t,ok,x,y,z,rx,ry,rz", [[0, 1, "nan", 0, 0, 0, 0, 0], [1, 1, 0, 0, "inf", 0, 0, 0]])
    elif case == "policy":
        extra = ["--policy", "best"]
    elif case == "truth":
        extra = ["--rms", "truth"]
    capsys.readouterr()
    assert main(["solve", poses, robot, "--out", out, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("handeye solve: error:") and message in err[-1]
    assert all("Traceback" not in line for line in err)
    assert len([e for e in err if "error" in e]) == 1


def test_degenerate_stream_says_why_and_exits_2(tmp_path, capsys):
    s = simulate_stream(np.random.default_rng(5), 120, motion="single-axis")
    poses, robot, out = write_pair(tmp_path, s)
    assert main(["solve", poses, robot, "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no calibration" in err[0] and "single axis" in err[0]


def test_truth_file_reports_the_error(tmp_path, stream, capsys):
    import yaml
    poses, robot, out = write_pair(tmp_path, stream)
    (tmp_path / "truth.yaml").write_text(yaml.safe_dump({"cam2gripper": stream.cam2gripper.tolist()}))
    assert main(["solve", poses, robot, "--out", out, "--rms", "truth", "--truth", str(tmp_path / "truth.yaml"),
                 "--no-fuse"]) == 0
    r = json.loads(open(out).read())
    assert r["cam2gripper_source"] == "last calibration"
    X = np.array(r["cam2gripper"])
    assert r["error_vs_truth"]["rotation_deg"] == pytest.approx(tf.rotation_error_deg(X, stream.cam2gripper))
    assert "error vs truth" in capsys.readouterr().out


def test_a_batch_is_a_batch_shuffled_rows_and_renumbered_stations_give_the_same_x(tmp_path, stream, capsys):
    # 30 stop-and-go stations with 0.5 % / 2 % noise: the reported std is a few mm, so 0.05 std is tight
    s = simulate_stream(np.random.default_rng(0), 30, motion="jumpy", rot_noise=0.005, trans_noise=0.02)
    a = tmp_path / "a"
    a.mkdir()
    poses, robot, out = write_pair(a, s)
    assert main(["solve", poses, robot, "--out", out]) == 0
    ref = json.loads(open(out).read())
    std_r, std_t = ref["fused"]["std_rotation_deg"], ref["fused"]["std_translation_mm"]
    X0 = np.array(ref["cam2gripper"])
    perm = np.random.default_rng(100).permutation(30)  # streamed in this order: 0.18 std off
    # (1) the pose rows shuffled, each with its own t: sorted back (one warning line)
    b = tmp_path / "b"
    b.mkdir()
    pv = tf.matrix_to_pose_vector(s.cam2marker)
    write_csv(b / "poses.csv", "t,ok,x,y,z,rx,ry,rz", [[s.t[k], 1, *pv[k]] for k in perm])
    capsys.readouterr()
    assert main(["solve", str(b / "poses.csv"), robot, "--out", str(b / "r.json")]) == 0
    assert "not in time order" in capsys.readouterr().err
    X1 = np.array(json.loads((b / "r.json").read_text())["cam2gripper"])
    # (2) the stations taken in another order (renumbered times): the batch estimate does not care
    c = tmp_path / "c"
    c.mkdir()
    write_pair(c, SimpleNamespace(t=s.t, cam2marker=s.cam2marker[perm], gripper2base=s.gripper2base[perm]))
    assert main(["solve", str(c / "poses.csv"), str(c / "robot.csv"), "--out", str(c / "r.json")]) == 0
    X2 = np.array(json.loads((c / "r.json").read_text())["cam2gripper"])
    for X in (X1, X2):
        assert tf.rotation_error_deg(X, X0) < 0.05 * std_r
        assert 1e3 * tf.translation_error(X, X0) < 0.05 * std_t
