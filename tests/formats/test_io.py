import json
import math
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.formats.track_csv import read_poses_csv


def write_poses(path, rows, header="t,ok,x,y,z,rx,ry,rz,residual_m"):
    with open(path, "w") as f:
        f.write(header + "\n")
        for r in rows:
            f.write(",".join(str(v) for v in r) + "\n")


def test_reads_poses_as_cam2marker_with_ur_rotation_vectors(tmp_path):
    p = tmp_path / "poses.csv"
    write_poses(p, [[0.0, 1, 0.1, 0.2, 0.3, 0.0, 0.0, math.pi / 2, 0.0004],
                    [0.5, 0, "", "", "", "", "", "", ""],
                    [1.0, 1, -0.1, 0.0, 0.5, 0.1, -0.2, 0.3, 0.0002]])
    log = read_poses_csv(p, warn=lambda s: None)
    assert log.t.tolist() == [0.0, 1.0] and log.rows_skipped == 0 and log.rows_without_marker == 1
    P0 = log.cam2marker[0]
    # 90 deg about z: the camera's x axis is the marker's y axis; its origin sits at (0.1, 0.2, 0.3).
    np.testing.assert_allclose(P0 @ [1, 0, 0, 1], [0.1, 1.2, 0.3, 1], atol=1e-12)
    np.testing.assert_allclose(log.cam2marker[1][:3, :3], Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(),
                               atol=1e-12)


def test_bad_rows_are_skipped_counted_and_named(tmp_path):
    p = tmp_path / "poses.csv"
    write_poses(p, [[0.0, 1, 0, 0, 0.5, 0, 0, 0, 0],
                    [1.0, 1, 0, "nan", 0.5, 0, 0, 0, 0],         # non-finite
                    [2.0, 1, 0, 0, 0.5, 0, 0],                   # short row
                    [3.0, 2, 0, 0, 0.5, 0, 0, 0, 0],             # ok must be 0/1
                    [2.5, 1, 0, 0, 0.5, 0, 0, 0, 0],             # fine (after the bad t=3.0 row)
                    [1.5, 1, 0, 0, 0.5, 0, 0, 0, 0],             # out of time order: a batch, sorted
                    [4.0, 1, 0, 0, "inf", 0, 0, 0, 0]])
    lines = []
    log = read_poses_csv(p, warn=lines.append)
    assert log.t.tolist() == [0.0, 1.5, 2.5] and log.lines.tolist() == [2, 7, 6]
    assert log.rows_skipped == 4 and len(lines) == 5 and list(log.warnings) == lines
    assert "line 3" in lines[0] and "finite" in lines[0] and str(p) in lines[0]
    assert "fields" in lines[1] and "ok" in lines[2] and "finite" in lines[3]
    assert "not in time order (from line 7): sorted by t" in lines[4]


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_poses_csv(tmp_path / "missing.csv")
    p = tmp_path / "p.csv"
    write_poses(p, [[0, 1, 0, 0, 0, 0, 0, 0]], header="t,x,y,z,rx,ry,rz,ok")
    with pytest.raises(ValueError, match=r"p.csv: expected header t,ok,x,y,z,rx,ry,rz"):
        read_poses_csv(p)
    p.write_text("")
    with pytest.raises(ValueError, match="empty file"):
        read_poses_csv(p)


# --------------------------------------------------------------------------- other pose layouts

from irhandeye.formats.matrix_text import read_matrix_text  # noqa: E402
from irhandeye.formats.pose_file import detect_pose_layout, read_pose_file  # noqa: E402
from irhandeye.formats.quaternion_csv import read_quaternion_csv  # noqa: E402
from irhandeye.formats.rows import MAX_ABS_TRANSLATION  # noqa: E402
from irhandeye.calib.synthetic import simulate_stream  # noqa: E402
from irhandeye.calib.transforms import matrix_to_pose_vector  # noqa: E402


def _poses(seed=3, n=6):
    s = simulate_stream(seed, n, rot_noise=0.0, trans_noise=0.0)
    return s.t, s.cam2marker


