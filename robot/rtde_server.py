"""An RTDE server that speaks like a Universal Robots controller and streams a trajectory.

It lets the live pipeline (``handeye record``/``calibrate`` with ``ur://HOST``)
and the tests run against the real ``ur_rtde`` client without a robot.

Protocol (RTDE, protocol version 2, the controller's port 30004)
    Every package starts with a header: big-endian ``uint16`` size (header
    included) and ``uint8`` type; every field is big-endian.

    ========  ====  =====================================================================
    type      code  request from the client -> reply of this server
    ========  ====  =====================================================================
    ``V``      86   ``uint16`` protocol version -> ``uint8`` accepted (1 for version 2)
    ``v``     118   (empty) -> 4 x ``uint32`` major, minor, bugfix, build
    ``O``      79   ``float64`` frequency, then names each followed by ``,``
                    -> ``uint8`` recipe id, then the comma-separated types
                    (``NOT_FOUND`` for an unknown name, recipe id 0)
    ``I``      73   names -> ``uint8`` recipe id and types (registers only)
    ``S``      83   (empty) -> ``uint8`` 1, then ``U`` packages stream
    ``P``      80   (empty) -> ``uint8`` 1, the stream pauses
    ``U``      85   server -> client: ``uint8`` recipe id, the values in recipe order
    ``M``      77   text message: ``uint8`` length, message, ``uint8`` length,
                    source, ``uint8`` warning level; sent for a package this
                    server does not understand, ignored when received
    ========  ====  =====================================================================

Clock
    The server counts ticks at ``rate`` (125 Hz like a CB3, 500 Hz like an
    e-Series) from the first ``S`` it receives; tick ``k`` serves row ``k`` of
    the trajectory (``timestamp`` = that row's ``t``), so a client that
    reconnects continues where the robot is *now* and timestamps never go
    back. A client asking for a lower frequency gets every n-th tick. At the
    end of the trajectory the robot stands still at its last pose (timestamps
    go on) or, with ``loop``, starts again with timestamps shifted by one
    period.

Test knobs (:class:`ServerConfig`)
    ``drop_after``: close the connection after that many ``U`` packages (for
    the first ``faulty_connections`` connections); ``stall_after``: stop
    sending but keep the connection open; ``silent``: accept connections and
    never answer; protective-stop segments of the trajectory report
    ``safety_mode`` 3.

Run it in another process than the client (``handeye robot-sim``): the
``ur_rtde`` constructor holds Python's GIL while it waits for the server, so a
server thread in the client's process never runs.
"""

from __future__ import annotations

import math
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import matrix_to_pose_vector
from irhandeye.robot.replay import read_robot_csv
from irhandeye.robot.ur import RTDE_PORT

__all__ = [
    "OUTPUT_TYPES",
    "RTDE_PORT",
    "RTDEServer",
    "ServerConfig",
    "ServedTrajectory",
    "SAFETY_MODE_NORMAL",
    "SAFETY_MODE_PROTECTIVE_STOP",
    "ROBOT_MODE_RUNNING",
    "MAX_RATE",
    "MAX_ROWS",
    "hold_trajectory",
    "smooth_path",
]

PROTOCOL_VERSION = 2

V_REQUEST_PROTOCOL_VERSION = 86
V_GET_URCONTROL_VERSION = 118
V_TEXT_MESSAGE = 77
V_DATA_PACKAGE = 85
V_SETUP_OUTPUTS = 79
V_SETUP_INPUTS = 73
V_START = 83
V_PAUSE = 80

ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
RUNTIME_STATE_PLAYING = 2

#: A sender further behind its schedule than this skips ticks; less, it catches up.
_MAX_LAG = 0.25

#: Highest controller rate served, Hz: a UR e-Series runs at 500 Hz, a CB3 at 125.
MAX_RATE = 1000.0
#: Most rows a served trajectory may hold (about 160 bytes each in memory: 160 MB): 2.2 h at 125 Hz.
#: A longer run is a shorter trajectory served with ``loop``.
MAX_ROWS = 1_000_000

