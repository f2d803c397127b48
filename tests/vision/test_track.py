"""track_session over a rendered session with damaged frames, and the track CSV."""

import csv

import cv2
import numpy as np
import pytest

from irhandeye.calib.transforms import pose_vector_to_matrix, rotation_error_deg
from irhandeye.vision.session import load_session
from irhandeye.formats.track_csv import write_track_csv
from irhandeye.vision.track import read_frame_image, track_session


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    from irhandeye.cli import main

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
    from irhandeye.formats.truth_csv import read_truth_frames_csv

    s = load_session(session_dir)
    lines = []
    progress = []
    log = track_session(s, warn=lines.append, progress=lambda d, n, r: progress.append((d, n)))
    assert log.frames_skipped == 0 and not lines
    assert progress[-1] == (8, 8)
    t_true, truth = read_truth_frames_csv(session_dir / "truth_frames.csv")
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
    from irhandeye.vision.track import TrackRow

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
    from irhandeye.formats.track_csv import read_poses_csv

    log = read_poses_csv(p)
    assert len(log.t) == 1 and np.allclose(log.cam2marker[0], T, atol=1e-8)
    assert log.covariance is None  # a file without the covariance columns


def test_track_csv_covariance_columns_round_trip(tmp_path):
    from irhandeye.formats.track_csv import COVARIANCE_COLUMNS, read_poses_csv
    from irhandeye.vision.track import TrackRow

    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    C = A @ A.T * 1e-2
    T = pose_vector_to_matrix([0.1, -0.2, 0.9, 0.3, -0.1, 2.0])
    rows = [TrackRow(0.5, True, T, 2e-4, covariance=C), TrackRow(1.0, False, None, float("nan"), "3 points"),
            TrackRow(1.5, True, T, 2e-4)]
    p = write_track_csv(tmp_path / "poses.csv", rows)
    got = list(csv.reader(open(p)))
    assert got[0][9:] == list(COVARIANCE_COLUMNS) and len(COVARIANCE_COLUMNS) == 21
    assert got[0][9] == "cov_00" and got[0][14] == "cov_05" and got[0][15] == "cov_11" and got[0][-1] == "cov_55"
    assert float(got[1][9 + 1]) == pytest.approx(C[0, 1], rel=1e-5)  # upper triangle, row by row
    assert float(got[1][9 + 6]) == pytest.approx(C[1, 1], rel=1e-5)
    assert got[2][9:] == [""] * 21 and got[3][9:] == [""] * 21
    log = read_poses_csv(p)
    assert log.covariance.shape == (2, 6, 6)
    np.testing.assert_allclose(log.covariance[0], C, rtol=1e-5, atol=0)
    assert np.isnan(log.covariance[1]).all()  # a pose without one


def _png_with_header(width, height, depth=8):
    """A valid PNG (CRCs right) whose header announces width x height, with one tiny IDAT."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, depth, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(1000)))
            + chunk(b"IEND", b""))


def test_parallel_decoding_gives_the_rows_of_one_thread_in_order(session_dir):
    s = load_session(session_dir)
    one = track_session(s, jobs=1)
    for jobs in (2, 3):
        many = track_session(s, jobs=jobs)
        assert [r.t for r in many.rows] == [r.t for r in one.rows] == [f.t for f in s.frames]
        for a, b in zip(one.rows, many.rows):
            assert a.ok == b.ok and (not a.ok or np.array_equal(a.cam2marker, b.cam2marker))


def test_read_ahead_is_bounded(session_dir):
    """The decoders run at most 2 x jobs pairs ahead of the caller."""
    from irhandeye.vision.track import read_frame_pairs

    frames = load_session(session_dir).frames
    seen = []

    class Spy(list):
        def __iter__(self):
            for f in frames:
                seen.append(f.t)
                yield f

    got = []
    for f, left, right, err in read_frame_pairs(Spy(), jobs=2):
        got.append(f.t)
        assert len(seen) <= len(got) + 4
    assert got == [f.t for f in frames]


def test_huge_png_header_is_refused_before_decoding(session_dir, tmp_path):
    """A valid PNG announcing 2^31 pixels, and one far larger than the rig's images: skipped,
    counted, one line each, and OpenCV never asked to decode them."""
    import shutil

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    frames = load_session(s).frames
    frames[2].left.write_bytes(_png_with_header(65536, 32768))
    frames[4].right.write_bytes(_png_with_header(7520, 5820))
    lines = []
    log = track_session(load_session(s), warn=lines.append)
    assert log.frames_skipped == 2 and len(lines) == 2
    assert "65536x32768" in lines[0] and "expected 752x582" in lines[0]
    assert "got 7520x5820" in lines[1]
    with pytest.raises(ValueError, match="expected at most 1073741824 pixels"):
        read_frame_image(frames[2].left)  # without a rig size: the absolute bound


def test_a_fifo_among_the_images_is_skipped_not_waited_on(session_dir, tmp_path):
    import os
    import shutil
    import threading

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    frames = load_session(s).frames
    frames[3].left.unlink()
    os.mkfifo(frames[3].left)
    (tmp_path / "dir.png").mkdir()
    result = {}
    th = threading.Thread(target=lambda: result.update(log=track_session(load_session(s), warn=lambda _: None)),
                          daemon=True)
    th.start()
    th.join(timeout=120)
    assert not th.is_alive(), "track_session blocked on a FIFO"
    log = result["log"]
    assert log.frames_skipped == 1 and "not a regular file (a FIFO)" in log.warnings[0]
    with pytest.raises(ValueError, match="not a regular file \\(a directory\\)"):
        read_frame_image(tmp_path / "dir.png")


def test_jpeg_data_in_a_png_file_is_named_and_skipped(session_dir, tmp_path):
    """The session format's images are PNG; JPEG is lossy (it moves the blob centres): skipped
    with a line that says what the file holds."""
    p = tmp_path / "x.png"
    ok, buf = cv2.imencode(".jpg", np.full((582, 752), 9, np.uint8))
    p.write_bytes(buf.tobytes())
    with pytest.raises(ValueError, match="JPEG data, expected a PNG"):
        read_frame_image(p)
    ok, buf = cv2.imencode(".bmp", np.full((582, 752), 9, np.uint8))
    p.write_bytes(buf.tobytes())
    with pytest.raises(ValueError, match="not a PNG"):
        read_frame_image(p)


def test_libpng_lines_do_not_reach_stderr(session_dir, tmp_path):
    """A PNG whose compressed data is damaged (CRCs right): libpng prints "libpng error: ..."
    on file descriptor 2 by itself; `handeye track` says it once, in its own warning line."""
    import shutil
    import struct
    import subprocess
    import sys
    import zlib

    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    frames = load_session(s).frames

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    bad = bytearray(zlib.compress(bytes(582 * 753)))
    bad[5:15] = b"\xff" * 10
    frames[1].left.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 752, 582, 8, 0, 0, 0, 0))
                               + chunk(b"IDAT", bytes(bad)) + chunk(b"IEND", b""))
    proc = subprocess.run([sys.executable, "-m", "irhandeye", "track", str(s), "--out", str(tmp_path / "p.csv"),
                           "--quiet", "--backend", "numpy"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert not any(line.startswith("libpng") for line in lines), lines
    assert sum("skipped" in line and "unreadable image" in line for line in lines) == 1
    assert not any("Warning" in line for line in lines), lines
