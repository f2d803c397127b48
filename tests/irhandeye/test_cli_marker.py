"""``handeye marker`` on a rendered session, then ``replay --marker`` with the learned layout.

The rendered ``marker.yaml`` is the true layout; the start is it with every
LED moved by 0.3 mm (calipers) or 1 mm (a rough drawing), seeded. X from the
learned layout must be as good as X from the true one (rotation and
translation), and the learned LEDs where the truth is.
"""

import json
import re
import shutil

import numpy as np
import pytest

from irhandeye.calib.transforms import rotation_error_deg, translation_error
from irhandeye.cli import main
from irhandeye.vision.marker import load_marker, make_marker, write_marker_yaml
from irhandeye.vision.pose import kabsch


#: one worker: the module's rendered fixture is built once, not once per worker
pytestmark = pytest.mark.xdist_group("cli-marker")

@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("marker")
    s = root / "s"
    assert main(["render", str(s), "--mode", "stopgo", "--frames", "24", "--marker", "5", "--size", "640x480",
                 "--distortion", "--seed", "31"]) == 0
    assert main(["replay", str(s), "--out", str(root / "true.json"), "--quiet"]) == 0
    return s, json.loads((root / "true.json").read_text())


def _start(path, points, mm, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=points.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    write_marker_yaml(path, make_marker(points + 1e-3 * mm * d, "measured"))
    return load_marker(path)


def _errors(res, truth):
    X = np.array(res["cam2gripper"])
    return rotation_error_deg(X, truth), translation_error(X, truth)


@pytest.mark.parametrize("mm, seed", [(0.3, 1), (1.0, 2)])
def test_learned_layout_gives_the_true_layouts_x(session, tmp_path, capsys, mm, seed):
    s, true_res = session
    truth_marker = load_marker(s / "marker.yaml")
    from irhandeye.vision.session import load_session

    X_true = load_session(s).truth["cam2gripper"]
    start = _start(tmp_path / "start.yaml", truth_marker.points, mm, seed)
    learned = tmp_path / "learned.yaml"
    capsys.readouterr()
    assert main(["marker", str(s), "--initial", str(tmp_path / "start.yaml"), "--out", str(learned),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "frames used   24 of 24" in out
    rows = [re.findall(r"-?\d+\.\d+", line) for line in out.splitlines() if line[:3].strip().isdigit()]
    assert len(rows) == 5
    got = load_marker(learned)
    # the LEDs against the truth in the start's marker frame (which the learned layout keeps)
    f = kabsch(truth_marker.points, start.points, backend="numpy")
    expected = truth_marker.points @ f.R.T + f.t
    assert np.linalg.norm(got.points - expected, axis=1).max() < 0.03e-3
    # the printed corrections are learned minus start, in mm
    corr = np.array([[float(v) for v in r[:3]] for r in rows])
    np.testing.assert_allclose(corr, 1e3 * (got.points - start.points), atol=1e-3)

    assert main(["replay", str(s), "--marker", str(learned), "--out", str(tmp_path / "r.json"), "--quiet"]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["marker_file"] == str(learned) and res["rig_file"] == str(s / "rig.yaml")
    r_true, t_true = _errors(true_res, X_true)
    r_learned, t_learned = _errors(res, X_true)
    # the layout is learned from the same 24 frames and carries their noise (~1 um per LED here), which moves
    # X by up to about its std: 1.25x the true layout's error, plus one std (benchmarks/bench_marker.py has
    # the plain 1.25x on full-size sessions). The start itself gives 0.04-0.5 deg, 1-20 mm.
    std_r, std_t = true_res["fused"]["std_rotation_deg"], 1e-3 * true_res["fused"]["std_translation_mm"]
    assert r_learned <= 1.25 * r_true + std_r and t_learned <= 1.25 * t_true + std_t
    capsys.readouterr()
    assert main(["replay", str(s), "--marker", str(tmp_path / "start.yaml"), "--out", str(tmp_path / "s.json"),
                 "--quiet"]) in (0, 2)
    # with the marker found or not, the start is named as not fitting the images
    assert f"{tmp_path / 'start.yaml'} does not fit the images: in " in capsys.readouterr().err
    if (tmp_path / "s.json").exists():  # the start itself: far worse
        r_start, t_start = _errors(json.loads((tmp_path / "s.json").read_text()), X_true)
        assert r_start > 2 * (1.25 * r_true + std_r) or t_start > 2 * (1.25 * t_true + std_t)
    assert res["frames_used"] == true_res["frames_used"]


def test_replay_names_a_layout_that_does_not_fit(session, tmp_path, capsys):
    s, _ = session
    start = tmp_path / "off.yaml"
    _start(start, load_marker(s / "marker.yaml").points, 2.0, 3)
    capsys.readouterr()
    assert main(["replay", str(s), "--marker", str(start), "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "no usable stations" not in err
    assert f"{start} does not fit the images: in 24 of 24 frames without the marker 5 blobs triangulate" in err
    # the suggested learning starts from the layout given (not the session's own)
    assert f"handeye marker {s} --initial {start} --out marker.yaml, then replay --marker marker.yaml" in err
    assert not (tmp_path / "r.json").exists()
    assert main(["track", str(s), "--marker", str(start), "--out", str(tmp_path / "p.csv"), "--quiet"]) == 0
    assert f"{start} does not fit the images" in capsys.readouterr().err
    # with --rig too, and a start named marker.yaml: the suggestion keeps the rig, and writes another name
    (tmp_path / "measured").mkdir()
    named = shutil.copy(start, tmp_path / "measured" / "marker.yaml")
    rig = shutil.copy(s / "rig.yaml", tmp_path / "rig.yaml")
    assert main(["track", str(s), "--marker", str(named), "--rig", str(rig), "--out", str(tmp_path / "p.csv"),
                 "--quiet"]) == 0
    assert (f"handeye marker {s} --initial {named} --rig {rig} --out learned.yaml, "
            f"then replay --rig {rig} --marker learned.yaml") in capsys.readouterr().err


def test_refusals_write_nothing(session, tmp_path, capsys):
    s, _ = session
    out = tmp_path / "m.yaml"
    assert main(["marker", str(s), "--out", str(out), "--min-frames", "40", "--quiet"]) == 2
    assert "identified in 24 of 24 frames, at least 40 needed" in capsys.readouterr().err
    # the views of this session spread over 40-90 deg: asked for more, they are "from one side"
    assert main(["marker", str(s), "--out", str(out), "--min-spread-deg", "120", "--quiet"]) == 2
    assert "see the marker from one side" in capsys.readouterr().err
    assert main(["marker", str(s), "--out", str(s / "marker.yaml"), "--quiet"]) == 2  # never the session's own
    assert not out.exists()


def test_rig_override_is_used_and_named(session, tmp_path, capsys):
    s, true_res = session
    rig = tmp_path / "other-rig.yaml"
    shutil.copy(s / "rig.yaml", rig)
    assert main(["replay", str(s), "--rig", str(rig), "--out", str(tmp_path / "r.json"), "--quiet"]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["rig_file"] == str(rig) and res["marker_file"] == str(s / "marker.yaml")
    assert res["cam2gripper"] == true_res["cam2gripper"]
    capsys.readouterr()
    assert main(["replay", str(s), "--rig", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.json")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert main(["track", str(s), "--marker", "", "--out", str(tmp_path / "p.csv")]) == 2
    assert "--marker: expected a file, got an empty value" in capsys.readouterr().err
