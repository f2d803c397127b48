"""handeye record: camera sources, the stop-and-go and continuous loops, and the command end to end."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handeye.live import LoopConfig, RobotFeed, StereoCameras, StopFlag, capture_frames, open_camera


def _write_sequence(tmp_path, n, dtype):
    rng = np.random.default_rng(3)
    hi = 256 if dtype == np.uint8 else 65536
    imgs = [rng.integers(0, hi, (24, 32), dtype=dtype) for _ in range(n)]
    for i, a in enumerate(imgs):
        assert cv2.imwrite(str(tmp_path / f"{i:06d}_left.png"), a)
        assert cv2.imwrite(str(tmp_path / f"{i:06d}_right.png"), a[::-1].copy())
    return imgs


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_image_sequence_is_read_unchanged(tmp_path, dtype):
    """OpenCV's CAP_IMAGES hands back 8- and 16-bit PNGs bit for bit, in order."""
    imgs = _write_sequence(tmp_path, 4, dtype)
    with StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png")) as cams:
        for a in imgs:
            left, right, _ = cams.read()
            assert left.dtype == dtype and right.dtype == dtype
            np.testing.assert_array_equal(left, a)
            np.testing.assert_array_equal(right, a[::-1])
        assert cams.read() is None


def test_unopenable_camera_is_an_oserror(tmp_path):
    with pytest.raises(OSError, match="left camera"):
        open_camera(str(tmp_path / "none_%06d.png"), "left camera")


@dataclass(frozen=True)
class _Sample:
    t: float
    gripper2base: np.ndarray
    moving: bool | None = None
    ok: bool = True
    reason: str = ""


def _stations(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
        T[:3, 3] = rng.normal(size=3) * 0.2
        out.append(T)
    return out


class _ScriptedRobot:
    """A robot on the wall clock: holds each station for `hold` s, moves linearly for `move` s."""

    def __init__(self, stations, hold, move, rate=200.0):
        self.stations, self.hold, self.move, self.rate = stations, hold, move, rate
        self.t0 = time.monotonic()
        self.closed = False

    def pose(self, t):
        period = self.hold + self.move
        k = int(t // period)
        if k >= len(self.stations) - 1:
            return self.stations[-1]
        u = t - k * period
        if u < self.hold:
            return self.stations[k]
        w = (u - self.hold) / self.move
        a, b = self.stations[k], self.stations[k + 1]
        T = np.eye(4)
        T[:3, 3] = (1 - w) * a[:3, 3] + w * b[:3, 3]
        r = Rotation.from_matrix(a[:3, :3]) * Rotation.from_rotvec(
            w * (Rotation.from_matrix(a[:3, :3]).inv() * Rotation.from_matrix(b[:3, :3])).as_rotvec())
        T[:3, :3] = r.as_matrix()
        return T

    def read(self, timeout=None):
        time.sleep(1.0 / self.rate)
        t = round((time.monotonic() - self.t0) * self.rate) / self.rate
        return _Sample(t, self.pose(t))

    def close(self):
        self.closed = True


def test_stopgo_takes_one_frame_per_station_with_its_pose(tmp_path):
    n = 5
    _write_sequence(tmp_path, n + 3, np.uint8)
    stations = _stations(n)
    robot = _ScriptedRobot(stations, hold=0.35, move=0.15)
    feed = RobotFeed(robot)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    cfg = LoopConfig(mode="stopgo", still_time=0.15, max_frames=n)
    try:
        frames = list(capture_frames(feed, cams, cfg, StopFlag()))
    finally:
        feed.close()
        cams.close()
    assert robot.closed
    assert [f.index for f in frames] == list(range(n))
    for f, T in zip(frames, stations):
        np.testing.assert_allclose(f.gripper2base, T, atol=1e-12)  # the still pose, not a blend
        assert len(f.robot_rows) == 1 and f.robot_rows[0][0] == f.t
    assert all(b.t > a.t for a, b in zip(frames, frames[1:]))


def test_continuous_brackets_each_frame_with_robot_rows(tmp_path):
    _write_sequence(tmp_path, 12, np.uint8)
    stations = _stations(3, seed=1)
    robot = _ScriptedRobot(stations, hold=0.05, move=0.5)
    feed = RobotFeed(robot)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    cfg = LoopConfig(mode="continuous", rate=20.0, max_frames=10)
    try:
        frames = list(capture_frames(feed, cams, cfg, StopFlag()))
    finally:
        feed.close()
        cams.close()
    assert len(frames) == 10
    logged = []
    for f in frames:
        logged += [t for t, _ in f.robot_rows]
        assert logged and logged[-1] >= f.t  # a robot row after the frame is on disk before it
        assert min(logged) <= f.t
        # the frame's pose is the scripted pose at the frame's robot time (interpolated)
        T = robot.pose(f.t)
        assert np.linalg.norm(f.gripper2base[:3, 3] - T[:3, 3]) < 0.01 * 0.5
    assert logged == sorted(logged)


def test_stop_flag_ends_the_loop(tmp_path):
    _write_sequence(tmp_path, 3, np.uint8)
    robot = _ScriptedRobot(_stations(2), hold=0.1, move=10.0)  # moves forever after the first
    feed = RobotFeed(robot)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    stop = StopFlag()
    threading.Timer(0.6, stop.set, args=("test stop",)).start()
    try:
        frames = list(capture_frames(feed, cams, LoopConfig(still_time=0.05), stop))
    finally:
        feed.close()
        cams.close()
    assert len(frames) == 1 and stop.reason == "test stop"
