"""From bare cameras to X on rendered data: board pairs -> ``rig``, a wave -> ``marker``, then ``replay``.

The README's quickstart chain, end to end, each step reading the file the one
before wrote: ``handeye render --board`` draws board pairs through the same
true rig as the rendered sessions (the default rig with ``--distortion``),
``handeye rig`` calibrates it from them, ``handeye marker`` learns the LED
layout from a separate wave session starting from a caliper-like layout
(every LED moved by 1 mm, seeded) with that rig, and ``handeye replay`` of
the hand-eye session with both files gives X. X is checked against the
session's ``truth.yaml``; the rough layout alone is refused or worse.
"""

import json

import numpy as np

from irhandeye.calib.transforms import rotation_error_deg, translation_error
from irhandeye.cli import main
from irhandeye.vision.marker import load_marker, make_marker, write_marker_yaml
from irhandeye.vision.rig import load_rig, write_rig_yaml
from irhandeye.vision.session import load_session

BOARD = "chessboard:9x6:25"


def _x_error(result_path, X_true):
    X = np.array(json.loads(result_path.read_text())["cam2gripper"])
    return rotation_error_deg(X, X_true), 1e3 * translation_error(X, X_true)


def _distances(points):
    i, j = np.triu_indices(len(points), 1)
    return np.linalg.norm(points[i] - points[j], axis=1)


def test_board_pairs_rig_marker_replay_give_the_true_x(tmp_path, capsys):
    pairs, wave, session = tmp_path / "pairs", tmp_path / "wave", tmp_path / "session"
    assert main(["render", str(pairs), "--board", BOARD, "--frames", "12", "--seed", "1"]) == 0
    common = ["--mode", "stopgo", "--marker", "5", "--distortion"]
    assert main(["render", str(wave), *common, "--frames", "60", "--seed", "41"]) == 0
    assert main(["render", str(session), *common, "--frames", "40", "--seed", "42"]) == 0
    true_rig = load_rig(session / "rig.yaml")
    for other in (load_rig(pairs / "rig.yaml"), load_rig(wave / "rig.yaml")):  # one true rig behind all images
        for key in ("K1", "D1", "K2", "D2", "R", "T"):
            np.testing.assert_array_equal(getattr(other, key), getattr(true_rig, key), err_msg=key)

    rig = tmp_path / "rig.yaml"
    assert main(["rig", "--left", str(pairs / "left_*.png"), "--right", str(pairs / "right_*.png"),
                 "--board", BOARD, "--out", str(rig)]) == 0
    learned_rig = load_rig(rig)
    assert abs(learned_rig.baseline_m - true_rig.baseline_m) < 1e-4  # the calibration itself: 0.1 mm of 140
    assert not np.allclose(learned_rig.K1, true_rig.K1)  # a rig of its own, not the truth copied

    true_marker = load_marker(session / "marker.yaml")
    rng = np.random.default_rng(7)
    d = rng.normal(size=true_marker.points.shape)
    rough_points = true_marker.points + 1e-3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    rough = tmp_path / "rough.yaml"
    write_marker_yaml(rough, make_marker(rough_points, name="measured with calipers"))
    marker = tmp_path / "marker.yaml"
    capsys.readouterr()
    assert main(["marker", str(wave), "--initial", str(rough), "--rig", str(rig), "--out", str(marker),
                 "--quiet"]) == 0
    assert f"rig {rig}" in capsys.readouterr().out
    learned = load_marker(marker)
    # the learned LEDs' distances are the truth's within 10 um (the start's up to 2 mm off)
    assert np.max(np.abs(_distances(rough_points) - _distances(true_marker.points))) > 5e-4
    led_error = np.max(np.abs(_distances(learned.points) - _distances(true_marker.points)))
    assert led_error < 1e-5

    X_true = load_session(session).truth["cam2gripper"]
    capsys.readouterr()
    result = tmp_path / "r.json"
    assert main(["replay", str(session), "--rig", str(rig), "--marker", str(marker), "--out", str(result),
                 "--quiet"]) == 0
    res = json.loads(result.read_text())
    assert res["rig_file"] == str(rig) and res["marker_file"] == str(marker)
    rot, trans = _x_error(result, X_true)
    # the same rig with the session's true layout: the learned layout loses nothing against it
    reference = tmp_path / "true-layout.json"
    assert main(["replay", str(session), "--rig", str(rig), "--marker", str(session / "marker.yaml"),
                 "--out", str(reference), "--quiet"]) == 0
    rot_ref, trans_ref = _x_error(reference, X_true)
    assert rot < 0.02 and trans < 0.5
    assert rot < 1.25 * rot_ref + 0.002 and trans < 1.25 * trans_ref + 0.02

    # a wrong rig (the calibration with its lens distortion dropped) fails that tolerance
    wrong_rig = tmp_path / "rig-undistorted.yaml"
    write_rig_yaml(wrong_rig, image_size=learned_rig.image_size, K1=learned_rig.K1, D1=np.zeros(5),
                   K2=learned_rig.K2, D2=np.zeros(5), R=learned_rig.R, T=learned_rig.T)
    assert main(["replay", str(session), "--rig", str(wrong_rig), "--marker", str(marker),
                 "--out", str(tmp_path / "wrong-rig.json"), "--quiet"]) == 0
    rot_wrong, trans_wrong = _x_error(tmp_path / "wrong-rig.json", X_true)
    assert trans_wrong > 1.0

    # the rough layout alone: refused (the LEDs do not fit it), or X far worse
    capsys.readouterr()
    status = main(["replay", str(session), "--rig", str(rig), "--marker", str(rough),
                   "--out", str(tmp_path / "rough.json"), "--quiet"])
    if status == 0:
        rot_rough, trans_rough = _x_error(tmp_path / "rough.json", X_true)
        assert rot_rough > 5 * rot and trans_rough > 5 * trans
    else:
        assert status == 2
        err = capsys.readouterr().err
        assert f"{rough} does not fit the images" in err
        # and the fix it names is this chain's: from the rough layout, with the calibrated rig
        assert (f"handeye marker {session} --initial {rough} --rig {rig} --out marker.yaml, "
                f"then replay --rig {rig} --marker marker.yaml") in err
    with capsys.disabled():  # the figures, with pytest -s
        print(f"\nchain {rot:.4f} deg, {trans:.3f} mm; true layout, same rig {rot_ref:.4f} deg, {trans_ref:.3f} mm; "
              f"rig undistorted {rot_wrong:.4f} deg, {trans_wrong:.3f} mm; rough layout: exit {status}; "
              f"learned LED distances {1e6 * led_error:.1f} um off")
