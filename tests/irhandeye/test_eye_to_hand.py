"""Eye-to-hand: a static camera watching a marker on the flange (Q_i Z = Y inv(P_i))."""

import numpy as np
import pytest
import yaml

from irhandeye.calib import transforms as tf
from irhandeye.cli import main
from irhandeye.robot.replay import read_robot_csv
from irhandeye.formats.truth_csv import read_truth_frames_csv
from irhandeye.vision.session import load_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2h") / "s"
    assert main(["render", str(out), "--setup", "eye-to-hand", "--seed", "7", "--frames", "30"]) == 0
    return out


def test_rendered_eye_to_hand_session_obeys_its_relation(session):
    s = load_session(session)
    assert s.setup == "eye-to-hand" and set(s.truth) >= {"cam2base", "marker2gripper"}
    Y, Z = s.truth["cam2base"], s.truth["marker2gripper"]
    t, P = read_truth_frames_csv(session / "truth_frames.csv")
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


def test_replay_of_an_eye_to_hand_session_gives_its_truth(session, tmp_path):
    import json

    out = tmp_path / "r.json"
    assert main(["replay", str(session), "--out", str(out), "--quiet"]) == 0   # setup from session.yaml
    r = json.loads(out.read_text())
    truth = load_session(session).truth
    assert r["setup"] == "eye-to-hand" and "cam2gripper" not in r
    Y, Z = np.array(r["cam2base"]), np.array(r["marker2gripper"])
    f = r["fused"]
    for est, true, std_r, std_t in ((Y, truth["cam2base"], f["std_marker_rotation_deg"], f["std_marker_translation_mm"]),
                                    (Z, truth["marker2gripper"], f["std_rotation_deg"], f["std_translation_mm"])):
        assert tf.rotation_error_deg(est, true) < max(5 * std_r, 0.02)
        assert 1e3 * tf.translation_error(est, true) < max(5 * std_t, 0.3)
    np.testing.assert_allclose(r["translation_m"], Y[:3, 3])        # the main result is cam2base
    assert r["error_vs_truth"]["translation_mm"] < max(5 * f["std_translation_mm"], 0.3)
