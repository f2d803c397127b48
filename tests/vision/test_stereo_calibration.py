"""Board detection and stereo calibration against rendered truth and against OpenCV's own plain recipe."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from irhandeye.calib.errors import HandeyeError
from irhandeye.vision.board import parse_board, render_board_pairs
from irhandeye.vision.render import default_rig
from irhandeye.vision.stereo_calibration import calibrate_stereo, coverage, detect_pairs, detect_view, orient_chessboard

BOARD = "chessboard:9x6:25"


#: one worker: the module's rendered fixture is built once, not once per worker
pytestmark = pytest.mark.xdist_group("stereo-calibration")

@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """16 rendered pairs of a 9x6 chessboard, 640x480, through the distorted default rig."""
    out = tmp_path_factory.mktemp("board")
    rig = default_rig(640, 480, distortion=True)
    return render_board_pairs(out, parse_board(BOARD), rig=rig, n_pairs=16, seed=3)


@pytest.fixture(scope="module")
def detected(pairs):
    return detect_pairs(pairs.left, pairs.right, pairs.board, workers=1)


def _truth_corners(pairs, k):
    T = pairs.board2left[k]
    return pairs.rig.project_raw(pairs.board.object_points @ T[:3, :3].T + T[:3, 3])


@pytest.mark.parametrize("spec, expected", [
    ("chessboard:9x6:25", (9, 6, 0.025)),
    ("CHESSBOARD:7 x 10:30.5", (7, 10, 0.0305)),
    ("charuco:8x6:30:22:DICT_5X5_100", (7, 5, 0.030)),
])
def test_parse_board(spec, expected):
    b = parse_board(spec)
    assert (*b.pattern_size, b.square_m) == pytest.approx(expected)
    assert parse_board(b.spec) == b


@pytest.mark.parametrize("spec, words", [
    ("chessboard:9x7:25", "180 degrees"),       # both odd: symmetric
    ("chessboard:8x6:25", "180 degrees"),       # both even: symmetric
    ("chessboard:9x6", "2 fields"),
    ("chessboard:9by6:25", "COLSxROWS"),
    ("chessboard:9x6:-3", "SQUARE_MM"),
    ("checker:9x6:25", "unknown kind"),
    ("charuco:8x6:30:32:DICT_5X5_100", "MARKER_MM must be smaller"),
    ("charuco:8x6:30:22:DICT_9X9_1", "not an OpenCV aruco dictionary"),
    ("charuco:20x20:30:22:DICT_4X4_50", "markers"),
])
def test_parse_board_refuses(spec, words):
    with pytest.raises(HandeyeError, match=words):
        parse_board(spec)


def test_detected_corners_run_in_board_order_in_both_views(pairs):
    """Whatever end the detector starts from, every view comes out in the board's order, at the truth."""
    for k in range(len(pairs.left)):
        truth = _truth_corners(pairs, k)
        for side in (0, 1):
            img = cv2.imread(str((pairs.left, pairs.right)[side][k]), cv2.IMREAD_GRAYSCALE)
            det = detect_view(img, pairs.board)
            assert det.found, det.reason
            err = np.linalg.norm(det.corners - truth[side], axis=1)
            assert err.max() < 0.3, (k, side, err.max())


def test_reversed_and_mirrored_views_come_out_right(pairs):
    """A view whose corners a detector gave from the far end (or mirrored) is put back in board order."""
    img = cv2.imread(str(pairs.right[2]), cv2.IMREAD_GRAYSCALE)
    truth = _truth_corners(pairs, 2)[1]
    det = detect_view(img, pairs.board)
    cols, rows = pairs.board.pattern_size
    grid = det.corners.reshape(rows, cols, 2)
    for variant in (det.corners[::-1], grid[:, ::-1].reshape(-1, 2), grid[::-1].reshape(-1, 2)):
        assert np.linalg.norm(variant - truth, axis=1).max() > 50  # as given: wrong
        fixed = orient_chessboard(img, variant, pairs.board)
        assert np.linalg.norm(fixed - truth, axis=1).max() < 0.3


def test_the_classic_detector_is_put_in_board_order(pairs):
    """findChessboardCorners (the fallback) reads boards from its own end: oriented, it lands on the truth."""
    for k in (0, 5):
        img = cv2.imread(str(pairs.left[k]), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(img, pairs.board.pattern_size)
        assert ok
        c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-3))
        fixed = orient_chessboard(img, c.reshape(-1, 2), pairs.board)
        assert np.linalg.norm(fixed - _truth_corners(pairs, k)[0], axis=1).max() < 0.3


def test_charuco_corners_carry_their_ids(tmp_path):
    board = parse_board("charuco:8x6:30:22:DICT_5X5_100")
    p = render_board_pairs(tmp_path, board, rig=default_rig(480, 360, distortion=True), n_pairs=2, seed=5)
    for k in range(2):
        truth = _truth_corners(p, k)
        for side in (0, 1):
            det = detect_view(cv2.imread(str((p.left, p.right)[side][k]), cv2.IMREAD_GRAYSCALE), board)
            assert det.found and len(det.ids) >= 12
            assert np.linalg.norm(det.corners - truth[side][det.ids], axis=1).max() < 0.5


