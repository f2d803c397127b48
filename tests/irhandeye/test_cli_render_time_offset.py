"""``handeye render --time-offset``: the camera clock runs ahead of the robot's (robot_t = frame_t - offset)."""

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation, Slerp

from irhandeye.cli import main
from irhandeye.formats.truth_csv import read_truth_frames_csv
from irhandeye.vision.session import load_session


def robot_pose_at(out, ts):
    """gripper2base interpolated from robot.csv at ts (linear translation, Slerp), independently of robot/."""
    robot = np.loadtxt(out / "robot.csv", delimiter=",", skiprows=1)
    Q = np.tile(np.eye(4), (len(ts), 1, 1))
    Q[:, :3, :3] = Slerp(robot[:, 0], Rotation.from_rotvec(robot[:, 4:7]))(ts).as_matrix()
    for j in range(3):
        Q[:, j, 3] = np.interp(ts, robot[:, 0], robot[:, 1 + j])
    return Q


def chain_error_mm(out, ts):
    """Largest |Q(ts) X - M P| translation (mm) over the frames, P from truth_frames.csv."""
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    X, M = np.array(truth["cam2gripper"]), np.array(truth["marker2base"])
    _, P = read_truth_frames_csv(out / "truth_frames.csv")
    D = robot_pose_at(out, ts) @ X - M @ P
    return 1e3 * np.abs(D[:, :3, 3]).max()


@pytest.mark.parametrize("offset", [0.03, -0.05])
def test_render_time_offset_stamps_frames_ahead_of_the_robot_clock(tmp_path, offset):
    args = ["--mode", "continuous", "--frames", "6", "--size", "320x240", "--fps", "15", "--seed", "7"]
    assert main(["render", str(tmp_path / "a"), *args, "--time-offset", str(offset)]) == 0
    assert main(["render", str(tmp_path / "b"), *args]) == 0
    a, b = tmp_path / "a", tmp_path / "b"
    sa, sb = load_session(a), load_session(b)
    ta, tb = np.array([f.t for f in sa.frames]), np.array([f.t for f in sb.frames])
    np.testing.assert_allclose(ta - tb, offset, atol=1e-12)
    assert sa.truth["time_offset_s"] == offset and "time_offset_s" not in sb.truth
    assert yaml.safe_load((a / "render.yaml").read_text())["time_offset_s"] == offset
    # same images and robot log: only the camera's stamps differ
    for f in ("robot.csv", "frames/000003_left.png", "frames/000005_right.png"):
        assert (a / f).read_bytes() == (b / f).read_bytes()
    t_truth, _ = read_truth_frames_csv(a / "truth_frames.csv")
    np.testing.assert_allclose(t_truth, ta, atol=0)
    # the convention: the robot pose at frame_t - offset closes the chain Q X = M P; at frame_t + offset it does not
    assert chain_error_mm(a, ta - offset) < 0.05
    assert chain_error_mm(a, ta + offset) > 1.0
    assert chain_error_mm(a, ta) > 0.5


def test_render_time_offset_needs_the_continuous_mode(tmp_path, capsys):
    assert main(["render", str(tmp_path / "s"), "--frames", "3", "--size", "320x240", "--time-offset", "0.02"]) == 2
    assert "--time-offset" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "c"), "--mode", "continuous", "--frames", "3", "--size", "320x240",
                 "--time-offset", "0.5"]) == 2