#: struct codes of the RTDE types (big-endian is added when packing).
TYPE_CODES = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}


def _output_types() -> dict[str, str]:
    vec6 = (
        "target_q target_qd target_qdd target_current target_moment actual_q actual_qd "
        "actual_current joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force "
        "target_TCP_pose target_TCP_speed joint_temperatures actual_joint_voltage ft_raw_wrench"
    ).split()
    doubles = (
        "timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum "
        "actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0 "
        "standard_analog_input1 standard_analog_output0 standard_analog_output1 payload"
    ).split()
    types = {n: "VECTOR6D" for n in vec6}
    types.update({n: "DOUBLE" for n in doubles})
    types.update(
        {
            "robot_mode": "INT32",
            "safety_mode": "INT32",
            "safety_status": "INT32",
            "joint_mode": "VECTOR6INT32",
            "actual_tool_accelerometer": "VECTOR3D",
            "payload_cog": "VECTOR3D",
            "payload_inertia": "VECTOR6D",
            "actual_digital_input_bits": "UINT64",
            "actual_digital_output_bits": "UINT64",
            "runtime_state": "UINT32",
            "robot_status_bits": "UINT32",
            "safety_status_bits": "UINT32",
            "output_bit_registers0_to_31": "UINT32",
            "output_bit_registers32_to_63": "UINT32",
        }
    )
    for i in range(48):
        types[f"output_int_register_{i}"] = "INT32"
        types[f"output_double_register_{i}"] = "DOUBLE"
    return types


#: Output variables this server knows, with their RTDE types.
OUTPUT_TYPES: dict[str, str] = _output_types()

#: Input variables accepted by ``I`` (registers only).
INPUT_TYPES: dict[str, str] = {
    **{f"input_int_register_{i}": "INT32" for i in range(48)},
    **{f"input_double_register_{i}": "DOUBLE" for i in range(48)},
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
}


