"""The UR adapter through the real ur_rtde client against the RTDE emulator in another process."""

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rtde_harness import RTDEServerProcess, free_loopback_host

from irhandeye.robot.rtde_server import ServedTrajectory, ServerConfig
from irhandeye.robot.sources import open_source
from irhandeye.robot.ur import URSource

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-a")

# Wall-clock bounds below are correctness properties of the timeouts (a wait
# must end when its timeout says), with a margin for a loaded machine.
MARGIN = 0.75


def ur_matrix(vec):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(vec[3:]).as_matrix()
    T[:3, 3] = vec[:3]
    return T


def collect(src, seconds, timeout=2.0):
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out.append(src.read(timeout=timeout))
    return out


def check_against_trajectory(samples, traj, rate):
    ts = np.array([s.t for s in samples])
    assert np.all(np.diff(ts) > 0), "timestamps must be strictly increasing"
    rows = np.rint((ts - traj.t[0]) * rate).astype(int)
    np.testing.assert_allclose(traj.t[rows], ts, atol=1e-12)  # every timestamp is a served row
    worst = 0.0
    for s, k in zip(samples, rows):
        worst = max(worst, float(np.abs(s.gripper2base - ur_matrix(traj.tcp_pose[k])).max()))
    return worst


@pytest.mark.parametrize("rate", [125.0, 500.0])
def test_poses_and_timestamps_at_controller_rate(rate, capfd):
    host = free_loopback_host()
    traj = ServedTrajectory.generated(30.0, rate, t0=1000.0)
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=rate)):
        with open_source(f"ur://{host}?frequency={rate:g}", timeout=5.0) as src:
            samples = collect(src, 1.5)
    assert len(samples) > 0.25 * 1.5 * rate  # a loaded machine loses some, never most
    assert check_against_trajectory(samples, traj, rate) <= 1e-9
    assert all(s.ok and s.reason == "" for s in samples)
    assert samples[-1].moving is True  # the generated path never stops
    # ur_rtde prints to stdout; none of it reaches ours (results go there).
    assert capfd.readouterr().out == ""


def test_a_reader_away_from_a_500_hz_controller_gets_the_newest_sample_back(read_while_away):
    """An arm standing still at a station, served at 500 Hz: the samples queued while the reader was
    away (~250 in 0.5 s) are drained and counted, and only the newest becomes a sample, so each read
    ends and hands out a sample of the last moments. Before, each queued message went through the
    motion test, which for an arm at rest compared it with every sample of the last 0.1 s (about 9 ms
    at 500 Hz, 2-3 ms at 125 Hz; a controller sends one each 2 ms): a reader that fell behind never caught
    up, and read() did not return (a stop-and-go recording waited at a station for a minute)."""
    rate = 500.0
    host = free_loopback_host()
    n = int(60 * rate)
    pose = np.tile([0.4, -0.1, 0.3, 0.1, 2.9, -0.2], (n, 1))
    traj = ServedTrajectory.from_arrays(1000.0 + np.arange(n) / rate, pose)
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=rate)):
        with URSource(host, frequency=rate, timeout=5.0) as src:
            got = read_while_away(src)
            assert src.samples_received >= 0.5 * 2.5 * rate  # all were taken in, a loaded machine loses few
    ts = np.array([s.t for s in got])
    assert np.all(np.diff(ts) >= 0.3)  # each one newer by about the time away: no backlog handed out
    assert check_against_trajectory(got, traj, rate) <= 1e-9
    assert got[-1].moving is False  # the motion test, from the samples handed out: at rest


def test_protective_stop_samples_are_refused():
    host = free_loopback_host()
    rate = 125.0
    traj = ServedTrajectory.generated(30.0, rate, protective_stops=[(0.4, 0.9)])
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=rate)):
        with URSource(host, frequency=rate, timeout=5.0) as src:
            samples = []
            while not samples or samples[-1].t < 1.3:
                samples.append(src.read())
    stopped = [s for s in samples if 0.4 <= s.t < 0.9]
    normal = [s for s in samples if s.t < 0.4 - 1e-9 or s.t >= 0.9]
    assert stopped and normal
    assert all(not s.ok and "PROTECTIVE_STOP" in s.reason for s in stopped)
    assert all(s.ok for s in normal)
    assert src.samples_refused >= len(stopped)  # read() returns the newest; the source saw them all


def test_dropped_connection_is_reconnected_and_time_goes_on():
    host = free_loopback_host()
    rate = 125.0
    traj = ServedTrajectory.generated(60.0, rate)
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=rate, drop_after=60, faulty_connections=1)):
        with URSource(host, frequency=rate, timeout=5.0) as src:
            samples = []
            while not samples or samples[-1].t < 1.5:
                samples.append(src.read())
            assert src.reconnects == 1 and src.connections == 2
    ts = np.array([s.t for s in samples])
    # The first connection served 60 packages; samples after it come from the second.
    assert ts[0] < 1.0 and ts[-1] >= 1.5
    assert check_against_trajectory(samples, traj, rate) <= 1e-9


