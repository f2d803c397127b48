"""The serial adapter through real pyserial against a simulated controller on a pseudo-terminal."""

import os
import threading
import time

import numpy as np
import pytest

from irhandeye.robot.serial_source import LineFormat, nmea_checksum, parse_pose_line
from irhandeye.robot.sources import open_source

# real time: one after the other in one worker under pytest-xdist (--dist loadgroup); two such groups
pytestmark = pytest.mark.xdist_group("realtime-a")

MARGIN = 0.75  # the timeouts' bound, with a margin for a loaded machine


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def kuka_matrix(x, y, z, a, b, c):
    """KUKA-style pose: mm, and A, B, C degrees about z, then the new y, then the new x."""
    T = np.eye(4)
    T[:3, :3] = rot_z(np.radians(a)) @ rot_y(np.radians(b)) @ rot_x(np.radians(c))
    T[:3, 3] = np.array([x, y, z]) / 1000.0
    return T


_RUNNING = []


@pytest.fixture
def pty():
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    for ctl in _RUNNING:  # no controller may write to a reused descriptor number
        ctl.stop.set()
        ctl.join(2.0)
    _RUNNING.clear()
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


class Controller(threading.Thread):
    """Writes given byte chunks to the pty master; in poll mode answers each request with the next line."""

    def __init__(self, master, chunks, *, period=0.005, request=None):
        super().__init__(daemon=True)
        self.master, self.chunks, self.period, self.request = master, list(chunks), period, request
        self.requests = 0
        self.stop = threading.Event()
        _RUNNING.append(self)

    def run(self):
        if self.request is None:
            time.sleep(0.05)
            for chunk in self.chunks:
                if self.stop.is_set():
                    return
                os.write(self.master, chunk)
                time.sleep(self.period)
            return
        buf = b""
        it = iter(self.chunks)
        import select

        while not self.stop.is_set():
            if not select.select([self.master], [], [], 0.05)[0]:
                continue
            try:
                buf += os.read(self.master, 64)
            except OSError:
                return
            while self.request in buf:
                buf = buf.split(self.request, 1)[1]
                self.requests += 1
                chunk = next(it, None)
                if chunk is not None:
                    os.write(self.master, chunk)


POSES = [(400.0 + 5 * k, -120.0 + 3 * k, 300.0 - 2 * k, 10.0 + k, -20.0 + 2 * k, 170.0 - k) for k in range(20)]


def line(values, tag="P", checksum=False, sep=" "):
    body = tag + sep + sep.join(f"{v:.6f}" for v in values)
    if checksum:
        body += "*" + nmea_checksum(body)
    return (body + "\r\n").encode()


def bad_checksum(data):
    body, ck = data.rstrip(b"\r\n").rsplit(b"*", 1)
    return body + b"*" + f"{int(ck, 16) ^ 0x5A:02X}".encode() + b"\r\n"


def test_streamed_euler_mm_deg_lines(pty):
    master, name = pty
    ctl = Controller(master, [line(p) for p in POSES], period=0.01)
    with open_source(f"serial://{name}?units=mm&angles=deg&rotation=euler:ZYX", timeout=2.0) as src:
        ctl.start()
        got = []
        while not got or not np.allclose(got[-1].gripper2base, kuka_matrix(*POSES[-1]), atol=1e-9):
            got.append(src.read())
        assert src.lines_skipped == 0
    ts = [s.t for s in got]
    assert np.all(np.diff(ts) > 0)
    # Every sample is one of the poses sent, in order.
    idx = [next(k for k, p in enumerate(POSES) if np.allclose(s.gripper2base, kuka_matrix(*p), atol=1e-9)) for s in got]
    assert idx == sorted(idx) and idx[-1] == len(POSES) - 1


