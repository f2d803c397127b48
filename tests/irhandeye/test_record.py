"""handeye record: camera sources, the stop-and-go and continuous loops, and the command end to end."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.cameras import DamagedFrame, StereoCameras, open_camera
from irhandeye.capture import LoopConfig, StopFlag, capture_frames
from irhandeye.robot_feed import RobotFeed

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-a")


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
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    robot = _ScriptedRobot(stations, hold=0.5, move=0.15)  # its clock starts now: cameras open first
    feed = RobotFeed(robot)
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


def test_a_feed_opened_unstarted_reads_nothing_until_the_capture_starts(tmp_path):
    """record opens the robot before writing the session's files: a sim:// log's clock must not run meanwhile."""
    from irhandeye.robot.sim_source import SimSource

    _write_sequence(tmp_path, 3, np.uint8)
    log = tmp_path / "robot.csv"
    log.write_text("t,x,y,z,rx,ry,rz\n" + "".join(f"{10 + 0.01 * k:.2f},0.4,0.1,0.3,0,0,0.5\n" for k in range(300)))
    source = SimSource(log, speed=1.0)
    feed = RobotFeed(source, start=False)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    try:
        time.sleep(0.3)  # the session's files being written
        assert feed.samples_seen == 0 and source._start is None  # the log's clock has not started
        cfg = LoopConfig(mode="stopgo", still_time=0.05, max_frames=1)
        t_start = time.monotonic()
        frames = list(capture_frames(feed, cams, cfg, StopFlag()))
    finally:
        feed.close()
        cams.close()
    assert len(frames) == 1
    # the frame's robot time is counted from the capture's start, not from the feed's opening (+0.3 s)
    elapsed = time.monotonic() - t_start
    assert 10.0 + 0.05 <= frames[0].t <= 10.0 + elapsed + 0.02


def test_continuous_brackets_each_frame_with_robot_rows(tmp_path):
    _write_sequence(tmp_path, 12, np.uint8)
    stations = _stations(3, seed=1)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    robot = _ScriptedRobot(stations, hold=0.05, move=2.0)  # about 0.15 m/s
    feed = RobotFeed(robot)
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
        # the frame's pose is the scripted pose at the frame's robot time, interpolated between
        # samples 5 ms apart (more if the machine is loaded): a few mm at most at 0.15 m/s
        T = robot.pose(f.t)
        assert np.linalg.norm(f.gripper2base[:3, 3] - T[:3, 3]) < 0.005
    assert logged == sorted(logged)


def test_a_video_file_is_not_live_a_device_is(tmp_path):
    from irhandeye.cameras import _Capture

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    assert w.isOpened()
    for k in range(3):
        w.write(np.full((24, 32, 3), 40 * k, np.uint8))
    w.release()
    cams = StereoCameras(str(video), str(video))
    try:
        assert cams.live is False and cams.read() is not None  # a file: its frames wait to be read
    finally:
        cams.close()
    assert _Capture(cv2.VideoCapture(), "0").live is True  # a device index
    assert _Capture(cv2.VideoCapture(), "rtsp://192.0.2.1/stream").live is True  # a stream


@pytest.mark.parametrize("live, hold_up, said", [(True, 0.4, 1), (True, 0.0, 0), (False, 0.4, 0)])
def test_continuous_says_when_a_slow_consumer_holds_up_live_cameras(tmp_path, live, hold_up, said):
    """A write (or tracking) that holds a frame 0.4 s at 20 Hz: a device's kept frames would then be stamped late."""
    _write_sequence(tmp_path, 8, np.uint8)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    assert cams.live is False  # an image sequence: every image is read when asked
    cams.live = live  # as a device would be
    robot = _ScriptedRobot(_stations(3, seed=1), hold=0.05, move=2.0)
    feed = RobotFeed(robot)
    lines = []
    try:
        for f in capture_frames(feed, cams, LoopConfig(mode="continuous", rate=20.0, max_frames=6), StopFlag(),
                                progress=lines.append):
            if f.index == 2:
                time.sleep(hold_up)
    finally:
        feed.close()
        cams.close()
    held = [line for line in lines if "held up" in line]
    assert len(held) == said, lines
    if said:
        assert "after frame 3" in held[0] and "--no-fsync" in held[0] and "stamped late" in held[0]


