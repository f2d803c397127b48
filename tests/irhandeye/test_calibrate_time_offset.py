"""calibrate live on a continuous run, the camera 30 ms late: the live time offset estimate settles.

The robot is a rendered continuous session's robot.csv replayed in real time (``sim://``); the two
cameras deliver that session's frames at their own times on the robot's clock, each 30 ms late (a frame
of robot time tau is released at tau + 0.03), and calibrate stamps a frame with the robot clock at its
arrival. So robot_t = frame_t - 0.03 plus the few milliseconds of the loop's own delays.
"""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import yaml

from irhandeye.cli import main

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
import pytest

pytestmark = pytest.mark.xdist_group("realtime-b")

LATE = 0.03


class _Clock:
    """The sim robot's clock and the frame the cameras show now (shared by both cameras)."""

    def __init__(self, source, frame_t):
        self.source = source
        self.frame_t = np.asarray(frame_t, dtype=float)
        self.k = -1

    def now(self) -> float | None:
        start = self.source._start  # set by the robot feed's first read
        return None if start is None else float(self.source._t[0]) + (time.monotonic() - start)

    def next_frame(self) -> int | None:
        """Wait for the next frame due (tau + LATE <= robot clock); skip the ones the loop missed."""
        while self.now() is None:
            time.sleep(0.005)
        due = self.frame_t + LATE
        k = max(self.k + 1, int(np.searchsorted(due, self.now(), side="right")) - 1)
        if k >= len(due):
            return None
        wait = due[k] - self.now()
        if wait > 0:
            time.sleep(wait)
        self.k = k
        return k


class _Camera:
    def __init__(self, opened, session, side, leader):
        self.opened, self.session, self.side, self.leader = opened, session, side, leader
        self.where = ""

    def grab(self) -> bool:
        clock = self.opened["clock"]  # the cameras are opened before the robot: looked up at the first grab
        k = clock.next_frame() if self.leader else clock.k
        if k is None or k < 0:
            return False
        self.where = str(self.session / "frames" / f"{k:06d}_{self.side}.png")
        return True

    def retrieve(self):
        return cv2.imread(self.where, cv2.IMREAD_UNCHANGED)

    def release(self):
        pass


def test_calibrate_live_settles_on_the_cameras_30_ms_late(tmp_path, monkeypatch, capsys):
    from irhandeye import cameras as handeye_cameras
    from irhandeye.robot import sources as robot_sources

    s = tmp_path / "s"
    assert main(["render", str(s), "--mode", "continuous", "--frames", "150", "--fps", "15", "--rectified",
                 "--seed", "43"]) == 0
    frame_t = np.loadtxt(s / "frames.csv", delimiter=",", skiprows=1, usecols=0)
    opened = {}
    real_open_source = robot_sources.open_source

    def open_source(url, **kw):
        opened["source"] = real_open_source(url, **kw)
        opened["clock"] = _Clock(opened["source"], frame_t)
        return opened["source"]

    def open_camera(src, name="camera"):
        side = src.split(":", 1)[1]
        return _Camera(opened, s, side, side == "left")

    monkeypatch.setattr(robot_sources, "open_source", open_source)
    monkeypatch.setattr(handeye_cameras, "open_camera", open_camera)

    out = tmp_path / "cal.json"
    code = main(["calibrate", "--out", str(out), "--robot", f"sim://{s / 'robot.csv'}", "--left", "fake:left",
                 "--right", "fake:right", "--rig", str(s / "rig.yaml"), "--marker", str(s / "marker.yaml"),
                 "--rectified", "--mode", "continuous", "--rate", "30", "--target-rotation-deg", "1e-6",
                 "--target-translation-mm", "1e-6"])
    err = capsys.readouterr().err
    assert code == 0, err
    res = json.loads(out.read_text())
    assert res["time_offset_source"] == "estimated", res.get("time_offset_reason")
    print(f"live offset {res['time_offset_s'] * 1e3:.3f} ms (std {res['time_offset_std_s'] * 1e3:.3f}), "
          f"{res['frames_used']} frames")
    assert abs(res["time_offset_s"] - LATE) < 0.002
    assert "time offset" in err and "paired again" in err
    X = np.array(yaml.safe_load((s / "truth.yaml").read_text())["cam2gripper"])
    assert 1e3 * np.linalg.norm(np.array(res["cam2gripper"])[:3, 3] - X[:3, 3]) < 2.0
