"""The RTDE emulator byte by byte, with a raw socket client (the ur_rtde client is in test_ur.py)."""

import socket
import struct

import numpy as np
import pytest

from irhandeye.robot.replay import read_robot_csv
from rtde_harness import RTDEServerProcess, free_loopback_host

from irhandeye.robot.rtde_server import ServedTrajectory, ServerConfig

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-a")


def package(kind, payload=b""):
    return struct.pack(">HB", 3 + len(payload), kind) + payload


def recv_exact(s, n):
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        assert chunk, "server closed the connection"
        buf += chunk
    return buf


def receive(s):
    size, kind = struct.unpack(">HB", recv_exact(s, 3))
    return kind, recv_exact(s, size - 3)


@pytest.fixture(scope="module")
def server():
    host = free_loopback_host()
    traj = ServedTrajectory.generated(60.0, 125.0, t0=7.0, protective_stops=[(7.0, 7.04)])
    with RTDEServerProcess(traj, ServerConfig(host=host, rate=125.0, controller_version=(5, 12, 3, 4))):
        yield host, traj


def connect(host):
    s = socket.create_connection((host, 30004), timeout=5.0)
    return s


def test_handshake_replies(server):
    host, _ = server
    with connect(host) as s:
        s.sendall(package(ord("V"), struct.pack(">H", 2)))
        assert receive(s) == (ord("V"), b"\x01")
        s.sendall(package(ord("v")))
        kind, body = receive(s)
        assert kind == ord("v") and struct.unpack(">4I", body) == (5, 12, 3, 4)
        s.sendall(package(ord("O"), struct.pack(">d", 125.0) + b"timestamp,actual_TCP_pose,no_such_thing,"))
        assert receive(s) == (ord("O"), b"\x00DOUBLE,VECTOR6D,NOT_FOUND")
        s.sendall(package(ord("O"), struct.pack(">d", 125.0)
                          + b"timestamp,actual_TCP_pose,safety_mode,runtime_state,actual_q,"))
        kind, body = receive(s)
        assert kind == ord("O") and body[0] >= 1 and body[1:] == b"DOUBLE,VECTOR6D,INT32,UINT32,VECTOR6D"
        s.sendall(package(ord("I"), b"input_int_register_0,bogus,"))
        assert receive(s) == (ord("I"), b"\x00INT32,NOT_FOUND")
        s.sendall(package(ord("X")))
        kind, body = receive(s)
        assert kind == ord("M")
        n = body[0]
        assert b"unknown package type 88" == body[1:1 + n]


def test_protocol_version_1_is_refused(server):
    host, _ = server
    with connect(host) as s:
        s.sendall(package(ord("V"), struct.pack(">H", 1)))
        assert receive(s) == (ord("V"), b"\x00")


def test_start_streams_data_packages_then_pause_stops_them(server):
    host, traj = server
    with connect(host) as s:
        s.sendall(package(ord("S")))
        assert receive(s) == (ord("S"), b"\x00")  # no recipe yet
        s.sendall(package(ord("O"), struct.pack(">d", 62.5) + b"timestamp,actual_TCP_pose,safety_mode,"))
        kind, body = receive(s)
        rid = body[0]
        s.sendall(package(ord("S")))
        assert receive(s) == (ord("S"), b"\x01")
        stamps = []
        for _ in range(10):
            kind, body = receive(s)
            assert kind == ord("U") and len(body) == 1 + 8 + 48 + 4
            r, t, *rest = struct.unpack(">Bd6di", body)
            pose, mode = rest[:6], rest[6]
            assert r == rid
            k = int(round((t - 7.0) * 125.0))
            assert t == traj.t[k]
            assert list(pose) == traj.tcp_pose[k].tolist()  # doubles served bit for bit
            assert mode == (3 if t < 7.04 else 1)
            stamps.append(t)
        # 62.5 Hz asked of a 125 Hz controller: every second tick.
        np.testing.assert_allclose(np.diff(stamps), 2 / 125.0, atol=1e-12)
        s.sendall(package(ord("P")))
        while True:  # data packages already in flight, then the pause reply
            kind, body = receive(s)
            if kind != ord("U"):
                break
        assert (kind, body) == (ord("P"), b"\x01")
        s.settimeout(0.3)
        with pytest.raises(socket.timeout):
            s.recv(1)


def test_resampled_csv_matches_the_track(tmp_path):
    path = tmp_path / "robot.csv"
    path.write_text("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n0.1,0.1,0,0,0,0,0.2\n2.0,0.1,0,0,0,0,0.2\n2.1,0.2,0,0,0,0,0.2\n")
    traj = ServedTrajectory.from_csv(path, rate=100.0, max_gap=0.5)
    track = read_robot_csv(path).track
    assert traj.t[0] == 0.0 and abs(traj.t[-1] - 2.1) < 1e-9 and len(traj) == 211
    k = 5  # t = 0.05: interpolated half way
    np.testing.assert_allclose(traj.tcp_pose[k], [0.05, 0, 0, 0, 0, 0.1], atol=1e-12)
    assert track.poses_at([1.0])[1][0] == False  # noqa: E712 - inside the 1.9 s gap
    np.testing.assert_allclose(traj.tcp_pose[100], [0.1, 0, 0, 0, 0, 0.2], atol=1e-12)  # held across the gap


def test_csv_safety_mode_column_and_speed(tmp_path):
    path = tmp_path / "robot.csv"
    path.write_text("t,x,y,z,rx,ry,rz,safety_mode\n0,0,0,0,0,0,0,1\n0.5,0.1,0,0,0,0,0.5,3\n1.0,0.2,0,0,0,0,1.0,1\n")
    traj = ServedTrajectory.from_csv(path)
    assert traj.safety_mode.tolist() == [1, 3, 1]
    np.testing.assert_allclose(traj.tcp_speed[1], [0.2, 0, 0, 0, 0, 1.0], atol=1e-12)


def test_address_in_use_is_reported():
    host = free_loopback_host()
    traj = ServedTrajectory.generated(1.0, 125.0)
    with RTDEServerProcess(traj, ServerConfig(host=host)):
        with pytest.raises(OSError, match=f"cannot listen on {host}:30004"):
            RTDEServerProcess(traj, ServerConfig(host=host)).start()
