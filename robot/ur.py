"""Universal Robots over RTDE: ``gripper2base`` samples through ``ur_rtde``.

The client is ``rtde_receive.RTDEReceiveInterface(host, frequency,
["timestamp", "actual_TCP_pose", "robot_mode", "safety_mode"])``: only the
variables used. ``actual_TCP_pose`` (metres, rotation vector in radians) is
the TCP pose in the base frame, turned into a 4x4 ``gripper2base`` by
:func:`calib.transforms.pose_vector_to_matrix`. A sample taken while the arm
is not in a normal safety mode (protective stop, safeguard stop, emergency
stop, fault, ...) is returned with ``ok=False`` and the reason.

Why a child process
    ``ur_rtde``'s constructor waits without a timeout for the first data
    package and holds Python's GIL while it waits: against a silent host it
    blocks the whole process for ever. So the client lives in a child
    process (:mod:`irhandeye.robot._ur_client`) that streams samples to this one over a
    pipe; every wait here is bounded by our own timeout, and a stuck child is
    killed. After a drop (the controller closed the connection, or stopped
    sending: ``ur_rtde`` gives up after about 2.5 s without data) a new child
    reconnects while :meth:`URSource.read` waits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from multiprocessing.connection import Connection

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.transforms import pose_vector_to_matrix
from irhandeye.robot.base import MAX_DRAIN, MotionDetector, RobotSample, RobotSource

__all__ = ["RTDE_PORT", "UR_VARIABLES", "URSource", "SAFETY_MODES"]

#: The controller's RTDE port (Universal Robots: 30004), where robot-sim serves too.
RTDE_PORT = 30004

#: The RTDE output variables asked for, in this order.
UR_VARIABLES = ("timestamp", "actual_TCP_pose", "robot_mode", "safety_mode")

#: UR safety modes (RTDE guide); samples in any mode but NORMAL and REDUCED are refused.
SAFETY_MODES = {
    1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
    10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
_SAFE_MODES = (1, 2)
#: Robot modes in which the controller has no valid pose.
_NO_POSE_ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED"}

_RESPAWN_BACKOFF = 0.2  # seconds between reconnection attempts


class URSource(RobotSource):
    """Samples of a UR controller; see the module docstring.

    Parameters
    ----------
    host : str
        Controller address (the RTDE port is 30004).
    frequency : float, Hz
        RTDE output frequency asked for (125 on a CB3, up to 500 on an e-Series).
    timeout : float, seconds
        Longest wait to connect (in the constructor) and default wait of :meth:`read`.
    reconnect : bool
        Reconnect after a dropped connection (else :meth:`read` raises ``ConnectionError``).
    url : str, optional
        Used in messages.

    Raises
    ------
    ConnectionError
        The host refuses the connection or the RTDE handshake fails.
    TimeoutError
        No first sample within ``timeout`` (host unreachable, or it accepted
        the connection and never answered).
    """

    def __init__(self, host: str, *, frequency: float = 125.0, timeout: float = 2.0, reconnect: bool = True,
                 url: str | None = None, motion: MotionDetector | None = None):
        if not host or not isinstance(host, str):
            raise HandeyeError(f"UR source: expected a host name or address, got {host!r}")
        if not 0 < float(frequency) <= 500:
            raise HandeyeError(f"UR source: frequency must be in (0, 500] Hz, got {frequency!r}")
        if not float(timeout) > 0:
            raise HandeyeError(f"UR source: timeout must be > 0 s, got {timeout!r}")
        self.host = host
        self.url = url or f"ur://{host}"
        self.frequency = float(frequency)
        self.timeout = float(timeout)
        self.reconnect = bool(reconnect)
        self._motion = motion or MotionDetector()
        self._proc = None
        self._conn = None
        self._child_state = "none"  # none | started | alive | probed | connected
        self._child_started = 0.0
        self._last_error = ""
        self._lost = ""
        self._next_spawn = 0.0
        self._pending: RobotSample | None = None
        self._last_sample_time = None  # monotonic time of the last sample received
        self._last_t: float | None = None
        self.connections = 0
        self.reconnects = 0
        self.samples_received = 0
        self.samples_refused = 0
        self._closed = False
        deadline = time.monotonic() + self.timeout
        try:
            self._spawn()
            self._pending = self._wait(deadline, first=True, waited=self.timeout)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ the child
    def _spawn(self) -> None:
        # A fresh interpreter (not multiprocessing's spawn, which re-imports
        # the caller's main module) that only imports the stdlib and ur_rtde.
        # The child imports irhandeye.robot._ur_client from the installed package.
        r, w = os.pipe()
        # The child's TCP probe reports a refusal at once; a host that never answers is this side's
        # deadline to call (TimeoutError, "host unreachable or filtered"), so the probe waits longer.
        args = json.dumps([self.host, RTDE_PORT, self.frequency, list(UR_VARIABLES), w, self.timeout + 1.0])
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "irhandeye.robot._ur_client", args],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                pass_fds=(w,), close_fds=True,
            )
        except OSError:
            os.close(r)
            raise
        finally:
            os.close(w)
        self._proc, self._conn = proc, Connection(r, readable=True, writable=False)
        self._child_state = "started"
        self._child_started = time.monotonic()
        self.connections += 1

    def _kill_child(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        self._child_state = "none"
        self._next_spawn = time.monotonic() + _RESPAWN_BACKOFF
        if conn is not None:
            try:
                conn.close()
            except OSError:
                pass
        if proc is not None:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(0.5)
                except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired
                    proc.kill()
                    try:
                        proc.wait(0.5)
                    except Exception:  # noqa: BLE001
                        pass

    @staticmethod
    def _refusal(robot_mode: int, safety_mode: int) -> str:
        """Why a sample in these modes must not be used, or "" when it may."""
        if safety_mode not in _SAFE_MODES:
            return f"safety mode {SAFETY_MODES.get(safety_mode, 'unknown')} ({safety_mode})"
        if robot_mode in _NO_POSE_ROBOT_MODES:
            return f"robot mode {_NO_POSE_ROBOT_MODES[robot_mode]} ({robot_mode})"
        return ""

    def _sample(self, msg) -> RobotSample:
        """The newest message drained, as a sample (the motion test sees the samples handed out)."""
        _, t, received, pose6, robot_mode, safety_mode = msg
        pose = pose_vector_to_matrix(np.asarray(pose6, dtype=float))
        reason = self._refusal(robot_mode, safety_mode)
        return RobotSample(t=float(t), gripper2base=pose, moving=self._motion.update(float(t), pose),
                           ok=not reason, reason=reason, received=float(received))

    def _count(self, msg) -> None:
        """Account for one sample message (each one, handed out or not)."""
        _, t, received, _, robot_mode, safety_mode = msg
        self.samples_received += 1
        self.samples_refused += bool(self._refusal(robot_mode, safety_mode))
        self._last_sample_time = received
        self._last_t = float(t)

    def _why_timeout(self, waited: float, first: bool) -> str:
        addr = f"{self.host}:{RTDE_PORT}"
        if first:
            if self._child_state == "started":
                return (f"{self.url}: the RTDE client process did not start within {waited:g} s "
                        "(machine overloaded? try a longer timeout)")
            if self._child_state in ("none", "alive"):
                why = self._last_error or f"no answer from {addr} (host unreachable or filtered)"
                return f"{self.url}: cannot reach {addr} within {waited:g} s: {why}"
            return (f"{self.url}: {addr} accepted the connection but sent no RTDE data within {waited:g} s "
                    "(not a UR controller, or RTDE not answering)")
        last = "" if self._last_t is None else f" (last sample t={self._last_t:.3f} s)"
        extra = ""
        if self._lost:
            extra = f"; connection lost: {self._lost}"
            if self._last_error:
                extra += f"; reconnecting: {self._last_error}"
        return f"{self.url}: no robot sample within {waited:g} s{last}{extra}"

    def _wait(self, deadline: float, first: bool, waited: float | None = None) -> RobotSample:
        """Newest new sample, waiting until ``deadline``.

        The messages queued meanwhile are drained and counted, and only the
        newest becomes a sample. Draining stops after ``MAX_DRAIN`` s: a host
        too busy to keep up with its controller still hands out samples.
        """
        start = time.monotonic()
        waited = round(deadline - start, 3) if waited is None else waited
        newest = None  # the newest sample message
        while True:
            now = time.monotonic()
            if newest is not None and now - start > MAX_DRAIN:
                return self._sample(newest)
            if self._conn is None:
                if newest is not None:
                    return self._sample(newest)
                if now >= deadline:
                    raise TimeoutError(self._why_timeout(waited, first))
                if not (self.reconnect or first) and self._lost:
                    raise ConnectionError(f"{self.url}: connection lost: {self._lost}")
                if now < self._next_spawn:
                    time.sleep(min(self._next_spawn, deadline) - now)
                    continue
                self._spawn()
                if not first:
                    self.reconnects += 1
                continue
            timeout = 0.0 if newest is not None else max(0.0, min(deadline - now, 0.05))
            try:
                ready = self._conn.poll(timeout)
                msg = self._conn.recv() if ready else None
            except (EOFError, OSError):
                ready, msg = True, ("lost", "the client process ended")
            if not ready:
                if newest is not None:
                    return self._sample(newest)
                if time.monotonic() >= deadline:
                    why = self._why_timeout(waited, first)
                    self._on_timeout()
                    raise TimeoutError(why)
                if self._proc.poll() is not None:
                    self._lost = self._lost or "the client process ended"
                    self._kill_child()
                continue
            kind = msg[0]
            if kind == "sample":
                self._count(msg)
                newest = msg
            elif kind == "alive":
                self._child_state = "alive"
            elif kind == "probe":
                self._child_state = "probed"
            elif kind == "connected":
                self._child_state = "connected"
                self._last_error = self._lost = ""
            elif kind == "error":
                self._last_error = msg[1]
                self._kill_child()
                if first:
                    raise ConnectionError(f"{self.url}: {msg[1]}")
            elif kind == "lost":
                self._lost = msg[1]
                self._kill_child()
                if not self.reconnect:
                    if newest is not None:
                        return self._sample(newest)
                    raise ConnectionError(f"{self.url}: connection lost: {msg[1]}")

    def _on_timeout(self) -> None:
        # A child that produced nothing for a whole configured timeout is stuck
        # (silent server, half-open connection): start afresh next time.
        ref = self._last_sample_time if self._last_sample_time is not None else self._child_started
        if self._proc is not None and time.monotonic() - max(ref, self._child_started) >= self.timeout:
            self._lost = self._lost or "no data from the controller"
            self._kill_child()

    # ---------------------------------------------------------------- public
    def read(self, timeout: float | None = None) -> RobotSample:
        """The newest sample not yet returned, waiting up to ``timeout`` seconds for one.

        Raises
        ------
        TimeoutError
            No new sample in time (one line saying what happened to the connection).
        ConnectionError
            The connection was lost and ``reconnect`` is off.
        """
        if self._closed:
            raise HandeyeError(f"{self.url}: source is closed")
        timeout = self.timeout if timeout is None else float(timeout)
        if self._pending is not None:
            first, self._pending = self._pending, None
            # Something newer may have arrived meanwhile.
            try:
                newer = self._wait(time.monotonic(), first=False)
            except (TimeoutError, ConnectionError):
                newer = None
            return newer if newer is not None else first
        return self._wait(time.monotonic() + max(timeout, 0.0), first=False, waited=timeout)

    def close(self) -> None:
        self._closed = True
        self._kill_child()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self._kill_child()
        except Exception:  # noqa: BLE001
            pass