def test_quaternion_csv_any_column_order_is_the_same_poses(tmp_path):
    t, P = _poses()
    q = Rotation.from_matrix(P[:, :3, :3]).as_quat()             # SciPy: scalar-last, the file's order
    p = tmp_path / "q.csv"
    with open(p, "w") as f:
        f.write("qw, t ,z,qy,x,QX,y,qz,extra\n")
        for ti, Pi, qi in zip(t, P, q):
            x, y, z = Pi[:3, 3]
            f.write(",".join(repr(float(v)) for v in (qi[3], ti, z, qi[1], x, qi[0], y, qi[2])) + ",abc\n")
    assert detect_pose_layout(p) == "quaternion"
    got = read_pose_file(p, warn=lambda s: None)
    assert got.layout == "quaternion" and got.rows_skipped == 0 and got.lines.tolist() == list(range(2, 2 + len(t)))
    np.testing.assert_allclose(got.t, t)
    np.testing.assert_allclose(got.poses, P, atol=1e-12)


def test_quaternion_csv_scalar_last_is_pinned(tmp_path):
    # 90 deg about z written scalar-last: (0, 0, sin 45, cos 45); read scalar-first it would be another rotation
    p = tmp_path / "q.csv"
    c = math.sqrt(0.5)
    p.write_text(f"t,x,y,z,qx,qy,qz,qw\n0,1,2,3,0,0,{c},{c}\n")
    T = read_quaternion_csv(p).poses[0]
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [1, 3, 3, 1], atol=1e-12)


@pytest.mark.parametrize("style", ["tum", "eth-csv", "eth-header", "tum-header"])
def test_tum_and_eth_files_are_the_same_poses(tmp_path, style):
    # TUM's trajectory format (`timestamp tx ty tz qx qy qz qw`, '#' comments) and ETH hand_eye_calibration's
    # CSV (`t, x, y, z, q_x, q_y, q_z, q_w`, with or without that header): the poses that were written.
    t, P = _poses(seed=5, n=7)
    q = Rotation.from_matrix(P[:, :3, :3]).as_quat()
    sep = " " if style.startswith("tum") else ", "
    head = {"tum": "# timestamp tx ty tz qx qy qz qw", "eth-csv": "", "eth-header": "t, x, y, z, q_x, q_y, q_z, q_w",
            "tum-header": "timestamp tx ty tz qx qy qz qw"}[style]
    lines = [head] if head else []
    lines += [sep.join(repr(float(v)) for v in (ti, *Pi[:3, 3], *qi)) for ti, Pi, qi in zip(t, P, q)]
    p = tmp_path / "poses.txt"
    p.write_text("\n".join(lines) + "\n")
    if style == "tum-header":          # a header with spaces is not a CSV header: it is named, not guessed
        with pytest.raises(ValueError, match="lines of 8: t x y z qx qy qz qw"):
            read_pose_file(p)
        return
    got = read_pose_file(p, warn=lambda s: None)
    assert got.layout == ("quaternion" if style == "eth-header" else "tum") and got.rows_skipped == 0
    np.testing.assert_allclose(got.t, t)
    np.testing.assert_allclose(got.poses, P, atol=1e-12)


def test_tum_scalar_first_order_reads_the_poses_written(tmp_path):
    t, P = _poses(seed=6, n=5)
    q = Rotation.from_matrix(P[:, :3, :3]).as_quat()
    p = tmp_path / "euroc.txt"     # t x y z qw qx qy qz, as EuRoC and Eigen write quaternions
    p.write_text("".join(" ".join(repr(float(v)) for v in (ti, *Pi[:3, 3], qi[3], *qi[:3])) + "\n"
                         for ti, Pi, qi in zip(t, P, q)))
    got = read_pose_file(p, quaternion_order="wxyz")
    np.testing.assert_allclose(got.poses, P, atol=1e-12)
    assert not np.allclose(read_pose_file(p).poses, P, atol=1e-3)      # read scalar-last: other rotations
    with pytest.raises(ValueError, match="quaternion order"):
        read_pose_file(p, quaternion_order="zyxw")


