"""Eye-to-hand: a static camera watching a marker on the flange (Q_i Z = Y inv(P_i))."""

import numpy as np
import pytest
import yaml

from calib import transforms as tf
from handeye.cli import main
from robot.replay import read_robot_csv
from vision.render import read_truth_frames
from vision.session import load_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2h") / "s"
    assert main(["render", str(out), "--setup", "eye-to-hand", "--seed", "7", "--frames", "30"]) == 0
    return out


def test_rendered_eye_to_hand_session_obeys_its_relation(session):
    s = load_session(session)
    assert s.setup == "eye-to-hand" and set(s.truth) >= {"cam2base", "marker2gripper"}
    Y, Z = s.truth["cam2base"], s.truth["marker2gripper"]
    t, P = read_truth_frames(session / "truth_frames.csv")
    robot = read_robot_csv(s.robot_csv)
    Q = np.array([robot.track.pose_at(ti) for ti in t])
    # Q_i Z = Y inv(P_i): the marker on the flange seen by the static camera
    np.testing.assert_allclose(Q @ Z, Y @ tf.invert(P), atol=1e-9)
    # swapping src and dst (the eye-in-hand relation read on these data) does not hold
    assert np.max(np.abs(Q @ Z - Y @ P)) > 1e-2
    # the camera is static: its pose in the base is the same at every frame
    cam2base = Q @ Z @ P
    np.testing.assert_allclose(cam2base, np.broadcast_to(Y, cam2base.shape), atol=1e-9)
    assert yaml.safe_load((session / "session.yaml").read_text())["setup"] == "eye-to-hand"