def test_stop_flag_ends_the_loop(tmp_path):
    _write_sequence(tmp_path, 3, np.uint8)
    cams = StereoCameras(str(tmp_path / "%06d_left.png"), str(tmp_path / "%06d_right.png"))
    robot = _ScriptedRobot(_stations(2), hold=0.4, move=10.0)  # moves for ever after the first
    feed = RobotFeed(robot)
    stop = StopFlag()
    threading.Timer(1.0, stop.set, args=("test stop",)).start()
    try:
        frames = list(capture_frames(feed, cams, LoopConfig(still_time=0.05), stop))
    finally:
        feed.close()
        cams.close()
    assert len(frames) == 1 and stop.reason == "test stop"


# ---------------------------------------------------------------------------
# end to end: the RTDE emulator + VideoCapture over a fixture -> record -> replay
# ---------------------------------------------------------------------------
import contextlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import yaml  # noqa: E402

from irhandeye.robot.rtde_server import ServerConfig  # noqa: E402
from rtde_harness import GatedRTDEServer, RTDEServerProcess, StationGate, free_loopback_host  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RATE = 125.0


def _gated_trajectory(fixture: Path):
    """The fixture's stations as a hold trajectory, and a :class:`StationGate` that holds each station
    until the recorder took it (the short holds are the least a station lasts)."""
    from irhandeye.robot.rtde_server import hold_trajectory

    t, rows = hold_trajectory(fixture / "robot.csv", rate=RATE, first_hold=0.3, hold=0.3)
    vec = np.loadtxt(fixture / "robot.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:7]
    return t, rows, StationGate(rows, vec)


def _run_record(argv, gate: StationGate, cwd: Path, timeout: float = 120.0):
    """Run ``handeye record`` with its progress lines handed to ``gate``; (exit code, stdout, stderr)."""
    out = cwd / "record.stdout"
    with out.open("w") as fout:
        proc = subprocess.Popen(argv, stdout=fout, stderr=subprocess.PIPE, text=True, cwd=cwd)
        err: list[str] = []

        def pump():
            for line in proc.stderr:
                err.append(line)
                gate.said(line)

        th = threading.Thread(target=pump, daemon=True)
        th.start()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            err.append(f"(the test: killed after {timeout:g} s)\n")
        finally:
            proc.kill()
            proc.wait()
            th.join(5.0)
    return proc.returncode, out.read_text(), "".join(err)


def test_hold_trajectory_holds_each_station_exactly():
    from irhandeye.robot.rtde_server import hold_trajectory

    fixture = ROOT / "fixtures" / "stopgo-raw"
    vec = np.loadtxt(fixture / "robot.csv", delimiter=",", skiprows=1)[:, 1:7]
    t, rows = hold_trajectory(fixture / "robot.csv", rate=100.0, first_hold=0.5, hold=0.2, move=0.05)
    assert np.allclose(np.diff(t), 0.01)
    assert len(rows) == 50 + 49 * 20 + 49 * 5  # holds of 50, then 20 rows, and 5-row moves
    np.testing.assert_array_equal(rows[:50], np.repeat(vec[:1], 50, axis=0))
    np.testing.assert_array_equal(rows[55:75], np.repeat(vec[1:2], 20, axis=0))
    np.testing.assert_array_equal(rows[-20:], np.repeat(vec[-1:], 20, axis=0))
    mid = rows[52, :3]  # halfway through the first move
    np.testing.assert_allclose(mid, 0.5 * (vec[0, :3] + vec[1, :3]), atol=1e-12)


def _record_argv(session: Path, fixture: Path, host: str, max_frames: int):
    return [sys.executable, "-m", "irhandeye", "record", str(session), "--robot", f"ur://{host}",
            "--left", str(fixture / "frames" / "%06d_left.png"),
            "--right", str(fixture / "frames" / "%06d_right.png"),
            "--rig", str(fixture / "rig.yaml"), "--marker", str(fixture / "marker.yaml"),
            "--mode", "stopgo", "--still-time", "0.05", "--max-frames", str(max_frames)]


def _replay_errors(session: Path, fixture: Path, out: Path):
    """``handeye replay`` of a recorded session (in this process: the recording is what runs in real
    time); (rotation deg, translation mm) of its X against the truth."""
    from irhandeye.cli import main

    assert main(["replay", str(session), "--out", str(out), "--quiet"]) == 0
    return _x_errors(out, fixture)


def _x_errors(result: Path, fixture: Path):
    X = np.array(json.loads(result.read_text())["cam2gripper"])
    X_true = np.array(yaml.safe_load((fixture / "truth.yaml").read_text())["cam2gripper"])
    dR = Rotation.from_matrix(X[:3, :3]) * Rotation.from_matrix(X_true[:3, :3]).inv()
    return float(np.degrees(dR.magnitude())), float(1000.0 * np.linalg.norm(X[:3, 3] - X_true[:3, 3]))


def _check_recorded(session: Path, fixture: Path, n: int):
    """The recorded frames are the fixture's images in order, with the fixture's robot poses."""
    rec_frames = (session / "frames.csv").read_text().strip().splitlines()[1:]
    assert len(rec_frames) == n
    fix_rows = np.loadtxt(fixture / "robot.csv", delimiter=",", skiprows=1)[:, 1:7]
    rec_rows = np.loadtxt(session / "robot.csv", delimiter=",", skiprows=1, ndmin=2)
    assert len(rec_rows) == n
    for k, line in enumerate(rec_frames):
        t, left, right = line.split(",")
        assert float(t) == rec_rows[k, 0]  # stop-and-go: the frame's own robot row
        np.testing.assert_allclose(rec_rows[k, 1:4], fix_rows[k, :3], atol=1e-12)
        R_rec = Rotation.from_rotvec(rec_rows[k, 4:7]).as_matrix()
        np.testing.assert_allclose(R_rec, Rotation.from_rotvec(fix_rows[k, 3:]).as_matrix(), atol=1e-12)
        got = cv2.imread(str(session / left), cv2.IMREAD_UNCHANGED)
        want = cv2.imread(str(fixture / "frames" / f"{k:06d}_left.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(got, want)


@pytest.fixture
def emulator():
    """The RTDE emulator serving a fixture's stations, each held until the recorder took it
    (:class:`rtde_harness.GatedRTDEServer`); ``handeye robot-sim`` itself is tested in test_cli_robot_sim."""
    with contextlib.ExitStack() as servers:

        def start(fixture: Path) -> tuple[str, StationGate]:
            """Serve the fixture's stations; returns the (free loopback) host once it listens, and the gate."""
            t, rows, gate = _gated_trajectory(fixture)
            host = free_loopback_host()
            servers.enter_context(GatedRTDEServer(t, rows, gate, ServerConfig(host=host, rate=RATE)))
            return host, gate

        yield start


def test_record_over_rtde_emulator_then_replay_gives_the_fixture_X(tmp_path, emulator):
    fixture = ROOT / "fixtures" / "approach-35"
    n = 12  # of its 35 stations: X to a few hundredths of a degree already
    host, gate = emulator(fixture)
    session = tmp_path / "rec"
    rc, out, err = _run_record(_record_argv(session, fixture, host, n), gate, tmp_path)
    assert rc == 0, err
    assert f"recorded {n} frames" in out
    _check_recorded(session, fixture, n)
    rot, trans = _replay_errors(session, fixture, tmp_path / "result.json")
    print(f"record -> replay: {rot:.4f} deg, {trans:.3f} mm")
    assert rot < 0.1 and trans < 1.5


def test_record_killed_mid_run_replays(tmp_path, emulator):
    fixture = ROOT / "fixtures" / "stopgo-raw"
    host, gate = emulator(fixture)
    session = tmp_path / "rec"
    proc = subprocess.Popen(_record_argv(session, fixture, host, 50), stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True, cwd=tmp_path)
    done = 0
    try:
        deadline = time.monotonic() + 90
        while done < 10 and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            gate.said(line)
            if line.startswith("record: frame "):
                done = int(line.split()[2])
        time.sleep(0.15)  # somewhere inside the next station
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert done >= 10
    n = len((session / "frames.csv").read_text().strip().splitlines()) - 1
    assert done - 2 <= n <= done + 1  # at most the frames the writer thread had queued are lost
    _check_recorded(session, fixture, n)
    rot, trans = _replay_errors(session, fixture, tmp_path / "result.json")
    print(f"killed after {n} frames -> replay: {rot:.4f} deg, {trans:.3f} mm")
    assert rot < 0.1 and trans < 1.5


@pytest.mark.parametrize("robot, words", [
    ("ur://127.0.0.99", ["127.0.0.99"]),
    ("sim://no/such/robot.csv", ["robot.csv"]),
    ("ftp://x", ["ftp://x", "ur, serial or sim"]),
])
def test_record_bad_robot_is_one_line_exit_2(tmp_path, robot, words):
    fixture = ROOT / "fixtures" / "approach-35"
    argv = _record_argv(tmp_path / "s", fixture, "unused", 5)
    argv[argv.index("--robot") + 1] = robot
    argv += ["--timeout", "1"]
    t0 = time.monotonic()
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr and all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "s").exists()  # nothing recorded
    assert time.monotonic() - t0 < 30


def test_record_bad_rig_is_one_line_exit_2(tmp_path):
    fixture = ROOT / "fixtures" / "approach-35"
    rig = tmp_path / "rig.yaml"
    rig.write_text("%YAML:1.0\n---\nimage_width: 752\nimage_height: 582\n")
    argv = _record_argv(tmp_path / "s", fixture, "127.0.0.98", 5)
    argv[argv.index("--rig") + 1] = str(rig)
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "rig.yaml" in lines[0] and "K1" in lines[0], p.stderr


def test_record_over_a_serial_controller_then_replay(tmp_path):
    """A controller streaming stamped poses on a pseudo-terminal, read through pyserial by handeye record."""
    import tty

    fixture = ROOT / "fixtures" / "stopgo-raw"
    n = 10
    t, rows, gate = _gated_trajectory(fixture)
    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    stop = threading.Event()

    def controller():
        # one line per tick on the controller's clock; the arm holds each station until the recorder
        # took it (a blocked write, while the recorder starts, holds it too)
        tick = 0
        while not stop.is_set():
            x, y, z, a, b, c = (float(v) for v in rows[gate.advance(1 if tick else 0)])
            stamp = float(t[0]) + tick / RATE
            line = f"P {stamp!r} {x * 1000!r} {y * 1000!r} {z * 1000!r} {a!r} {b!r} {c!r}\n"
            try:
                os.write(master, line.encode())
            except OSError:
                return
            tick += 1
            time.sleep(1.0 / RATE)

    th = threading.Thread(target=controller, daemon=True)
    th.start()
    try:
        argv = _record_argv(tmp_path / "rec", fixture, "unused", n)
        argv[argv.index("--robot") + 1] = (f"serial://{port}?baud=115200&units=mm&angles=rad"
                                           "&rotation=rotvec&stamp=1")
        rc, _, err = _run_record(argv, gate, tmp_path)
    finally:
        stop.set()
        th.join(2)
        os.close(master)
        os.close(slave)
    assert rc == 0, err
    # millimetres through text: the recorded poses are the fixture's to 1e-12 m
    _check_recorded(tmp_path / "rec", fixture, n)
    rot, trans = _replay_errors(tmp_path / "rec", fixture, tmp_path / "result.json")
    print(f"serial record ({n} frames) -> replay: {rot:.4f} deg, {trans:.3f} mm")
    assert rot < 0.1 and trans < 1.5


def test_record_continuous_logs_the_served_robot_stream(tmp_path):
    """Continuous mode over the real ur_rtde client: the served samples between the first and the
    last frame are in robot.csv with their poses, and every frame lies inside the logged span."""
    from irhandeye.robot.rtde_server import ServedTrajectory, ServerConfig, smooth_path
    from irhandeye.robot.replay import read_robot_csv
    from irhandeye.vision.session import load_session

    fixture = ROOT / "fixtures" / "approach-35"
    served = ServedTrajectory.generated(duration=30.0, rate=RATE, t0=50.0)
    host = free_loopback_host()
    with RTDEServerProcess(served, ServerConfig(host=host, rate=RATE)):
        argv = _record_argv(tmp_path / "rec", fixture, host, 15)
        argv[argv.index("stopgo")] = "continuous"
        argv += ["--rate", "15"]
        p = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    session = load_session(tmp_path / "rec")
    log = read_robot_csv(session.robot_csv)
    t = log.track.t
    assert len(session.frames) == 15 and log.rows_skipped == 0
    # served samples, in order; URSource.read hands out only the newest, so a sample can be missed
    # while the recorder is busy, but never enough to open a gap the replay would refuse (0.5 s)
    steps = np.round(np.diff(t) * RATE)
    assert np.allclose(np.diff(t) * RATE, steps, atol=1e-6) and steps.min() >= 1
    assert np.diff(t).max() < 0.4 and np.mean(steps == 1) > 0.5  # ~0.1 s seen under full load
    np.testing.assert_allclose(
        np.array([[*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_rotvec()] for T in log.track.gripper2base]),
        smooth_path(t - 50.0), atol=1e-9)
    ft = np.array([f.t for f in session.frames])
    assert np.all(np.diff(ft) > 0)
    assert t[0] <= ft[0] and ft[-1] <= t[-1]  # each frame is bracketed by logged samples
    assert 0.5 / 15 < np.median(np.diff(ft)) < 2.0 / 15  # about the asked camera rate, robot clock


# ---------------------------------------------------------------------------
# bad input: absurd capture options, damaged images in a sequence
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("option, value, match", [
    ("--timeout", "inf", "--timeout: expected seconds in (0, 3600]"),
    ("--timeout", "1e300", "--timeout"),
    ("--timeout", "nan", "--timeout"),
    ("--timeout", "0", "--timeout"),
    ("--still-time", "inf", "--still-time: expected seconds the robot must stand still in (0, 60] s"),
    ("--still-tol-mm", "nan", "--still-tol-mm"),
    ("--still-tol-deg", "1e300", "--still-tol-deg"),
    ("--rate", "1e7", "--rate: expected frames per second in (0, 1000] Hz"),
    ("--camera-latency", "nan", "--camera-latency"),
    ("--camera-latency", "-0.1", "--camera-latency"),
    ("--discard", "1000000000", "--discard: expected a number of frames in [0, 100]"),
])
def test_record_absurd_capture_options_are_one_line_exit_2(tmp_path, capsys, option, value, match):
    """Named in one line, before the robot or the cameras are opened (--timeout inf used to record
    and then fail with an OverflowError, nan named the robot URL instead of the option)."""
    from irhandeye.cli import main

    fixture = ROOT / "fixtures" / "stopgo-raw"
    argv = _record_argv(tmp_path / "s", fixture, "unused", 5)[3:]  # without "python -m handeye"
    argv[argv.index("--robot") + 1] = f"sim://{fixture / 'robot.csv'}"
    assert main([*argv, option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err
    assert not (tmp_path / "s").exists()


def _damage(tmp_path, n=6):
    """n frames of the stop-and-go fixture as an image sequence: pair 2's left image truncated, pair 4's
    right image a FIFO (which must not block the reader)."""
    fixture = ROOT / "fixtures" / "stopgo-raw"
    d = tmp_path / "frames"
    d.mkdir()
    for k in range(n):
        for side in ("left", "right"):
            (d / f"{k:06d}_{side}.png").write_bytes((fixture / "frames" / f"{k:06d}_{side}.png").read_bytes())
    (d / "000002_left.png").write_bytes((d / "000002_left.png").read_bytes()[:3000])
    (d / "000004_right.png").unlink()
    os.mkfifo(d / "000004_right.png")
    return fixture, d


def test_damaged_images_are_skipped_counted_and_named(tmp_path):
    _, d = _damage(tmp_path)
    with StereoCameras(str(d / "%06d_left.png"), str(d / "%06d_right.png")) as cams:
        got, damaged = [], []
        while True:
            try:
                pair = cams.read()
            except DamagedFrame as exc:
                damaged.append(exc)
                continue
            if pair is None:
                break
            got.append(pair)
        assert len(got) == 4 and cams.frames_read == 4 and cams.frames_damaged == 2
        assert [e.index for e in damaged] == [2, 4]
        assert "left camera: " + str(d / "000002_left.png") + ": not a decodable image" in str(damaged[0])
        assert "right camera: " + str(d / "000004_right.png") + ": not a regular file (a FIFO)" in str(damaged[1])
        assert cams.end_reason.startswith(f"left camera: no image {d / '000006_left.png'}")
    want = [cv2.imread(str(d / f"{k:06d}_left.png"), cv2.IMREAD_UNCHANGED) for k in (0, 1, 3, 5)]
    for (left, _, _), w in zip(got, want):
        np.testing.assert_array_equal(left, w)


def test_cameras_that_only_give_damaged_frames_end(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for k in range(15):
        for side in ("left", "right"):
            (d / f"{k:06d}_{side}.png").write_bytes(b"not an image")
    with StereoCameras(str(d / "%06d_left.png"), str(d / "%06d_right.png")) as cams:
        for _ in range(10):
            with pytest.raises(DamagedFrame):
                cams.read()
        assert cams.read() is None and "10 damaged frames in a row" in cams.end_reason


def test_record_goes_on_past_damaged_images_and_says_why_it_ended(tmp_path, capsys):
    """A damaged image costs its station's frame; the next station gets the next image, the closing
    line says which camera ended where and how many frames were skipped."""
    from irhandeye.cli import main
    from rtde_harness import write_hold_trajectory

    fixture, d = _damage(tmp_path)
    traj = tmp_path / "hold.csv"
    write_hold_trajectory(fixture / "robot.csv", traj, first_hold=1.2, hold=1.0)  # at speed 2: 0.5 s each
    argv = _record_argv(tmp_path / "rec", fixture, "unused", 50)[3:]
    argv[argv.index("--robot") + 1] = f"sim://{traj}?speed=2"
    argv[argv.index("--left") + 1] = str(d / "%06d_left.png")
    argv[argv.index("--right") + 1] = str(d / "%06d_right.png")
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert (f"recorded 4 frames and 4 robot rows to {tmp_path / 'rec'} (cameras ended: left camera: no image "
            f"{d / '000006_left.png'}") in out and "after 4 frames; 2 damaged frames skipped)" in out
    assert f"damaged frame skipped (camera frame 3): left camera: {d / '000002_left.png'}: not a decodable" in err
    assert f"damaged frame skipped (camera frame 5): right camera: {d / '000004_right.png'}: not a regular file (a FIFO)" in err
    rec = np.loadtxt(tmp_path / "rec" / "robot.csv", delimiter=",", skiprows=1, ndmin=2)
    fix = np.loadtxt(fixture / "robot.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(rec[:, 1:4], fix[[0, 1, 3, 5], 1:4], atol=1e-12)  # stations 2 and 4 lost


def test_record_checks_the_session_directory_before_opening_anything(tmp_path, capsys):
    """A session directory that is not empty (or a file) is refused at once, not after the robot has
    been waited for (nothing answers at this address: that would take --timeout)."""
    from irhandeye.cli import main

    fixture = ROOT / "fixtures" / "stopgo-raw"
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    (tmp_path / "afile").write_text("mine")
    for session, match in ((tmp_path / "full", "exists and is not empty"), (tmp_path / "afile", "not a directory")):
        argv = _record_argv(session, fixture, "127.0.0.96", 5)[3:] + ["--timeout", "30"]
        t0 = time.monotonic()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(session) in err[0] and match in err[0], err
        assert time.monotonic() - t0 < 10
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine" and (tmp_path / "afile").read_text() == "mine"


def test_camera_settings_are_parsed_in_the_order_they_are_applied():
    from irhandeye.cameras import parse_camera_settings

    got = parse_camera_settings(["exposure=-6", "fourcc=MJPG", "gain=0", "AUTO_EXPOSURE=1", "gain=2"])
    assert [n for n, _ in got] == ["fourcc", "exposure", "gain", "auto_exposure"]  # the mode first
    assert dict(got)["fourcc"] == cv2.VideoWriter_fourcc(*"MJPG") and dict(got)["gain"] == 2.0
    for bad, why in (("exposure", "NAME=VALUE"), ("=3", "NAME=VALUE"), ("shutter=3", "unknown setting 'shutter'"),
                     ("gain=high", "expected a number"), ("gain=nan", "expected a number"),
                     ("fourcc=MJPEG", "four-character")):
        with pytest.raises(HandeyeError, match=why):
            parse_camera_settings([bad])


def test_a_setting_the_backend_does_not_take_is_said(tmp_path):
    """A video file's backend takes no exposure and no size: each setting is a line, read back from OpenCV."""
    from irhandeye.cameras import apply_settings

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for k in range(3):
        w.write(np.full((24, 32, 3), 40 * k, np.uint8))
    w.release()
    cap = cv2.VideoCapture(str(video))
    try:
        notes = apply_settings(cap, [("width", 64.0), ("exposure", -6.0)], "left camera 0")
    finally:
        cap.release()
    assert len(notes) == 2, notes
    assert notes[0].startswith("left camera 0: width=64 not taken by the backend")
    assert "exposure=-6" in notes[1]


def test_camera_settings_on_an_image_sequence_are_refused(tmp_path):
    _write_sequence(tmp_path, 2, np.uint8)
    pattern = str(tmp_path / "%06d_left.png")
    with pytest.raises(HandeyeError, match=r"--camera-set: left camera .* is an image sequence"):
        StereoCameras(pattern, pattern, settings=[("exposure", -6.0)])
    cams = StereoCameras(pattern, pattern, size=(10, 10))  # the rig's size is not asked of a sequence
    try:
        assert cams.notes == [] and cams.read()[0].shape == (24, 32)
    finally:
        cams.close()


# ---------------------------------------------------------------------------
# live cameras: a real MJPEG stream over HTTP, read by OpenCV's FFmpeg backend
# ---------------------------------------------------------------------------
from mjpeg_stream import MJPEGStream, frame_number  # noqa: E402


def _stream_cameras(stream, **kw):
    cams = StereoCameras(stream.url, stream.url, **kw)
    assert cams.live and cams.grabbing
    return cams


def test_live_pairs_are_stamped_when_grabbed_not_when_a_held_up_loop_reads_them():
    """A consumer that holds the loop 0.6 s at 20 frames/s: the next pair is the newest, stamped
    when it came (not a frame of the backend's buffer stamped 0.6 s late)."""
    stream = MJPEGStream(fps=20.0)
    try:
        cams = _stream_cameras(stream)
        try:
            time.sleep(0.5)  # what the backend buffered while opening is drained
            got, k = [], int((time.monotonic() - stream.start) * 20.0)
            for i in range(8):
                left, right, received = cams.read()
                k = frame_number(left, k)
                # a pair: the newest of each connection, the same slot or the next (two free-running threads)
                assert abs(frame_number(right, k) - k) <= 1
                got.append((k, received))
                if i == 3:
                    time.sleep(0.6)
        finally:
            cams.close()
    finally:
        stream.close()
    late = [received - stream.sent[k] for k, received in got]
    assert max(late) < 0.1, late  # a frame period or two: grab and decode
    ks = [k for k, _ in got]
    assert ks == sorted(set(ks)) and ks[4] - ks[3] >= 10, ks  # the frames of the hold-up are not used


def test_a_live_stop_and_go_capture_takes_a_pair_grabbed_after_it_was_asked():
    stream = MJPEGStream(fps=20.0)
    try:
        cams = _stream_cameras(stream, discard=1)
        try:
            time.sleep(0.3)
            cams.read()
            time.sleep(0.3)  # pairs pile up meanwhile: none of them is taken
            asked = time.monotonic()
            left, _, received = cams.read(flush=True)
        finally:
            cams.close()
    finally:
        stream.close()
    k = frame_number(left, int((received - stream.start) * 20.0))
    assert received > asked and stream.sent[k] > asked  # sent after the call, and one more discarded
    assert 0.04 < received - asked < 0.3


def test_a_live_stream_that_ends_ends_the_cameras():
    stream = MJPEGStream(fps=40.0, frames=int(40 * 0.8))
    try:
        cams = _stream_cameras(stream)
        try:
            n = 0
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and cams.read() is not None:
                n += 1
            assert cams.read() is None
        finally:
            cams.close()
    finally:
        stream.close()
    assert n >= 1 and "no frame" in cams.end_reason and stream.url in cams.end_reason, cams.end_reason