def test_polled_with_checksum_and_stamp(pty):
    master, name = pty
    rv = [(0.5, -0.1, 0.25, 0.1, 0.2 * k, -0.3) for k in range(4)]  # metres, rotation vector in radians
    chunks = [line((10.0 + k, *p), checksum=True, sep=",") for k, p in enumerate(rv)]
    ctl = Controller(master, chunks, request=b"GET POSE\r")
    url = f"serial://{name}?units=m&angles=rad&rotation=rotvec&stamp=1&checksum=required&poll=GET%20POSE&eol=cr"
    with open_source(url, timeout=2.0) as src:
        ctl.start()
        got = [src.read() for _ in range(4)]
    assert ctl.requests == 4
    assert [s.t for s in got] == [10.0, 11.0, 12.0, 13.0]
    for s, p in zip(got, rv):
        angle = np.linalg.norm(p[3:])
        axis = np.array(p[3:]) / angle
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues, as reference
        np.testing.assert_allclose(s.gripper2base[:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(s.gripper2base[:3, 3], p[:3], atol=1e-15)


def test_garbage_and_partial_lines_are_skipped_and_counted(pty):
    master, name = pty
    good = line(POSES[3])
    chunks = [
        b"hello controller\n",                  # garbage: wrong tag
        b"P 1 2 3\n",                           # cut short
        b"\xff\xfe\xfd\n",                      # not ASCII
        b"P 1 2 3 4 5 six\n",                   # not a number
        bad_checksum(line(POSES[1], checksum=True)),  # wrong checksum
        good[:10], good[10:],                   # one good line in two writes: joined, not skipped
        b"\n",                                  # blank: ignored, not counted
    ]
    warnings = []
    src = open_source(f"serial://{name}?rotation=euler:ZYX", timeout=2.0)
    src._warn = warnings.append
    ctl = Controller(master, chunks, period=0.02)
    ctl.start()
    try:
        s = src.read()
        np.testing.assert_allclose(s.gripper2base, kuka_matrix(*POSES[3]), atol=1e-9)
        with pytest.raises(TimeoutError, match="5 line"):
            src.read(timeout=0.3)
    finally:
        src.close()
    assert src.lines_skipped == 5
    assert len(warnings) == 5
    assert "does not start with 'P'" in warnings[0] and "expected 6 numbers, got 3" in warnings[1]
    assert "not ASCII" in warnings[2] and "non-numeric" in warnings[3] and "checksum" in warnings[4]


def test_wrong_units_are_refused(pty):
    master, name = pty
    ctl = Controller(master, [line(p) for p in POSES[:5]], period=0.01)
    warnings = []
    src = open_source(f"serial://{name}?units=m&rotation=euler:ZYX", timeout=0.5)  # the controller prints mm
    src._warn = warnings.append
    ctl.start()
    try:
        with pytest.raises(TimeoutError):
            src.read()
    finally:
        src.close()
    assert src.lines_skipped == 5, warnings
    assert "beyond max_reach=5 m (wrong units? units=m)" in warnings[0]


def test_radians_that_are_degrees_are_refused():
    with pytest.raises(ValueError, match="wrong units"):
        parse_pose_line("P 400 0 300 10 -20 170", LineFormat(angles="rad", rotation="euler:ZYX"))


def test_silent_controller_times_out_within_the_timeout(pty):
    master, name = pty
    for url in (f"serial://{name}", f"serial://{name}?poll=P%3F"):
        with open_source(url, timeout=0.6) as src:
            t0 = time.monotonic()
            with pytest.raises(TimeoutError, match=r"no pose line within 0.6 s") as info:
                src.read()
            waited = time.monotonic() - t0
        assert 0.6 - 0.05 <= waited <= 0.6 + MARGIN
        assert "\n" not in str(info.value)


def test_extrinsic_sequence_differs_from_intrinsic():
    fmt_i = LineFormat(units="m", rotation="euler:XYZ")
    fmt_e = LineFormat(units="m", rotation="euler:xyz")
    _, Ti = parse_pose_line("P 0 0 0 30 40 50", fmt_i)
    _, Te = parse_pose_line("P 0 0 0 30 40 50", fmt_e)
    a, b, c = np.radians([30, 40, 50])
    np.testing.assert_allclose(Ti[:3, :3], rot_x(a) @ rot_y(b) @ rot_z(c), atol=1e-12)
    np.testing.assert_allclose(Te[:3, :3], rot_z(c) @ rot_y(b) @ rot_x(a), atol=1e-12)


@pytest.mark.parametrize(
    "query, match",
    [
        ("units=cm", "units must be mm or m"),
        ("angles=grad", "angles"),
        ("rotation=euler:XXY", "rotation"),
        ("rotation=quat", "rotation"),
        ("baud=fast", "baud"),
        ("eol=crcr", "eol"),
        ("speed=1", "unknown option 'speed'"),
        ("checksum=sometimes", "checksum"),
    ],
)
def test_bad_serial_options(pty, query, match):
    _, name = pty
    with pytest.raises(ValueError, match=match) as info:
        open_source(f"serial://{name}?{query}")
    assert str(info.value).startswith(f"serial://{name}")


def test_missing_port_is_one_clear_line():
    with pytest.raises(OSError, match="serial:///dev/ttyNOPE0: cannot open serial port /dev/ttyNOPE0"):
        open_source("serial:///dev/ttyNOPE0")


def test_controller_that_falls_silent_mid_stream(pty):
    master, name = pty
    ctl = Controller(master, [line(p) for p in POSES[:3]], period=0.01)
    with open_source(f"serial://{name}?rotation=euler:ZYX", timeout=0.5) as src:
        ctl.start()
        first = src.read()
        while not np.allclose(first.gripper2base, kuka_matrix(*POSES[2]), atol=1e-9):
            first = src.read()
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="no pose line within 0.5 s"):
            src.read()
        assert time.monotonic() - t0 <= 0.5 + MARGIN
    assert src.lines_read == 3 and src.lines_skipped == 0


def test_a_reader_away_from_a_fast_still_controller_gets_the_newest_line_back(pty, read_while_away):
    """An arm at rest streaming stamped lines at up to 1 kHz while the reader is away 0.5 s at a time:
    each read ends, with a newer line each time. Before, every waiting line went through
    the motion test, which for an arm at rest compared it with every line of the last 0.1 s (about
    9 ms a line here): the port never ran dry, and read() did not return."""
    master, name = pty
    rest = (0.5, -0.1, 0.25, 0.1, 2.9, -0.3)  # metres, rotation vector in radians
    chunks = [line((10.0 + 0.001 * k, *rest)) for k in range(60_000)]
    ctl = Controller(master, chunks, period=0.001)
    with open_source(f"serial://{name}?units=m&angles=rad&rotation=rotvec&stamp=1", timeout=2.0) as src:
        ctl.start()
        got = read_while_away(src)
        ctl.stop.set()
    # the controller blocks on a full port while the reader is away: its stamps advance less than 0.5 s
    assert np.all(np.diff([s.t for s in got]) > 0)
    assert got[-1].moving is False and src.lines_skipped == 0
