"""The child process that owns the ``ur_rtde`` client (see :mod:`robot.ur`).

Run as ``python -m irhandeye.robot._ur_client ARGS`` with its stdout and stderr (where
``ur_rtde`` prints) sent to /dev/null. It imports only the standard library
and ``rtde_receive``, and talks to the parent through a
``multiprocessing.connection.Connection`` on an inherited pipe. Messages (tuples):

``("alive", "")``
    The process runs; it now tries the TCP connection.
``("probe", "")``
    The TCP port accepted a connection (the RTDE handshake comes next).
``("connected", "")``
    ``RTDEReceiveInterface`` returned: the first data package arrived.
``("sample", timestamp, received, pose6, robot_mode, safety_mode)``
    One new controller sample; ``received`` is ``time.monotonic()``.
``("lost", why)`` / ``("error", why)``
    The connection ended / could not be made; the process then exits.
"""

from __future__ import annotations

import os
import socket
import sys
import time


def _die_with_parent() -> None:
    """Ask Linux to send SIGTERM when the parent dies (works while ur_rtde holds the GIL)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except Exception:  # noqa: BLE001 - best effort
        pass


def _silence_stdio() -> None:
    """ur_rtde prints to stdout/stderr; our parent reports errors itself."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> None:
    """``python -m irhandeye.robot._ur_client '[host, port, frequency, variables, fd, probe_timeout]'``."""
    import json
    from multiprocessing.connection import Connection

    host, port, frequency, variables, fd, probe_timeout = json.loads((argv or sys.argv[1:])[0])
    conn = Connection(int(fd), readable=False, writable=True)
    client_main(host, int(port), float(frequency), list(variables), conn, float(probe_timeout), silence=False)


def client_main(host: str, port: int, frequency: float, variables: list[str], conn, probe_timeout: float,
                silence: bool = True) -> None:
    """Connect, then stream samples to ``conn`` until the connection ends."""
    _die_with_parent()
    if silence:
        _silence_stdio()
    try:
        conn.send(("alive", ""))
        try:
            s = socket.create_connection((host, port), timeout=probe_timeout)
            s.close()
        except OSError as exc:
            conn.send(("error", f"cannot connect to {host}:{port}: {exc.strerror or exc}"))
            return
        conn.send(("probe", ""))
        import rtde_receive

        try:
            rtde = rtde_receive.RTDEReceiveInterface(host, float(frequency), list(variables))
        except Exception as exc:  # noqa: BLE001 - reported to the parent
            text = " ".join(str(exc).split()) or type(exc).__name__
            conn.send(("error", f"RTDE handshake with {host}:{port} failed: {text}"))
            return
        if not rtde.isConnected():
            conn.send(("error", f"{host}:{port} closed the connection during the RTDE handshake"))
            return
        conn.send(("connected", ""))
        poll = min(0.5 / float(frequency), 0.002)
        last = None
        while True:
            if not rtde.isConnected():
                conn.send(("lost", "the controller closed the connection or stopped sending"))
                return
            t1 = rtde.getTimestamp()
            if t1 == last:
                time.sleep(poll)
                continue
            pose = list(rtde.getActualTCPPose())
            robot_mode = int(rtde.getRobotMode())
            safety_mode = int(rtde.getSafetyMode())
            # ur_rtde updates a whole package under a lock, but each getter
            # locks on its own: read the timestamp again to know that pose and
            # modes belong to it.
            if rtde.getTimestamp() != t1:
                continue
            conn.send(("sample", t1, time.monotonic(), pose, robot_mode, safety_mode))
            last = t1
    except (BrokenPipeError, EOFError, OSError):
        return  # the parent went away
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except Exception:  # noqa: BLE001
            pass


if __name__ == "__main__":
    main()
