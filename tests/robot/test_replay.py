import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.formats.robot_csv import write_robot_csv
from irhandeye.robot.replay import RobotLog, read_robot_csv
from irhandeye.robot.track import PoseTrack


def ur_to_matrix(row):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(row[3:]).as_matrix()
    T[:3, 3] = row[:3]
    return T


def test_reads_rows_and_skips_damaged_ones(tmp_path):
    rows = [
        [0.0, 0.4, -0.1, 0.3, 0.1, 2.0, -0.5],
        [0.008, 0.41, -0.1, 0.3, 0.1, 2.01, -0.5],
        [0.016, 0.42, -0.11, 0.31, 0.12, 2.0, -0.49],
    ]
    text = (
        "t,x,y,z,rx,ry,rz\n"
        + ",".join(map(repr, rows[0])) + "\n"
        + "0.004,0.4,abc,0.3,0.1,2.0,-0.5\n"       # not a number
        + "0.005,0.4,0.1,0.3,0.1,2.0\n"            # wrong width
        + ",".join(map(repr, rows[1])) + "\n"
        + "0.010,0.4,nan,0.3,0.1,2.0,-0.5\n"       # not finite
        + "0.001,0.4,0.1,0.3,0.1,2.0,-0.5\n"       # back in time
        + "\n"                                      # blank: ignored
        + ",".join(map(repr, rows[2])) + "\n"
    )
    path = tmp_path / "robot.csv"
    path.write_text(text)
    seen = []
    log = read_robot_csv(path, warn=seen.append)
    assert isinstance(log, RobotLog) and isinstance(log.track, PoseTrack)
    assert log.rows_read == 3 and log.rows_skipped == 4
    assert len(log.warnings) == 4 and list(log.warnings) == seen
    assert [w.split(": ")[1] for w in seen] == ["line 3", "line 4", "line 6", "line 7"]
    assert all(str(path) in w for w in seen)
    np.testing.assert_array_equal(log.track.t, [r[0] for r in rows])
    for k, r in enumerate(rows):
        np.testing.assert_allclose(log.track.gripper2base[k], ur_to_matrix(np.array(r[1:])), atol=1e-15)


def test_default_warning_goes_to_stderr(tmp_path, capsys):
    path = tmp_path / "robot.csv"
    path.write_text("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n1,x,0,0,0,0,0\n2,0,0,0,0,0,0\n")
    log = read_robot_csv(path)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "line 3" in err[0]
    assert log.rows_skipped == 1 and len(log.track) == 2


def test_extra_columns_are_allowed(tmp_path):
    path = tmp_path / "robot.csv"
    path.write_text("t,x,y,z,rx,ry,rz,robot_mode\n0,1,2,3,0,0,0,7\n1,1,2,4,0,0,0.5,7\n")
    log = read_robot_csv(path, max_gap=2.0)
    np.testing.assert_allclose(log.track.pose_at(0.5)[:3, 3], [1, 2, 3.5], atol=1e-15)
    np.testing.assert_allclose(
        log.track.pose_at(0.5)[:3, :3], Rotation.from_rotvec([0, 0, 0.25]).as_matrix(), atol=1e-15
    )


@pytest.mark.parametrize(
    "text, match",
    [
        ("time,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n", "expected header t,x,y,z,rx,ry,rz, got time,x"),
        ("t,x,y,z,rz,ry,rx\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n", "expected header"),
        ("", "expected header.*empty"),
        ("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n", "at least 2 usable"),
        ("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n1,0,0,0,0,0\n", "at least 2 usable"),
    ],
)
def test_damaged_files_raise_one_line(tmp_path, text, match):
    path = tmp_path / "robot.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_robot_csv(path, warn=lambda line: None)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope" / "robot.csv"
    with pytest.raises((ValueError, OSError), match="robot.csv"):
        read_robot_csv(path)


def test_write_then_read_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 10, 50))
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = Rotation.random(50, random_state=4).as_matrix()
    T[:, :3, 3] = rng.uniform(-1, 1, (50, 3))
    path = write_robot_csv(tmp_path / "robot.csv", t, T)
    log = read_robot_csv(path)
    np.testing.assert_array_equal(log.track.t, t)
    np.testing.assert_allclose(log.track.gripper2base, T, atol=1e-14)


def test_absurd_but_finite_rows_are_skipped_without_numpy_warnings(tmp_path):
    """x = 1e160, a rotation vector of 1e300 rad, t = 1e300: each row is skipped and named, the rest
    is used, and nothing downstream overflows (numpy warnings are errors here)."""
    import warnings

    good = [[k * 0.008, 0.4 + 0.001 * k, -0.1, 0.3, 0.1, 2.0, -0.5] for k in range(4)]
    bad = [
        "0.010,1e160,-0.1,0.3,0.1,2.0,-0.5",   # position beyond 1000 km
        "0.012,0.4,-0.1,0.3,1e300,2.0,-0.5",   # rotation vector of 1e300 rad
        "0.013,0.4,-0.1,0.3,0.1,-1e200,1e200",  # components whose squares overflow
        "1e300,0.4,-0.1,0.3,0.1,2.0,-0.5",      # t beyond 1e10 s
        "0.014,0.4,-0.1,0.3,30.0,20.0,-10.0",  # degrees written as radians
    ]
    lines = ["t,x,y,z,rx,ry,rz", ",".join(map(repr, good[0])), ",".join(map(repr, good[1])), *bad,
             ",".join(map(repr, good[2])), ",".join(map(repr, good[3]))]
    path = tmp_path / "robot.csv"
    path.write_text("\n".join(lines) + "\n")
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        log = read_robot_csv(path, warn=seen.append)
        poses = log.track.poses_at(np.linspace(0.0, 0.024, 7))[0]
    assert log.rows_read == 4 and log.rows_skipped == 5
    assert [w.split(": ")[1] for w in seen] == ["line 4", "line 5", "line 6", "line 7", "line 8"]
    assert "1e+160 m" in seen[0] and "1e+300 rad" in seen[1] and "4 pi" in seen[4] and "t=1e+300" in seen[3]
    np.testing.assert_allclose(log.pose_vectors, np.array(good)[:, 1:])
    assert np.all(np.isfinite(poses))


def test_a_log_in_nanoseconds_is_refused_naming_the_unit(tmp_path):
    # A ROS or logger export stamps in ns since 1970: every row is skipped, each one saying so, and the
    # error names the first row's reason.
    t0 = 1_700_000_000_000_000_000
    rows = [f"{t0 + k * 8_000_000},0.4,-0.1,0.3,0.1,2.0,-0.5" for k in range(5)]
    path = tmp_path / "robot.csv"
    path.write_text("t,x,y,z,rx,ry,rz\n" + "\n".join(rows) + "\n")
    seen = []
    with pytest.raises(ValueError) as err:
        read_robot_csv(path, warn=seen.append)
    assert len(seen) == 5 and all("nanoseconds? times must be seconds: divide by 1e9" in w for w in seen)
    msg = str(err.value)
    assert msg.startswith(f"{path}: expected at least 2 usable robot rows, got 0; the first skipped: line 2")
    assert "nanoseconds" in msg and "\n" not in msg
