"""``handeye render --board`` then ``handeye rig``: the rig against the rendered truth, and bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from irhandeye.cli import main
from irhandeye.vision.rig import load_rig

BOARD = "chessboard:9x6:25"


#: one worker: the module's rendered fixture is built once, not once per worker
pytestmark = pytest.mark.xdist_group("cli-rig")

@pytest.fixture(scope="module")
def board_dir(tmp_path_factory):
    """8 pairs of a 9x6 chessboard, 480x360, rendered by the command itself."""
    d = tmp_path_factory.mktemp("pairs") / "pairs"
    assert main(["render", str(d), "--board", BOARD, "--frames", "8", "--size", "480x360", "--seed", "2"]) == 0
    return d


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob("*")}


def test_rig_from_rendered_pairs_matches_the_truth(board_dir, tmp_path, capsys):
    out, report = tmp_path / "rig.yaml", tmp_path / "rig.png"
    rc = main(["rig", "--left", str(board_dir / "left_*.png"), "--right", str(board_dir / "right_%03d.png"),
               "--board", BOARD, "--out", str(out), "--report", str(report)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "pairs used: 8 of 8" in captured.out
    assert "found in both views, RMS" in captured.out
    assert "rectified epipolar error" in captured.out and "baseline: 14" in captured.out
    assert "detecting the board: 8/8 pairs" in captured.err
    truth, got = load_rig(board_dir / "rig.yaml"), load_rig(out)
    for K, Kt in ((got.K1, truth.K1), (got.K2, truth.K2)):
        assert np.diag(K)[:2] == pytest.approx(np.diag(Kt)[:2], rel=3e-3)
        assert np.abs(K[:2, 2] - Kt[:2, 2]).max() < 2.5
    # left/right swapped: T would point the other way (+x); the baseline within 0.5 mm of 140 mm
    assert np.abs(got.T - truth.T).max() < 1e-3
    assert got.baseline_m == pytest.approx(truth.baseline_m, abs=5e-4)
    assert np.degrees(np.linalg.norm(cv2.Rodrigues(got.R @ truth.R.T)[0])) < 0.15
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("pairs").real() == 8 and fs.getNode("board").string() == BOARD
    assert 0 < fs.getNode("rms_px").real() < 0.2
    fs.release()
    assert report.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_board_writes_the_true_default_rig(board_dir):
    from irhandeye.vision.render import default_rig

    truth, expected = load_rig(board_dir / "rig.yaml"), default_rig(480, 360, distortion=True)
    assert np.allclose(truth.K1, expected.K1) and np.allclose(truth.D2, expected.D2)
    assert np.allclose(truth.T, expected.T)
    assert len(list(board_dir.glob("left_*.png"))) == len(list(board_dir.glob("right_*.png"))) == 8


def _bad(tmp_path, capfd, argv, words):
    before = _tree(tmp_path)
    out = tmp_path / "out" / "rig.yaml"
    out.parent.mkdir(exist_ok=True)
    rc = main(["rig", *argv, "--out", str(out)])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2
    errors = [line for line in err if "error" in line]
    assert len(errors) == 1 and err[-1] == errors[0] and err[-1].startswith("handeye rig: error: ")
    assert all(w in err[-1] for w in words), err[-1]
    assert not out.exists() and list(out.parent.iterdir()) == []
    after = _tree(tmp_path)
    after.pop("out", None)
    assert after == before


def test_no_board_in_any_pair(tmp_path, capfd):
    rng = np.random.default_rng(0)
    d = tmp_path / "noise"
    d.mkdir()
    for k in range(6):
        for side in ("left", "right"):
            cv2.imwrite(str(d / f"{side}_{k}.png"), rng.integers(0, 255, (240, 320), dtype=np.uint8))
    _bad(tmp_path, capfd, ["--left", str(d / "left_*.png"), "--right", str(d / "right_*.png"), "--board", BOARD],
         ["no pair shows the board", "check --board"])


def test_mismatched_image_sizes(board_dir, tmp_path, capfd):
    d = tmp_path / "sizes"
    shutil.copytree(board_dir, d)
    img = cv2.imread(str(d / "right_003.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(d / "right_003.png"), cv2.resize(img, (320, 240)))
    _bad(tmp_path, capfd, ["--left", str(d / "left_*.png"), "--right", str(d / "right_*.png"), "--board", BOARD],
         ["right_003.png", "320x240", "one size"])


@pytest.mark.parametrize("spec, words", [
    ("chessboard:9x6", ["chessboard:COLSxROWS:SQUARE_MM"]),
    ("chessboard:8x6:25", ["180 degrees", "charuco"]),
    ("charuco:8x6:30:22:DICT_NOPE", ["not an OpenCV aruco dictionary"]),
])
def test_wrong_board_spec(board_dir, tmp_path, capfd, spec, words):
    _bad(tmp_path, capfd, ["--left", str(board_dir / "left_*.png"), "--right", str(board_dir / "right_*.png"),
                           "--board", spec], words)


def test_left_and_right_counts_differ(board_dir, tmp_path, capfd):
    _bad(tmp_path, capfd, ["--left", str(board_dir / "left_*.png"), "--right", str(board_dir / "right_00[0-5].png"),
                           "--board", BOARD], ["--left matches 8 files, --right 6"])


def test_fewer_than_five_usable_pairs(board_dir, tmp_path, capfd):
    _bad(tmp_path, capfd, ["--left", str(board_dir / "left_00[0-3].png"), "--right",
                           str(board_dir / "right_00[0-3].png"), "--board", BOARD], ["4 of 4 pairs", "at least 5"])


def test_pattern_matching_nothing(tmp_path, capfd):
    _bad(tmp_path, capfd, ["--left", str(tmp_path / "none_*.png"), "--right", str(tmp_path / "none_*.png"),
                           "--board", BOARD], ["--left", "matches no file"])


def test_render_board_refuses_session_options(tmp_path, capfd):
    rc = main(["render", str(tmp_path / "p"), "--board", BOARD, "--marker", "5"])
    assert rc == 2 and "--marker: a session option" in capfd.readouterr().err
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("damage, words", [
    ("truncated", ["left_002.png", "not an image OpenCV can read"]),
    ("fifo", ["left_002.png", "not a regular file"]),
    ("text", ["left_002.png", "not an image OpenCV can read"]),
])
def test_damaged_image(board_dir, tmp_path, capfd, damage, words):
    """In the style of test_hostile_inputs: one line naming the file, exit 2, nothing written."""
    import os

    d = tmp_path / "damaged"
    shutil.copytree(board_dir, d)
    victim = d / "left_002.png"
    if damage == "truncated":
        victim.write_bytes(victim.read_bytes()[:40])
    elif damage == "fifo":
        victim.unlink()
        os.mkfifo(victim)
    else:
        victim.write_text("not a picture\n")
    _bad(tmp_path, capfd, ["--left", str(d / "left_*.png"), "--right", str(d / "right_*.png"), "--board", BOARD],
         words)


def test_out_in_a_missing_directory(board_dir, tmp_path, capfd):
    rc = main(["rig", "--left", str(board_dir / "left_*.png"), "--right", str(board_dir / "right_*.png"),
               "--board", BOARD, "--out", str(tmp_path / "nowhere" / "rig.yaml")])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("handeye rig: error: ") and "nowhere" in err[-1]
    assert not (tmp_path / "nowhere").exists()


def test_patterns_pair_in_natural_order(tmp_path):
    from irhandeye.cmd_rig import expand_pattern

    for k in (10, 2, 1):
        (tmp_path / f"left{k}.jpg").write_bytes(b"")
    (tmp_path / "left_x.jpg").write_bytes(b"")
    (tmp_path / "left3.jpg").mkdir()
    names = [p.rsplit("/", 1)[1] for p in expand_pattern(str(tmp_path / "left%d.jpg"), "--left")]
    assert names == ["left1.jpg", "left2.jpg", "left10.jpg"]
    names = [p.rsplit("/", 1)[1] for p in expand_pattern(str(tmp_path / "left*.jpg"), "--left")]
    assert names == ["left1.jpg", "left2.jpg", "left10.jpg", "left_x.jpg"]