# ---------------------------------------------------------------------------
# what is served
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ServedTrajectory:
    """One row per controller tick.

    Attributes
    ----------
    t : (n,) float, seconds
        ``timestamp`` of each row, increasing.
    tcp_pose : (n, 6) float
        ``actual_TCP_pose``: x, y, z (metres) and rotation vector (radians), ``gripper2base``.
    safety_mode, robot_mode : (n,) int32
    q : (n, 6) float, radians
        ``actual_q`` (zeros unless the CSV had ``q0..q5``).
    tcp_speed : (n, 6) float
        ``actual_TCP_speed``: finite-difference linear (m/s) and angular (rad/s) velocity.
    """

    t: np.ndarray
    tcp_pose: np.ndarray
    safety_mode: np.ndarray
    robot_mode: np.ndarray
    q: np.ndarray
    tcp_speed: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    @classmethod
    def from_arrays(cls, t, tcp_pose, *, safety_mode=None, robot_mode=None, q=None,
                    protective_stops=()) -> "ServedTrajectory":
        """Build from times (n,) and UR pose vectors (n, 6).

        ``protective_stops`` is a sequence of ``(t_start, t_end)`` seconds: rows
        with ``t_start <= t < t_end`` report ``safety_mode`` 3 (PROTECTIVE_STOP).
        """
        t = np.array(t, dtype=float).reshape(-1)
        pose = np.array(tcp_pose, dtype=float).reshape(-1, 6)
        n = t.size
        if n < 1 or pose.shape[0] != n:
            raise HandeyeError(f"trajectory: expected n >= 1 times and (n, 6) poses, got {t.shape} and {pose.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pose))):
            raise HandeyeError("trajectory: non-finite values")
        if np.any(np.diff(t) < 0):
            raise HandeyeError("trajectory: t must be non-decreasing")
        sm = np.full(n, SAFETY_MODE_NORMAL, np.int32) if safety_mode is None else np.array(safety_mode, np.int32)
        rm = np.full(n, ROBOT_MODE_RUNNING, np.int32) if robot_mode is None else np.array(robot_mode, np.int32)
        for a, b in protective_stops:
            sm[(t >= float(a)) & (t < float(b))] = SAFETY_MODE_PROTECTIVE_STOP
        qq = np.zeros((n, 6)) if q is None else np.array(q, dtype=float).reshape(n, 6)
        return cls(t=t, tcp_pose=pose, safety_mode=sm, robot_mode=rm, q=qq, tcp_speed=_tcp_speed(t, pose))

    @classmethod
    def from_csv(cls, path, *, rate: float | None = None, protective_stops=(), warn=None,
                 max_gap: float = 0.5) -> "ServedTrajectory":
        """Read ``robot.csv``: one served row per CSV row, or resampled at ``rate`` Hz.

        With ``rate`` the poses are interpolated (``PoseTrack``) on a grid
        ``t0, t0 + 1/rate, ...``; inside a gap longer than ``max_gap`` the last
        pose before the gap is held. Optional columns ``safety_mode``,
        ``robot_mode`` and ``q0..q5`` are served too (rows mode only).
        """
        log = read_robot_csv(path, warn=warn, max_gap=max_gap)
        track = log.track
        if rate is None:
            extra = _extra_columns(path, len(track))
            return cls.from_arrays(track.t, log.pose_vectors, protective_stops=protective_stops, **extra)
        _check_rate(rate, f"{path}: resampling rate")
        t0, t1 = track.span
        n = math.floor((t1 - t0) * rate + 1e-9) + 1
        if n > MAX_ROWS:
            raise HandeyeError(f"{path}: resampling t={t0:.3f}..{t1:.3f} s at {rate:g} Hz gives {n} poses, "
                               f"more than the {MAX_ROWS} served at most")
        grid = t0 + np.arange(n) / float(rate)
        poses, ok = track.poses_at(grid)
        vec = np.empty((grid.size, 6))
        vec[ok] = matrix_to_pose_vector(poses[ok])
        for k in np.flatnonzero(~ok):  # hold the last pose across a gap
            vec[k] = vec[k - 1]
        return cls.from_arrays(grid, vec, protective_stops=protective_stops)

    @classmethod
    def generated(cls, duration: float = 60.0, rate: float = 125.0, *, t0: float = 0.0,
                  protective_stops=()) -> "ServedTrajectory":
        """The smooth path of :func:`smooth_path` sampled at ``rate`` Hz for ``duration`` seconds
        (at most :data:`MAX_ROWS` rows)."""
        _check_rate(rate, "generated trajectory: rate")
        if not (duration > 0 and duration * rate <= MAX_ROWS):  # also refuses nan and inf
            raise HandeyeError(f"generated trajectory: expected a duration in (0, {MAX_ROWS / rate:g}] s at "
                               f"{rate:g} Hz (at most {MAX_ROWS} poses), got {duration!r}")
        n = int(round(duration * rate))
        if n < 1:
            raise HandeyeError(f"generated trajectory: duration*rate must be >= 1, got {duration}*{rate}")
        t = t0 + np.arange(n) / float(rate)
        return cls.from_arrays(t, smooth_path(t - t0), protective_stops=protective_stops)


def _check_rate(rate, what: str) -> None:
    if not (rate > 0 and rate <= MAX_RATE):  # also refuses nan and inf
        raise HandeyeError(f"{what}: expected a controller rate in (0, {MAX_RATE:g}] Hz, got {rate!r}")


def smooth_path(t) -> np.ndarray:
    """A slow, smooth TCP path in front of a robot: (m,) seconds -> (m, 6) UR pose vectors.

    Translation: sinusoids of 5-8 cm about (0.4, -0.1, 0.3) m with 8-12 s
    periods; rotation: a varying rotation vector about a tool-down attitude.
    """
    from scipy.spatial.transform import Rotation

    t = np.asarray(t, dtype=float).reshape(-1)
    w = 2 * np.pi / np.array([10.0, 8.0, 12.0])
    p = np.array([0.4, -0.1, 0.3]) + np.array([0.06, 0.05, 0.08]) * np.sin(w * t[:, None] + [0.0, 1.0, 2.0])
    rv = np.stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.4 * t), 0.25 * np.sin(0.3 * t + 1.0)], axis=1)
    R = Rotation.from_rotvec([0.0, np.pi, 0.0]) * Rotation.from_rotvec(rv)
    return np.hstack([p, R.as_rotvec()])