def test_tum_damaged_rows_are_skipped_and_named(tmp_path):
    p = tmp_path / "traj.txt"
    p.write_text("# a comment\n"
                 "0 0 0 0.5 0 0 0 1\n"
                 "1 0 0 0.5 0 0 0 1.2\n"              # not a unit quaternion
                 "2 0 0 0.5 0 0 0\n"                  # 7 numbers
                 "\n"
                 "3 0 0 x 0 0 0 1\n"                  # not a number
                 "nan 0 0 0.5 0 0 0 1\n"              # t not finite
                 "5 0 0 0.5 0 0 0.7071068 0.7071068\n")
    warned = []
    got = read_pose_file(p, warn=warned.append)
    assert got.layout == "tum" and got.t.tolist() == [0.0, 5.0] and got.lines.tolist() == [2, 8]
    assert got.rows_skipped == 4 and len(warned) == 4
    assert "line 3" in warned[0] and "quaternion norm" in warned[0] and "line 4" in warned[1] and "got 7" in warned[1]
    assert "line 6" in warned[2] and "line 7" in warned[3] and "t:" in warned[3]
    np.testing.assert_allclose(got.poses[1][:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-6)   # 90 deg about z


def test_times_in_milli_micro_or_nanoseconds_are_named(tmp_path):
    from irhandeye.formats.rows import time_unit_hint
    assert time_unit_hint(1.7e9) == "" and time_unit_hint(5e10) == "" and time_unit_hint(1e25) == ""
    assert "milliseconds" in time_unit_hint(1.7e12) and "divide by 1e3" in time_unit_hint(-1.7e12)
    assert "microseconds" in time_unit_hint(1.7e15) and "nanoseconds" in time_unit_hint(1.7e18)
    p = tmp_path / "q.csv"
    p.write_text("t,x,y,z,qx,qy,qz,qw\n1700000000000,0,0,0.5,0,0,0,1\n1.5,0,0,0.5,0,0,0,1\n")
    warned = []
    got = read_quaternion_csv(p, warn=warned.append)
    assert got.t.tolist() == [1.5] and got.rows_skipped == 1
    assert "line 2" in warned[0] and "milliseconds? times must be seconds" in warned[0]
    p = tmp_path / "traj.txt"
    p.write_text("1700000000000000000 0 0 0.5 0 0 0 1\n")
    warned = []
    assert read_pose_file(p, warn=warned.append).t.size == 0 and "nanoseconds" in warned[0]


def test_quaternion_damaged_rows_and_duplicates(tmp_path):
    p = tmp_path / "q.csv"
    p.write_text("t,ok,x,y,z,qx,qy,qz,qw\n"
                 "0,1,0,0,0.5,0,0,0,1\n"
                 "1,1,0,0,0.5,0,0,0,1.2\n"            # not a unit quaternion
                 "2,1,0,0,0.5,0,0,0,1.005\n"          # within the tolerance: normalised
                 "2,1,0,0,0.7,0,0,0,1\n"              # duplicate t: the first is kept
                 "3,0,,,,,,,\n"                       # no pose
                 "4,1,2e6,0,0,0,0,0,1\n"              # absurd translation
                 "5,1,0,0,0.5,0,0,nan,1\n"            # non-finite
                 "6,1,0,0,0.5,0,0,0,1\n"
                 "6,1,0,0,0.5,0,0,0,1\n")             # duplicate again
    lines = []
    got = read_quaternion_csv(p, warn=lines.append)
    assert got.t.tolist() == [0.0, 2.0, 6.0]
    assert got.poses[1][2, 3] == 0.5
    assert (got.rows_skipped, got.rows_without_pose, got.rows_duplicate) == (3, 1, 2)
    assert len(lines) == 4 and str(p) in lines[0] and "line 3" in lines[0] and "quaternion norm 1.2" in lines[0]
    assert "line 7" in lines[1] and "absurd" in lines[1] and "line 8" in lines[2]
    assert "2 pose row(s)" in lines[3] and "5, 10" in lines[3]
    assert len(got.t) + got.rows_skipped + got.rows_without_pose + got.rows_duplicate == 9


def test_matrix_text_spaces_or_commas_line_k_is_station_k(tmp_path):
    t, P = _poses()
    p = tmp_path / "m.txt"
    rows = [" ".join(repr(float(v)) for v in Pi.ravel()) for Pi in P]
    rows[2] = ", ".join(f"{v:.6f}" for v in P[2].ravel())        # commas, rounded to 6 decimals
    rows[4] = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0"                    # 15 numbers: damaged, keeps its number
    p.write_text("\n".join(rows) + "\n")
    assert detect_pose_layout(p) == "matrix"
    lines = []
    got = read_pose_file(p, what="robot", warn=lines.append)
    assert got.layout == "matrix" and got.t.tolist() == [0.0, 1.0, 2.0, 3.0, 5.0]
    np.testing.assert_allclose(got.poses[[0, 1, 3, 4]], P[[0, 1, 3, 5]], atol=1e-12)
    np.testing.assert_allclose(got.poses[2], P[2], atol=2e-6)
    R = got.poses[2][:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)   # rounded rotation made exact
    assert len(lines) == 1 and "line 5" in lines[0] and "16 numbers" in lines[0] and "robot row" in lines[0]


def test_matrix_text_row_major_is_pinned(tmp_path):
    # translation is the 4th, 8th, 12th number of a row-major line; column-major would put it in the last row
    p = tmp_path / "m.txt"
    p.write_text("0 -1 0 0.1 1 0 0 0.2 0 0 1 0.3 0 0 0 1\n")
    T = read_matrix_text(p).poses[0]
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [0.1, 1.2, 0.3, 1], atol=1e-12)


