"""track_session over a rendered session with damaged frames, and the track CSV."""

import csv

import cv2
import numpy as np
import pytest

from calib.transforms import pose_vector_to_matrix, rotation_error_deg
from vision.session import load_session
from calib.io import write_track_csv
from vision.track import read_frame_image, track_session


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    from handeye.cli import main

    out = tmp_path_factory.mktemp("track") / "s"
    assert main(["render", str(out), "--frames", "8", "--seed", "2001", "--strays", "1"]) == 0
    return out


def _damage(s):
    """Break four frames in four ways; returns their times."""
    frames = load_session(s).frames
    frames[1].left.unlink()  # missing
    frames[2].right.write_bytes(b"\x89PNG\r\n\x1a\n garbage")  # unreadable
    cv2.imwrite(str(frames[3].left), np.zeros((100, 120), np.uint8))  # wrong size
    img = cv2.imread(str(frames[4].right), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(frames[4].right), img.astype(np.uint16) * 257)  # wrong bit depth for this session
    cv2.imwrite(str(frames[5].left), cv2.cvtColor(cv2.imread(str(frames[5].left)), cv2.COLOR_BGR2BGRA))  # RGBA
    return [frames[i].t for i in (1, 2, 3, 4, 5)]


def test_tracks_clean_session_against_truth(session_dir):
    from vision.render import read_truth_frames

    s = load_session(session_dir)
    lines = []
    progress = []
    log = track_session(s, warn=lines.append, progress=lambda d, n, r: progress.append((d, n)))
    assert log.frames_skipped == 0 and not lines
    assert progress[-1] == (8, 8)
    t_true, truth = read_truth_frames(session_dir / "truth_frames.csv")
    assert [r.t for r in log.rows] == list(t_true)
    ok = [r for r in log.rows if r.ok]
    assert len(ok) >= 7
    for r in ok:
        T = truth[list(t_true).index(r.t)]
        assert rotation_error_deg(r.cam2marker, T) < 0.1
        assert np.linalg.norm(r.cam2marker[:3, 3] - T[:3, 3]) < 1e-3


def test_damaged_frames_are_skipped_with_one_line_each(session_dir, tmp_path):
    import shutil

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    bad_t = _damage(s)
    lines = []
    log = track_session(load_session(s), warn=lines.append)
    assert log.frames_skipped == 5
    assert len(lines) == 5 and all("\n" not in line and "skipped" in line for line in lines)
    assert any("missing" in line for line in lines)
    assert any("unreadable" in line for line in lines)
    assert any("expected 752x582" in line for line in lines)
    assert sum("bit depth" in line or "single-channel" in line for line in lines) == 2
    assert sorted(r.t for r in log.rows) == sorted(set(f.t for f in load_session(s).frames) - set(bad_t))


def test_read_frame_image_checks_the_png_header(tmp_path):
    p = tmp_path / "x.png"
    cv2.imwrite(str(p), np.full((4, 5), 7, np.uint16))
    assert read_frame_image(p).dtype == np.uint16
    cv2.imwrite(str(p), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ValueError, match="single-channel"):
        read_frame_image(p)
    with pytest.raises(ValueError, match="missing image"):
        read_frame_image(tmp_path / "none.png")


def test_write_track_csv_format(tmp_path):
    from vision.track import TrackRow

    T = pose_vector_to_matrix([0.1, -0.2, 0.9, 0.3, -0.1, 2.0])
    rows = [TrackRow(0.5, True, T, 0.00021), TrackRow(1.0, False, None, float("nan"), "3 points")]
    p = write_track_csv(tmp_path / "poses.csv", rows)
    got = list(csv.reader(open(p)))
    assert got[0] == ["t", "ok", "x", "y", "z", "rx", "ry", "rz", "residual_m"]
    assert got[1][:2] == ["0.5", "1"]
    np.testing.assert_allclose([float(v) for v in got[1][2:8]], [0.1, -0.2, 0.9, 0.3, -0.1, 2.0], atol=1e-8)
    assert float(got[1][8]) == pytest.approx(0.00021)
    assert got[2] == ["1.0", "0", "", "", "", "", "", "", ""]
    # the calibrator's reader takes it
    from calib.io import read_poses_csv

    log = read_poses_csv(p)
    assert len(log.t) == 1 and np.allclose(log.cam2marker[0], T, atol=1e-8)