def hold_trajectory(robot_csv, *, rate: float = 125.0, first_hold: float = 1.0, hold: float = 0.5,
                    move: float = 0.06, t0: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """A robot path that stands still at each station of a stop-and-go ``robot.csv`` (``robot-sim --hold``).

    Station k's pose is held exactly (the pose vector unchanged) for ``hold``
    seconds (``first_hold`` for the first), then the arm moves to station k + 1
    in ``move`` seconds (linear translation, slerp rotation). Served by
    ``handeye robot-sim``, it drives ``handeye record --mode stopgo`` over the
    session's image sequence, one frame per station, in order.

    Returns
    -------
    t : (n,) float, seconds, ``t0 + k / rate``
    pose_vectors : (n, 6) float, UR pose vectors (metres, rotation vector in radians)
    """
    from scipy.spatial.transform import Rotation, Slerp

    _check_rate(rate, "hold trajectory: rate")
    for name, value in (("first_hold", first_hold), ("hold", hold), ("move", move)):
        if not (value >= 0 and value * rate <= MAX_ROWS):  # also refuses nan and inf
            raise HandeyeError(f"--{name.replace('_', '-')}: expected seconds in [0, {MAX_ROWS / rate:g}], "
                               f"got {value!r}")
    vec = read_robot_csv(robot_csv).pose_vectors
    rows = []
    for k, v in enumerate(vec):
        rows += [v] * max(1, int(round((first_hold if k == 0 else hold) * rate)))
        if len(rows) > MAX_ROWS:
            raise HandeyeError(f"{robot_csv}: held {hold:g} s at each station at {rate:g} Hz gives more than "
                               f"the {MAX_ROWS} poses served at most")
        if k + 1 < len(vec):
            n_move = int(round(move * rate))
            w = np.arange(1, n_move + 1) / (n_move + 1)
            rv = Slerp([0.0, 1.0], Rotation.from_rotvec(np.stack([v[3:], vec[k + 1][3:]])))(w).as_rotvec()
            for j in range(n_move):
                rows.append(np.concatenate([(1 - w[j]) * v[:3] + w[j] * vec[k + 1][:3], rv[j]]))
    rows = np.array(rows)
    return t0 + np.arange(len(rows)) / float(rate), rows


def _tcp_speed(t: np.ndarray, pose: np.ndarray) -> np.ndarray:
    out = np.zeros_like(pose)
    if t.size < 2:
        return out
    from scipy.spatial.transform import Rotation

    dt = np.diff(t)
    good = dt > 0
    R = Rotation.from_rotvec(pose[:, 3:])
    omega = (R[1:] * R[:-1].inv()).as_rotvec()  # base-frame angular displacement
    v = np.zeros((t.size - 1, 6))
    v[good, :3] = (pose[1:, :3] - pose[:-1, :3])[good] / dt[good, None]
    v[good, 3:] = omega[good] / dt[good, None]
    out[1:] = v
    out[0] = v[0]
    return out


def _extra_columns(path, n: int) -> dict:
    """Optional safety_mode, robot_mode, q0..q5 columns of a CSV whose rows all parsed."""
    import csv

    with open(path, newline="", encoding="utf-8-sig") as f:
        rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    if len(body) != n:
        return {}  # damaged rows were skipped: the columns would not line up
    out = {}
    try:
        for name in ("safety_mode", "robot_mode"):
            if name in header:
                k = header.index(name)
                out[name] = [int(float(r[k])) for r in body]
        if all(f"q{i}" in header for i in range(6)):
            ks = [header.index(f"q{i}") for i in range(6)]
            out["q"] = [[float(r[k]) for k in ks] for r in body]
    except (ValueError, IndexError):
        return {}
    return out


@dataclass(frozen=True)
class ServerConfig:
    """Where and how the emulator serves.

    Attributes
    ----------
    host : str
        Address to listen on (any 127.0.0.x for side-by-side servers).
    port : int
        30004, the controller's RTDE port (``ur_rtde`` has it fixed).
    rate : float, Hz
        Controller rate: 125 (CB3) or 500 (e-Series).
    loop : bool
        Start the trajectory again at its end (else the robot stands still).
    controller_version : 4 ints
        Reply to ``v``; a major version above 3 makes ``ur_rtde``'s default frequency 500 Hz.
    drop_after, stall_after : int or None
        Close the connection / stop sending after that many ``U`` packages.
    faulty_connections : int or None
        How many connections (from the first) ``drop_after``/``stall_after`` apply to; None: all.
    silent : bool
        Accept connections and never answer.
    verbose : bool
        Log connections to stderr.
    """

    host: str = "127.0.0.1"
    port: int = RTDE_PORT
    rate: float = 125.0
    loop: bool = False
    controller_version: tuple[int, int, int, int] = (5, 11, 0, 0)
    drop_after: int | None = None
    stall_after: int | None = None
    faulty_connections: int | None = 1
    silent: bool = False
    verbose: bool = False

    def __post_init__(self):
        _check_rate(self.rate, "RTDE server")
        if not 0 < int(self.port) < 65536:
            raise HandeyeError(f"RTDE server: bad port {self.port!r}")


# ---------------------------------------------------------------------------
# the server
# ---------------------------------------------------------------------------
class _Closed(Exception):
    pass


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise _Closed()
        buf += chunk
    return bytes(buf)


def _package(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


def text_message(message: str, source: str = "RTDE", level: int = 2) -> bytes:
    """An ``M`` package (protocol 2): length-prefixed message and source, warning level."""
    m = message.encode()[:255]
    s = source.encode()[:255]
    return _package(V_TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


class RTDEServer:
    """Serve a :class:`ServedTrajectory` over RTDE; see the module docstring.

    Parameters
    ----------
    trajectory : ServedTrajectory
    config : ServerConfig
    log : callable(str), optional
        Receives one line per event (default: stderr when ``config.verbose``).
    """

    def __init__(self, trajectory: ServedTrajectory, config: ServerConfig | None = None, *,
                 log: Callable[[str], None] | None = None):
        self.trajectory = trajectory
        self.config = config or ServerConfig()
        self._log = log if log is not None else (
            (lambda line: print(line, file=sys.stderr, flush=True)) if self.config.verbose else (lambda line: None)
        )
        self._origin: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._connections = 0
        self._ended_logged = False
        self.packages_sent = 0

    # -------------------------------------------------------------- lifecycle
    def bind(self) -> None:
        """Listen on ``config.host:config.port`` (OSError with the address when impossible)."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.config.host, int(self.config.port)))
            s.listen(8)
        except OSError as exc:
            s.close()
            raise OSError(f"RTDE server: cannot listen on {self.config.host}:{self.config.port}: "
                          f"{exc.strerror or exc}") from None
        s.settimeout(0.2)
        self._listener = s

    def serve_forever(self) -> None:
        """Accept connections until :meth:`stop`; one thread per connection."""
        if self._listener is None:
            self.bind()
        while not self._stop.is_set():
            try:
                conn, addr = self._listener.accept()
            except socket.timeout:
                continue
            except OSError:
                break
            threading.Thread(target=self._handle, args=(conn, addr), daemon=True).start()
        self._listener.close()

    def stop(self) -> None:
        self._stop.set()

    # ---------------------------------------------------------------- serving
    def _faulty(self, index: int) -> bool:
        n = self.config.faulty_connections
        return n is None or index < n

    def _row(self, tick: int) -> tuple[int, float]:
        """Trajectory row and timestamp served at controller tick ``tick``."""
        tr = self.trajectory
        n = len(tr)
        if tick < n:
            return tick, float(tr.t[tick])
        if self.config.loop:
            period = float(tr.t[-1] - tr.t[0]) + 1.0 / self.config.rate
            cycle, row = divmod(tick, n)
            return row, float(tr.t[row]) + cycle * period
        if not self._ended_logged:
            self._ended_logged = True
            self._log(f"robot-sim: end of the trajectory (t={tr.t[-1]:.3f} s); holding the last pose")
        return n - 1, float(tr.t[-1]) + (tick - n + 1) / self.config.rate

    def _values(self, names: list[str], tick: int) -> list:
        row, stamp = self._row(tick)
        tr = self.trajectory
        sm = int(tr.safety_mode[row])
        out: list = []
        for name in names:
            kind = OUTPUT_TYPES[name]
            if name == "timestamp":
                out.append(stamp)
            elif name in ("actual_TCP_pose", "target_TCP_pose"):
                out.extend(tr.tcp_pose[row].tolist())
            elif name in ("actual_q", "target_q"):
                out.extend(tr.q[row].tolist())
            elif name in ("actual_TCP_speed", "target_TCP_speed"):
                out.extend(tr.tcp_speed[row].tolist())
            elif name == "robot_mode":
                out.append(int(tr.robot_mode[row]))
            elif name in ("safety_mode", "safety_status"):
                out.append(sm)
            elif name == "runtime_state":
                out.append(RUNTIME_STATE_PLAYING)
            elif name == "safety_status_bits":
                out.append((1 if sm == SAFETY_MODE_NORMAL else 0) | (4 if sm == SAFETY_MODE_PROTECTIVE_STOP else 0))
            elif name == "robot_status_bits":
                out.append(0b11)  # power on, program running
            elif name in ("speed_scaling", "target_speed_fraction"):
                out.append(1.0)
            elif name == "actual_execution_time":
                out.append(0.5)
            else:
                code = TYPE_CODES[kind]
                count = int(code[:-1]) if len(code) > 1 else 1
                zero = 0.0 if code[-1] == "d" else (False if code[-1] == "?" else 0)
                out.extend([zero] * count)
        return out

    def _handle(self, conn: socket.socket, addr) -> None:
        cfg = self.config
        peer = f"{addr[0]}:{addr[1]}"
        index = -1  # connections are numbered at their first package (a bare TCP probe does not count)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        send_lock = threading.Lock()
        state = {"recipe": None, "freq": cfg.rate, "streaming": None}
        recipes: dict[int, tuple[list[str], str]] = {}

        def send(data: bytes) -> None:
            with send_lock:
                conn.sendall(data)

        try:
            if cfg.silent:
                while not self._stop.is_set():
                    if not conn.recv(4096):
                        break
                return
            while not self._stop.is_set():
                size, kind = struct.unpack(">HB", _recv_exact(conn, 3))
                if index < 0:
                    with self._lock:
                        index = self._connections
                        self._connections += 1
                    self._log(f"robot-sim: connection {index + 1} from {peer}")
                if size < 3:
                    send(text_message(f"bad package size {size}", level=1))
                    break
                payload = _recv_exact(conn, size - 3)
                if kind == V_REQUEST_PROTOCOL_VERSION:
                    version = struct.unpack(">H", payload[:2])[0] if len(payload) >= 2 else 0
                    send(_package(kind, bytes([1 if version == PROTOCOL_VERSION else 0])))
                elif kind == V_GET_URCONTROL_VERSION:
                    send(_package(kind, struct.pack(">4I", *cfg.controller_version)))
                elif kind == V_SETUP_OUTPUTS:
                    freq = struct.unpack(">d", payload[:8])[0] if len(payload) >= 8 else cfg.rate
                    names = [n for n in payload[8:].decode(errors="replace").split(",") if n]
                    types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
                    if "NOT_FOUND" in types or not names:
                        send(_package(kind, bytes([0]) + ",".join(types).encode()))
                        self._log(f"robot-sim: {peer}: unknown output variables "
                                  f"{[n for n, ty in zip(names, types) if ty == 'NOT_FOUND']}")
                    else:
                        rid = len(recipes) + 1
                        fmt = ">B" + "".join(TYPE_CODES[ty] for ty in types)
                        recipes[rid] = (names, fmt)
                        state["recipe"] = rid
                        state["freq"] = freq if 0 < freq <= cfg.rate else cfg.rate
                        send(_package(kind, bytes([rid]) + ",".join(types).encode()))
                elif kind == V_SETUP_INPUTS:
                    names = [n for n in payload.decode(errors="replace").split(",") if n]
                    types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
                    rid = 0 if ("NOT_FOUND" in types or not names) else len(recipes) + 1
                    if rid:
                        recipes[rid] = (names, "")
                    send(_package(kind, bytes([rid]) + ",".join(types).encode()))
                elif kind == V_START:
                    ok = state["recipe"] is not None
                    send(_package(kind, bytes([1 if ok else 0])))
                    if ok and state["streaming"] is None:
                        stop = threading.Event()
                        th = threading.Thread(target=self._stream, args=(conn, send, recipes[state["recipe"]],
                                                                         state["recipe"], state["freq"], index, stop,
                                                                         peer), daemon=True)
                        state["streaming"] = (th, stop)
                        th.start()
                elif kind == V_PAUSE:
                    if state["streaming"] is not None:
                        th, stop = state["streaming"]
                        stop.set()
                        th.join()
                        state["streaming"] = None
                    send(_package(kind, bytes([1])))
                elif kind in (V_DATA_PACKAGE, V_TEXT_MESSAGE):
                    pass  # inputs and client messages are accepted and ignored
                else:
                    send(text_message(f"unknown package type {kind}", level=1))
        except (_Closed, OSError):
            pass
        finally:
            if state["streaming"] is not None:
                state["streaming"][1].set()
            try:
                conn.close()
            except OSError:
                pass
            if index >= 0:
                self._log(f"robot-sim: connection {index + 1} from {peer} closed")

    def _stream(self, conn, send, recipe, rid: int, freq: float, index: int, stop: threading.Event, peer: str):
        names, fmt = recipe
        cfg = self.config
        packer = struct.Struct(fmt)  # recipe id, then the values
        header = struct.pack(">HB", 3 + packer.size, V_DATA_PACKAGE)
        with self._lock:
            if self._origin is None:
                self._origin = time.monotonic()
            origin = self._origin
        period = 1.0 / freq
        faulty = self._faulty(index)
        sent = 0
        k = max(0, math.ceil((time.monotonic() - origin) / period))
        try:
            while not stop.is_set() and not self._stop.is_set():
                deadline = origin + k * period
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -_MAX_LAG:
                    k = math.ceil((time.monotonic() - origin) / period)  # far behind: skip ahead
                    continue
                if faulty and cfg.drop_after is not None and sent >= cfg.drop_after:
                    self._log(f"robot-sim: {peer}: dropping the connection after {sent} packages")
                    try:
                        conn.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    conn.close()
                    return
                if faulty and cfg.stall_after is not None and sent >= cfg.stall_after:
                    self._log(f"robot-sim: {peer}: stalling after {sent} packages")
                    stop.wait()
                    return
                tick = int(round(k * period * cfg.rate))
                send(header + packer.pack(rid, *self._values(names, tick)))
                sent += 1
                self.packages_sent += 1
                k += 1
        except OSError:
            return
