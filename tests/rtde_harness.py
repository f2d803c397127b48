"""Test harness of the RTDE emulator: the server in another process, on a free loopback address.

The ``ur_rtde`` client holds Python's GIL while it waits for a server, so the
tests run ``irhandeye.robot.rtde_server.RTDEServer`` in a spawned process.

A robot held at each station until the recorder took it (:class:`StationGate`,
:class:`GatedRTDEServer`): the tests that check one recorded frame per
station in order. A robot on the wall clock alone (``robot-sim --hold``) is
missed by a recorder that a loaded machine stalls for longer than a hold
(seen in CI: the recorder's process saw no robot sample for 1.3 s); an
operator's robot waits, and so does this one.
"""

from __future__ import annotations

import socket
import threading

import numpy as np

from irhandeye.robot.rtde_server import RTDE_PORT, RTDEServer, ServedTrajectory, ServerConfig

__all__ = ["GatedRTDEServer", "RTDEServerProcess", "StationGate", "free_loopback_host", "write_hold_trajectory"]


def free_loopback_host(port: int = RTDE_PORT, *, seed: int | None = None) -> str:
    """A loopback address 127.a.b.c (Linux routes all of 127/8 locally) where ``port`` is free now.

    Lets servers and tests run side by side, each on its own address.
    """
    import random

    rng = random.Random(seed)
    for _ in range(200):
        host = f"127.{rng.randint(100, 250)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            s.close()
    raise OSError(f"no free loopback address for port {port}")


# ---------------------------------------------------------------------------
# the server in another process
# ---------------------------------------------------------------------------
def _serve_in_child(trajectory: ServedTrajectory, config: ServerConfig, conn) -> None:
    server = RTDEServer(trajectory, config)
    try:
        server.bind()
    except OSError as exc:
        conn.send(("error", str(exc)))
        return
    conn.send(("ready", None))
    server.serve_forever()


class RTDEServerProcess:
    """Run an :class:`RTDEServer` in a separate process (``multiprocessing``, spawn).

    Use as a context manager; ``__enter__`` returns once the server listens
    (or raises ``OSError`` naming the address when it cannot).
    """

    def __init__(self, trajectory: ServedTrajectory, config: ServerConfig | None = None, *,
                 start_timeout: float = 20.0):
        self.trajectory = trajectory
        self.config = config or ServerConfig()
        self.start_timeout = float(start_timeout)
        self._process = None

    def start(self) -> "RTDEServerProcess":
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        self._process = ctx.Process(target=_serve_in_child, args=(self.trajectory, self.config, child),
                                    name=f"rtde-server-{self.config.host}", daemon=True)
        self._process.start()
        child.close()
        try:
            if not parent.poll(self.start_timeout):
                raise OSError(f"RTDE server on {self.config.host}: did not start within {self.start_timeout} s")
            kind, msg = parent.recv()
        except EOFError:
            kind, msg = "error", f"RTDE server on {self.config.host}: process exited before listening"
        finally:
            parent.close()
        if kind != "ready":
            self.stop()
            raise OSError(msg)
        return self

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def is_alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def stop(self) -> None:
        p = self._process
        if p is None:
            return
        if p.is_alive():
            p.terminate()
            p.join(3.0)
            if p.is_alive():
                p.kill()
                p.join(3.0)
        self._process = None

    def __enter__(self) -> "RTDEServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def write_hold_trajectory(robot_csv, out_csv, **kwargs) -> None:
    """``rtde_server.hold_trajectory`` of a stop-and-go ``robot_csv``, written as a ``robot.csv`` (for ``sim://``)."""
    from irhandeye.formats.robot_csv import write_robot_csv
    from irhandeye.robot.rtde_server import hold_trajectory

    t, vec = hold_trajectory(robot_csv, **kwargs)
    write_robot_csv(out_csv, t, pose_vectors=vec)


class StationGate:
    """Where a robot of a hold trajectory (``rtde_server.hold_trajectory``) is, held until frames are taken.

    It advances one row per controller tick, but never past the end of the hold
    of station k (0-based) until the recorder has said it took frame k + 1
    (:meth:`said`: ``record: frame N ...``, N counted from 1). Rows are served in
    order: a stalled server or controller delays the path and skips none of it.

    Parameters
    ----------
    rows : (n, 6) float, the trajectory's pose vectors
    stations : (m, 6) float, the station pose vectors (each held exactly in ``rows``)
    """

    def __init__(self, rows, stations):
        rows = np.asarray(rows, dtype=float)
        self.ends = [int(np.flatnonzero((rows == v).all(axis=1)).max()) for v in np.asarray(stations, float)]
        assert self.ends == sorted(self.ends), "stations must be held in order"
        self.taken = 0  #: frames the recorder said it took
        self._row = 0
        self._lock = threading.Lock()

    def advance(self, ticks: int) -> int:
        """The row served after ``ticks`` more controller ticks."""
        with self._lock:
            cap = self.ends[min(self.taken, len(self.ends) - 1)]
            self._row = max(self._row, min(self._row + max(int(ticks), 0), cap))
            return self._row

    def said(self, line: str) -> None:
        """A line of the recorder's progress (its stderr)."""
        if line.startswith("record: frame "):
            with self._lock:
                self.taken = max(self.taken, int(line.split()[2]))


class GatedRTDEServer:
    """An ``RTDEServer`` in a thread of this process whose rows come from a :class:`StationGate`.

    The stamps keep the controller's clock (``t[0] + tick / rate``); only the
    pose waits. Use as a context manager; ``__enter__`` returns once it listens.
    The recorder's ``ur_rtde`` client runs in the recorder's process, not here.
    """

    def __init__(self, t, rows, gate: StationGate, config: ServerConfig):
        outer = self

        class _Server(RTDEServer):
            def _row(self, tick: int) -> tuple[int, float]:
                step = 0 if outer._tick is None else tick - outer._tick
                outer._tick = tick
                return gate.advance(step), float(t[0]) + tick / self.config.rate

        self._tick = None
        self.server = _Server(ServedTrajectory.from_arrays(t, rows), config)
        self._thread = threading.Thread(target=self.server.serve_forever, name="gated-rtde", daemon=True)

    def __enter__(self) -> "GatedRTDEServer":
        self.server.bind()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.stop()
        self._thread.join(5.0)
