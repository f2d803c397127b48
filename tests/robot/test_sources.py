import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.formats.robot_csv import write_robot_csv
from irhandeye.robot.base import EndOfStream, MotionDetector, RobotSample
from irhandeye.robot.sim_source import SimSource
from irhandeye.robot.sources import open_source


def make_csv(path, n=20, rate=50.0, t0=3.0):
    t = t0 + np.arange(n) / rate
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(np.outer(np.linspace(0, 0.5, n), [0, 0, 1])).as_matrix()
    T[:, :3, 3] = np.outer(np.linspace(0, 0.1, n), [1, 0, 0])
    write_robot_csv(path, t, T)
    return t, T


def test_sim_replays_every_row_as_fast_as_asked(tmp_path):
    t, T = make_csv(tmp_path / "robot.csv")
    with open_source(f"sim://{tmp_path / 'robot.csv'}?speed=inf") as src:
        got = [src.read() for _ in range(len(t))]
        with pytest.raises(EndOfStream, match="end of the robot log"):
            src.read()
    assert isinstance(got[0], RobotSample)
    np.testing.assert_array_equal([s.t for s in got], t)
    np.testing.assert_allclose(np.stack([s.gripper2base for s in got]), T, atol=1e-14)
    assert got[0].moving is None and got[-1].moving is True


def test_sim_real_time_returns_the_newest_due_row(tmp_path):
    t, _ = make_csv(tmp_path / "robot.csv", n=50, rate=100.0)  # 0.49 s of log
    with open_source(f"sim://{tmp_path / 'robot.csv'}?speed=2") as src:
        first = src.read()
        t0 = time.monotonic()
        time.sleep(0.1)  # 0.2 s of log time at speed 2
        s = src.read()
        elapsed_log = (time.monotonic() - t0) * 2
    assert first.t == t[0]
    # The row returned is due (not from the future) and skips the rows passed meanwhile.
    assert t[0] + 0.2 - 1e-9 <= s.t <= t[0] + elapsed_log + 0.02
    assert s.t in t


def test_sim_loop_shifts_time(tmp_path):
    t, T = make_csv(tmp_path / "robot.csv", n=5, rate=10.0)
    src = SimSource(tmp_path / "robot.csv", speed=math.inf, loop=True)
    got = [src.read() for _ in range(12)]
    period = t[-1] - t[0] + 0.1
    assert np.all(np.diff([s.t for s in got]) > 0)
    np.testing.assert_allclose(got[5].t, t[0] + period)
    np.testing.assert_allclose(got[11].gripper2base, T[1], atol=1e-14)


def test_sim_timeout_is_bounded(tmp_path):
    make_csv(tmp_path / "robot.csv", n=3, rate=0.5)  # rows 2 s apart
    with open_source(f"sim://{tmp_path / 'robot.csv'}", timeout=0.3) as src:
        src.read()
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="no robot sample within 0.3 s"):
            src.read()
        assert time.monotonic() - t0 <= 0.3 + 0.75


@pytest.mark.parametrize(
    "url, match",
    [
        ("robot.csv", "expected ur://HOST"),
        ("ftp://x/robot.csv", "unknown scheme 'ftp'"),
        ("sim://", "missing path"),
        ("sim://nope/robot.csv", "not found"),
        ("sim://robot.csv?speed=fast", "speed must be a number"),
        ("sim://robot.csv?rate=2", "unknown option 'rate'"),
        ("serial://", "missing port"),
    ],
)
def test_bad_urls_name_the_url(url, match):
    with pytest.raises(ValueError, match=match):
        open_source(url)


def test_sim_bad_speed(tmp_path):
    make_csv(tmp_path / "robot.csv")
    with pytest.raises(ValueError, match="speed must be > 0"):
        open_source(f"sim://{tmp_path / 'robot.csv'}?speed=0")


def test_motion_detector_thresholds():
    det = MotionDetector(window=0.1, speed=0.002, angular_speed=math.radians(0.2))
    still = np.eye(4)
    assert det.update(0.0, still) is None  # nothing old enough to compare with
    for k in range(1, 13):
        noisy = still.copy()
        noisy[:3, 3] = 1e-5 * (-1) ** k  # 0.01 mm jitter of a standing arm
        state = det.update(0.01 * k, noisy)
    assert state is False
    moved = still.copy()
    moved[0, 3] = 0.001  # 1 mm in 0.06-0.1 s: >= 10 mm/s
    assert det.update(0.13, moved) is True
    det2 = MotionDetector()
    det2.update(0.0, still)
    turned = np.eye(4)
    turned[:3, :3] = Rotation.from_euler("z", 0.1, degrees=True).as_matrix()  # 0.1 deg in 0.06 s
    assert det2.update(0.06, turned) is True


def test_motion_detector_bridges_a_late_sample_but_not_a_long_gap():
    det = MotionDetector(window=0.1, max_age=1.0)
    det.update(0.0, np.eye(4))
    moved = np.eye(4)
    moved[0, 3] = 0.01  # 10 mm in 0.3 s: 33 mm/s
    assert det.update(0.3, moved) is True
    det2 = MotionDetector(window=0.1, max_age=1.0)
    det2.update(0.0, np.eye(4))
    assert det2.update(5.0, moved) is None  # too old to say anything about now