def test_a_view_without_contrast_is_dropped_not_guessed(pairs):
    img = cv2.imread(str(pairs.left[0]), cv2.IMREAD_GRAYSCALE)
    det = detect_view(img, pairs.board)
    flat = np.full_like(img, 128)
    assert orient_chessboard(flat, det.corners, pairs.board) is None


def test_calibration_matches_the_true_rig(pairs, detected):
    cal = calibrate_stereo(*detected, pairs.board)
    rig = pairs.rig
    assert cal.n_used == 16 and cal.rms_px < 0.1
    for K, Kt in ((cal.K1, rig.K1), (cal.K2, rig.K2)):
        assert np.diag(K)[:2] == pytest.approx(np.diag(Kt)[:2], rel=2e-3)  # 1.6 px of 790
        assert np.abs(K[:2, 2] - Kt[:2, 2]).max() < 2.0
    # a swapped left/right gives T = -R^T T (x of the other sign); a corner order bug ruins everything
    assert np.abs(cal.T - rig.T).max() < 5e-4  # metres
    assert cal.baseline_m == pytest.approx(rig.baseline_m, rel=2e-3)
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R @ rig.R.T)[0]))
    assert angle < 0.1
    assert cal.epipolar_rms_px < 0.1


def test_against_opencv_plain_script(pairs, detected):
    """OpenCV's plain recipe (SB corners, calibrateCamera each, stereoCalibrate) on the same images."""
    obj = pairs.board.object_points.astype(np.float32)
    size = pairs.rig.image_size
    ol, pl, pr = [], [], []
    for a, b in zip(pairs.left, pairs.right):
        ok1, c1 = cv2.findChessboardCornersSB(cv2.imread(str(a), 0), pairs.board.pattern_size)
        ok2, c2 = cv2.findChessboardCornersSB(cv2.imread(str(b), 0), pairs.board.pattern_size)
        if ok1 and ok2:
            ol.append(obj), pl.append(c1), pr.append(c2)
    _, K1, D1, _, _ = cv2.calibrateCamera(ol, pl, size, None, None)
    _, K2, D2, _, _ = cv2.calibrateCamera(ol, pr, size, None, None)
    rms, K1, D1, K2, D2, R, T, _, _ = cv2.stereoCalibrate(ol, pl, pr, K1, D1, K2, D2, size)
    cal = calibrate_stereo(*detected, pairs.board)
    assert cal.n_used >= len(ol)
    assert cal.rms_px <= 1.05 * rms
    for K, Kr in ((cal.K1, K1), (cal.K2, K2)):
        assert np.diag(K)[:2] == pytest.approx(np.diag(Kr)[:2], rel=0.01)
    assert cal.baseline_m == pytest.approx(np.linalg.norm(T), rel=0.01)


def test_a_process_pool_detects_the_same(pairs, detected):
    dets, size = detect_pairs(pairs.left[:4], pairs.right[:4], pairs.board, workers=2)
    assert size == detected[1]
    for (a, b), (c, d) in zip(dets, detected[0][:4]):
        assert np.array_equal(a.corners, c.corners) and np.array_equal(b.corners, d.corners)


def test_a_process_pool_passes_on_bad_input(pairs, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_text("no image")
    with pytest.raises(HandeyeError, match="bad.png: not an image"):
        detect_pairs([*pairs.left[:2], bad], pairs.right[:3], pairs.board, workers=2)


def test_fewer_than_five_pairs_refused(pairs):
    dets, size = detect_pairs(pairs.left[:4], pairs.right[:4], pairs.board, workers=1)
    with pytest.raises(HandeyeError, match="4 of 4 pairs.*at least 5"):
        calibrate_stereo(dets, size, pairs.board)


def test_an_outlier_pair_is_dropped(pairs, detected):
    """A pair whose right corners are shifted by 1.5 px is dropped, the others kept."""
    from irhandeye.vision.stereo_calibration import ViewDetection

    dets, size = list(detected[0]), detected[1]
    rng = np.random.default_rng(1)
    bad = ViewDetection(dets[4][1].ids, dets[4][1].corners + rng.normal(0, 1.5, dets[4][1].corners.shape).astype(np.float32))
    dets[4] = (dets[4][0], bad)
    cal = calibrate_stereo(dets, size, pairs.board)
    assert [p.status for p in cal.pairs].count("dropped") == 1
    assert cal.pairs[4].status == "dropped" and "median" in cal.pairs[4].reason
    assert cal.n_used == 15 and cal.rms_px < 0.1


def test_coverage_names_the_empty_regions():
    size = (600, 300)
    left_half = [np.array([[10, 10], [290, 10], [290, 290], [10, 290]], float)]
    cov = coverage(left_half, size)
    assert cov.fraction == pytest.approx(280 * 280 / (600 * 300), abs=0.03)
    assert cov.uncovered == ("right third",)
    corner = [np.array([[0, 0], [200, 0], [200, 100], [0, 100]], float)]
    cov = coverage(corner, size)
    assert "right third" in cov.uncovered and "bottom third" in cov.uncovered and cov.warning
