"""``handeye robot-sim`` in a subprocess, read back by a plain ur_rtde client in another one."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rtde_harness import free_loopback_host

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-b")

CLIENT = textwrap.dedent(
    """
    import json, sys, time
    import rtde_receive
    r = rtde_receive.RTDEReceiveInterface(sys.argv[1], 125, ["timestamp", "actual_TCP_pose"])
    out, last = [], None
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        t = r.getTimestamp()
        if t != last:
            pose = r.getActualTCPPose()
            if r.getTimestamp() == t:  # pose and timestamp from the same package
                out.append([t] + list(pose))
                last = t
        time.sleep(0.001)
    r.disconnect()
    sys.stderr.write(json.dumps(out) + "\\n")
    """
)


def write_csv(path, n=400, t0=50.0, rate=125.0):
    rng = np.random.default_rng(7)
    t = t0 + np.arange(n) / rate
    xyz = np.array([0.4, -0.2, 0.3]) + np.cumsum(rng.normal(0, 1e-4, (n, 3)), axis=0)
    rv = np.array([0.1, 3.0, -0.2]) + np.cumsum(rng.normal(0, 1e-3, (n, 3)), axis=0)
    rows = np.hstack([t[:, None], xyz, rv])
    with open(path, "w") as f:
        f.write("t,x,y,z,rx,ry,rz\n")
        for r in rows:
            f.write(",".join(repr(float(v)) for v in r) + "\n")
    return rows


def start_sim(args):
    proc = subprocess.Popen([sys.executable, "-m", "irhandeye", "robot-sim", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()  # "robot-sim: serving ..." once it listens
    return proc, line


def served(args, host, seconds):
    """(robot-sim's first line, the (n, 7) samples t, pose a plain ur_rtde client reads for ``seconds``)."""
    proc, line = start_sim(args)
    try:
        client = subprocess.run([sys.executable, "-c", CLIENT, host, str(seconds)], capture_output=True, text=True,
                                timeout=30)
        got = np.array(json.loads(client.stderr.strip().splitlines()[-1]))
    finally:
        proc.terminate()
        proc.wait(5)
    return line, got


def test_robot_sim_is_read_back_by_a_plain_rtde_client(tmp_path):
    csv = tmp_path / "robot.csv"
    rows = write_csv(csv)
    host = free_loopback_host()
    line, got = served(["--trajectory", str(csv), "--host", host, "--rate", "125", "--duration", "30", "--quiet"],
                       host, 1.5)
    assert f"serving 400 poses from {csv}" in line and f"on {host}:30004" in line
    assert len(got) > 50
    assert np.all(np.diff(got[:, 0]) > 0)
    # Every sample is a CSV row: same timestamp, same pose vector.
    k = np.searchsorted(rows[:, 0], got[:, 0])
    np.testing.assert_array_equal(rows[k, 0], got[:, 0])
    assert np.abs(rows[k, 1:] - got[:, 1:]).max() <= 1e-9
    # The stream starts at the CSV's first row when the client starts it (the
    # server has been up for a while by then): the first rows seen are early ones.
    assert k[0] < 60


def test_robot_sim_loop_keeps_timestamps_increasing(tmp_path):
    csv = tmp_path / "robot.csv"
    rows = write_csv(csv, n=40)  # 0.32 s: the client sees several loops
    host = free_loopback_host()
    _, got = served(["--trajectory", str(csv), "--host", host, "--loop", "--duration", "30", "--quiet"], host, 1.0)
    assert np.all(np.diff(got[:, 0]) > 0)
    period = rows[-1, 0] - rows[0, 0] + 1 / 125.0
    cycle = np.floor((got[:, 0] - rows[0, 0]) / period + 1e-9)
    assert cycle.max() >= 2
    k = np.rint((got[:, 0] - cycle * period - rows[0, 0]) * 125.0).astype(int)
    assert np.abs(rows[k, 1:] - got[:, 1:]).max() <= 1e-9


@pytest.mark.parametrize(
    "args, match",
    [
        (["--trajectory", "missing.csv"], "missing.csv"),
        (["--generate", "5", "--rate", "-1"], "--rate"),
    ],
)
def test_robot_sim_errors_are_one_line(tmp_path, args, match):
    proc = subprocess.run([sys.executable, "-m", "irhandeye", "robot-sim", *args, "--host", free_loopback_host()],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0] and "Traceback" not in proc.stderr


def test_robot_sim_address_in_use_is_one_line(tmp_path):
    host = free_loopback_host()
    first, _ = start_sim(["--generate", "10", "--host", host, "--duration", "20", "--quiet"])
    try:
        second = subprocess.run([sys.executable, "-m", "irhandeye", "robot-sim", "--generate", "10", "--host", host],
                                capture_output=True, text=True, timeout=60)
    finally:
        first.terminate()
        first.wait(5)
    assert second.returncode == 2
    assert second.stderr.strip() == (f"handeye robot-sim: error: RTDE server: cannot listen on {host}:30004: "
                                     "Address already in use")


@pytest.mark.parametrize(
    "args, match",
    [
        (["--generate", "1e12"], "--generate: expected a duration in (0, 8000] s at --rate 125"),
        (["--generate", "inf"], "--generate"),
        (["--generate", "nan"], "--generate"),
        (["--generate", "5", "--rate", "1e7"], "--rate: expected a controller rate in (0, 1000] Hz"),
        (["--generate", "5", "--rate", "inf"], "--rate"),
        (["--generate", "5", "--rate", "nan"], "--rate"),
        (["--generate", "5", "--duration", "nan"], "--duration: expected seconds in (0, 1e+06]"),
        (["--generate", "5", "--duration", "inf"], "--duration"),
        (["--generate", "5", "--duration", "1e300"], "--duration"),
        (["--generate", "5", "--duration", "-1"], "--duration"),
        (["--generate", "5", "--port", "70000"], "--port"),
        (["--generate", "5", "--hold", "0.5"], "--hold: only with --trajectory"),
        (["--trajectory", "fixtures/stopgo-raw/robot.csv", "--hold", "0"], "--hold: expected seconds in (0, 8000]"),
        (["--trajectory", "fixtures/stopgo-raw/robot.csv", "--hold", "nan"], "--hold"),
        (["--trajectory", "fixtures/stopgo-raw/robot.csv", "--hold", "1e9"], "--hold"),
        (["--trajectory", "fixtures/stopgo-raw/robot.csv", "--hold", "0.5", "--resample"],
         "--hold: not with --resample"),
    ],
)
def test_robot_sim_absurd_values_are_one_line_exit_2(args, match, capsys):
    """Absurd sizes and non-numbers: one line naming the option, exit 2, before anything is allocated
    or served (1e12 s at 125 Hz would be 1.25e14 poses: a MemoryError before)."""
    from irhandeye.cli import main

    assert main(["robot-sim", *args, "--host", free_loopback_host(), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and "Traceback" not in err[0], err


def test_served_trajectory_sizes_are_bounded(tmp_path):
    """The library refuses too many rows too (generated, or a CSV resampled at a high rate)."""
    from irhandeye.calib.errors import HandeyeError
    from irhandeye.robot.rtde_server import MAX_ROWS, ServedTrajectory, ServerConfig

    with pytest.raises(HandeyeError, match="at most 1000000 poses"):
        ServedTrajectory.generated(1e12, 125.0)
    with pytest.raises(HandeyeError, match="rate"):
        ServedTrajectory.generated(5.0, 1e7)
    with pytest.raises(HandeyeError, match="rate"):
        ServerConfig(rate=float("nan"))
    csv = tmp_path / "robot.csv"
    write_csv(csv, n=3, t0=0.0, rate=1e-4)  # 2e4 s of log
    with pytest.raises(HandeyeError, match=f"more than the {MAX_ROWS} served"):
        ServedTrajectory.from_csv(csv, rate=125.0)
    assert len(ServedTrajectory.generated(MAX_ROWS / 125.0 / 100, 125.0)) == MAX_ROWS // 100


def test_robot_sim_hold_serves_each_station_still_for_the_hold():
    """--hold: the stop-and-go log's poses, each served unchanged for hold x rate ticks (1 s at the first),
    read back over the real ur_rtde client; between two stations the arm moves (a pose of neither)."""
    from pathlib import Path

    robot_csv = Path(__file__).resolve().parents[2] / "fixtures" / "stopgo-raw" / "robot.csv"
    rows = np.loadtxt(robot_csv, delimiter=",", skiprows=1)[:, 1:7]
    host = free_loopback_host()
    line, got = served(["--trajectory", str(robot_csv), "--hold", "0.2", "--rate", "125", "--host", host,
                        "--duration", "30", "--quiet"], host, 1.8)
    assert "holding each station" in line, line
    # ticks from t0 = 100 s at 125 Hz: 125 at station 0, 8 moving (0.06 s: 7.5 ticks, rounded to even),
    # 25 at station 1, 8 moving, 25 at station 2
    tick = np.rint((got[:, 0] - 100.0) * 125.0).astype(int)
    for k, (first, last) in enumerate(((0, 124), (133, 157), (166, 190))):
        at = (tick >= first) & (tick <= last)
        assert at.sum() > 5, (k, tick.min(), tick.max())
        np.testing.assert_array_equal(got[at, 1:], np.repeat(rows[k:k + 1], at.sum(), axis=0))
    moving = got[(tick > 124) & (tick < 133), 1:4]
    assert len(moving) and np.all(np.linalg.norm(moving - rows[0, :3], axis=1) > 1e-6)
    assert np.all(np.linalg.norm(moving - rows[1, :3], axis=1) > 1e-6)