def test_matrix_text_non_rigid_and_absurd_rows(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"
                 "2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"              # scaled: not a rotation
                 "-1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"             # a reflection
                 "1 0 0 0 0 1 0 0 0 0 1 0 0.5 0 0 1\n"            # last row not 0 0 0 1
                 f"1 0 0 {2 * MAX_ABS_TRANSLATION} 0 1 0 0 0 0 1 0 0 0 0 1\n"
                 "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n")
    lines = []
    got = read_matrix_text(p, warn=lines.append)
    assert got.t.tolist() == [0.0, 5.0] and got.rows_skipped == 4
    assert ["line 2" in lines[0], "line 3" in lines[1], "line 4" in lines[2], "line 5" in lines[3]] == [True] * 4
    assert "orthonormal" in lines[0] and "reflection" in lines[1] and "last row" in lines[2] and "absurd" in lines[3]


def test_track_csv_absurd_rows_and_duplicates(tmp_path):
    p = tmp_path / "poses.csv"
    write_poses(p, [[0.0, 1, 0, 0, 0.5, 0, 0, 0, 0],
                    [0.0, 1, 0, 0, 0.6, 0, 0, 0, 0],             # duplicate t
                    [1.0, 1, 0, 3e6, 0.5, 0, 0, 0, 0],           # absurd
                    [2.0, 1, 0, 0, 0.5, 0, 0, 0, 0]])
    lines = []
    got = read_pose_file(p, warn=lines.append)
    assert got.layout == "track" and got.t.tolist() == [0.0, 2.0] and got.poses[0][2, 3] == 0.5
    assert got.rows_skipped == 1 and got.rows_duplicate == 1 and got.lines.tolist() == [2, 5]
    assert "line 4" in lines[0] and "absurd" in lines[0] and "line(s) 3" in lines[1]


def test_layout_detection_and_one_line_errors(tmp_path):
    p = tmp_path / "f"
    p.write_text("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n")
    assert detect_pose_layout(p) == "robot"
    with pytest.raises(ValueError, match="swapped"):
        read_pose_file(p, what="pose")
    write_poses(p, [[0.0, 1, 0, 0, 0.5, 0, 0, 0, 0]])
    with pytest.raises(ValueError, match="swapped"):
        read_pose_file(p, what="robot")
    p.write_bytes(b"t,x,y,z,qx,qy,qz,qw\n0,1,2,3,0,0,0,\xff\n")
    with pytest.raises(ValueError, match=r"f: not UTF-8 text \(byte 0xff at offset 34\)") as e:
        read_pose_file(p)
    assert "\n" not in str(e.value)
    p.write_text("time,a,b\n1,2,3\n")
    with pytest.raises(ValueError, match=r"f: expected header t,ok,x,y,z,rx,ry,rz .* got header time,a,b"):
        read_pose_file(p)
    p.write_text("1 2 3 4 5 6 7 8 9 10 11 12\n")
    with pytest.raises(ValueError, match="got a line of 12 numbers"):
        detect_pose_layout(p)
    p.write_text("\n\n")
    with pytest.raises(ValueError, match="empty file"):
        read_pose_file(p)
    with pytest.raises(ValueError, match="not found"):
        read_pose_file(tmp_path / "missing")
    p.write_text("t,x,y,z,qx,qy,qw\n")
    with pytest.raises(ValueError, match="expected header t,x,y,z,rx,ry,rz .* in a robot file"):
        read_pose_file(p, what="robot")
    with pytest.raises(ValueError, match="expected header"):
        read_pose_file(p)


def test_absurd_but_finite_rows_are_skipped_not_fatal(tmp_path):
    # 1e160 used to overflow the norm (internal error); a rotation vector of 1e300 rad passed as a station
    p = tmp_path / "p.csv"
    p.write_text("t,ok,x,y,z,rx,ry,rz\n0,1,1e160,0,0,0,0,0\n1,1,0,0,0,1e300,0,0\n2,1,0.1,0,0,0.1,0,0\n")
    lines = []
    r = read_poses_csv(p, warn=lines.append)
    assert r.rows_skipped == 2 and len(r.t) == 1 and r.t[0] == 2.0
    assert "line 2" in lines[0] and "translation" in lines[0]
    assert "line 3" in lines[1] and "rotation vector" in lines[1]
