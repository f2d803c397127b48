import cv2
import numpy as np
import pytest
import yaml

from irhandeye.cli import main
from irhandeye.vision.session import load_session


def test_render_writes_a_loadable_session(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["render", str(out), "--frames", "4", "--seed", "3", "--strays", "2", "--hidden-prob", "0.3",
               "--distortion", "--size", "400x300"])
    assert rc == 0
    s = load_session(out)
    assert len(s.frames) == 4 and s.rig.image_size == (400, 300) and not s.rectified
    assert np.any(s.rig.D1 != 0)
    img = cv2.imread(str(s.frames[3].right), cv2.IMREAD_UNCHANGED)
    assert img.shape == (300, 400) and img.dtype == np.uint8
    settings = yaml.safe_load((out / "render.yaml").read_text())
    assert settings["seed"] == 3 and settings["config"]["strays"] == 2
    assert str(out) in capsys.readouterr().out


def test_render_continuous_rectified_16_bit(tmp_path):
    out = tmp_path / "c"
    assert main(["render", str(out), "--mode", "continuous", "--frames", "5", "--rectified", "--bit-depth", "16",
                 "--size", "320x240", "--marker", "5", "--fps", "12.5"]) == 0
    s = load_session(out)
    assert s.rectified and s.marker.n == 5
    np.testing.assert_allclose(np.diff([f.t for f in s.frames]), 0.08, atol=1e-12)
    robot = np.loadtxt(out / "robot.csv", delimiter=",", skiprows=1)
    assert len(robot) > 5 * 10  # 125 Hz robot, 12.5 Hz cameras
    img = cv2.imread(str(s.frames[0].left), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.max() > 255


def test_render_same_seed_same_bytes(tmp_path):
    for name in ("a", "b"):
        assert main(["render", str(tmp_path / name), "--frames", "3", "--seed", "5", "--size", "320x240"]) == 0
    for f in ("robot.csv", "rig.yaml", "truth.yaml", "frames/000002_left.png", "truth_blobs.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


def test_render_refuses_a_non_empty_directory(tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["render", str(out), "--frames", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not empty" in err[0] and "Traceback" not in err[0]


def test_render_bad_size_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["render", str(tmp_path / "s"), "--size", "big"])
    assert exc.value.code == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