def test_dropped_connection_without_reconnect_is_a_clear_error():
    host = free_loopback_host()
    traj = ServedTrajectory.generated(60.0, 125.0)
    with RTDEServerProcess(traj, ServerConfig(host=host, drop_after=30)):
        with URSource(host, timeout=5.0, reconnect=False) as src:
            with pytest.raises(ConnectionError, match=f"ur://{host}: connection lost"):
                for _ in range(2000):
                    src.read(timeout=5.0)


def test_server_that_accepts_and_never_answers_fails_within_the_timeout():
    host = free_loopback_host()
    timeout = 1.0
    with RTDEServerProcess(ServedTrajectory.generated(1.0, 125.0), ServerConfig(host=host, silent=True)):
        t0 = time.monotonic()
        with pytest.raises(TimeoutError) as info:
            open_source(f"ur://{host}", timeout=timeout)
        waited = time.monotonic() - t0
    assert waited >= timeout - 0.05
    assert waited <= timeout + MARGIN
    msg = str(info.value)
    assert msg.startswith(f"ur://{host}: ") and "accepted the connection but sent no RTDE data within 1 s" in msg
    assert "\n" not in msg


def test_server_that_stops_sending_times_out_then_recovers():
    host = free_loopback_host()
    rate = 125.0
    traj = ServedTrajectory.generated(60.0, rate)
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=rate, stall_after=40, faulty_connections=1)):
        with URSource(host, frequency=rate, timeout=5.0) as src:
            got = []
            t0 = None
            with pytest.raises(TimeoutError, match="no robot sample within 0.8 s") as info:
                while True:
                    got.append(src.read(timeout=0.8))
                    t0 = time.monotonic()
            waited = time.monotonic() - t0
            assert waited <= 0.8 + MARGIN
            assert "last sample t=" in str(info.value)
            assert 0 < len(got) <= 40  # the stalled connection sent 40 packages
            # The stalled connection is abandoned; the next read reconnects.
            after = src.read(timeout=5.0)
            assert after.t > max(s.t for s in got) and src.connections == 2


def test_unreachable_host_is_one_clear_line_within_the_timeout():
    host = free_loopback_host()  # nothing listens there
    t0 = time.monotonic()
    with pytest.raises(ConnectionError) as info:
        open_source(f"ur://{host}", timeout=2.0)
    assert time.monotonic() - t0 <= 2.0 + MARGIN
    msg = str(info.value)
    assert msg == f"ur://{host}: cannot connect to {host}:30004: Connection refused"


@pytest.mark.parametrize(
    "url, match",
    [
        ("ur://", "missing host"),
        ("ur://10.0.0.1:30002", "port 30004"),
        ("ur://10.0.0.1?frequency=1000", "frequency"),
        ("ur://10.0.0.1?freq=125", "unknown option 'freq'"),
        ("ur://10.0.0.1?reconnect=maybe", "reconnect"),
    ],
)
def test_bad_ur_urls(url, match):
    with pytest.raises(ValueError, match=match):
        open_source(url)


def test_host_that_never_completes_the_tcp_connection_fails_within_the_timeout():
    # A listener whose accept queue is full drops new SYNs: to a client this
    # looks like a host that is off or filtered (connect hangs, no refusal).
    import socket

    host = free_loopback_host()
    listener = socket.socket()
    listener.bind((host, 30004))
    listener.listen(0)
    fillers = []
    try:
        for _ in range(3):
            c = socket.socket()
            c.setblocking(False)
            try:
                c.connect((host, 30004))
            except BlockingIOError:
                pass
            fillers.append(c)
        time.sleep(0.1)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError) as info:
            open_source(f"ur://{host}", timeout=1.0)
        waited = time.monotonic() - t0
    finally:
        for c in fillers:
            c.close()
        listener.close()
    assert 0.95 <= waited <= 1.0 + MARGIN
    assert str(info.value) == (f"ur://{host}: cannot reach {host}:30004 within 1 s: "
                               f"no answer from {host}:30004 (host unreachable or filtered)")


def test_controller_gone_mid_stream_is_one_clear_line_within_the_timeout():
    host = free_loopback_host()
    traj = ServedTrajectory.generated(60.0, 125.0)
    server = RTDEServerProcess(traj, ServerConfig(host=host)).start()
    try:
        with URSource(host, timeout=5.0) as src:
            src.read()
            server.stop()  # the controller is switched off: connection closed, then refused
            t0 = time.monotonic()
            with pytest.raises(TimeoutError) as info:
                for _ in range(1000):
                    src.read(timeout=1.5)
            waited = time.monotonic() - t0
    finally:
        server.stop()
    msg = str(info.value)
    assert msg.startswith(f"ur://{host}: no robot sample within 1.5 s (last sample t=")
    assert "connection lost: " in msg and "reconnecting: cannot connect" in msg and "Connection refused" in msg
    assert waited <= 1.5 + MARGIN
    assert src.connections >= 2  # it did try again
