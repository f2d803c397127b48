"""One way to make a result: stations joined, frames accounted for, the calibrator run, the result built.

``replay`` (track + solve on a session), ``solve`` (pose files) and
``calibrate`` (live) all go through this module, so that the same stations
give the same result JSON with the same keys, whichever command made it:

* :func:`join_robot` pairs each marker pose with the gripper pose at its time
  (interpolated in a continuous robot log, never between two stations of a
  stop-and-go log);
* :class:`StreamSolver` feeds the stations to ``calib.online.OnlineCalibrator``,
  counts every frame not used under one reason, records ``fused_history``,
  and :meth:`StreamSolver.result` builds the result dict (session format,
  "Calibration result"), with the fused estimate of all stations as one batch;
* :func:`format_summary` is the summary every command prints.

Every frame not used is counted once, with its reason in
``frames_unused_by_reason``, and in one of three totals: ``frames_skipped``
(damaged: a bad ``frames.csv`` or pose row, an unreadable, missing, wrong-size
or wrong-depth image, or -- in a stop-and-go session, where every frame has a
robot row of its own ``t`` -- a frame whose robot row was damaged),
``frames_without_marker`` (no sure marker pose) and
``frames_outside_robot_span`` (no robot pose at the frame's time: outside the
robot log or inside a gap). ``frames_used`` plus the three is the number of
frames. Of the frames used, ``fused.stations_used`` are in the fused estimate
and the others are listed in ``stations_dropped``.
"""

from __future__ import annotations

import math

import numpy as np

from irhandeye.calib.errors import HandeyeError

__all__ = ["STOPGO_KEY", "OUTSIDE_KEY", "FRAMES_ROW_KEY", "IMAGE_KEY", "POSE_ROW_KEY", "DAMAGED_KEYS",
           "check_names", "reason_key", "join_robot", "apply_reading", "time_offset_for", "LivePairing", "fused_entry",
           "StreamSolver",
           "format_summary"]

STOPGO_KEY = "no robot row at the frame time (stop-and-go)"
OUTSIDE_KEY = "no robot pose at the frame time (outside the log or in a gap)"
FRAMES_ROW_KEY = "damaged frames.csv row"
IMAGE_KEY = "damaged image (unreadable, missing, wrong size or depth)"
POSE_ROW_KEY = "damaged pose row"
WITHOUT_MARKER_KEY = "marker not found"
DAMAGED_KEYS = (STOPGO_KEY, FRAMES_ROW_KEY, IMAGE_KEY, POSE_ROW_KEY)


def check_names(policy: str, rms: str) -> None:
    """One-line HandeyeError for an unknown policy or RMS signal name."""
    from irhandeye.calib.online import POLICIES
    from irhandeye.calib.residuals import RMS_SIGNALS

    if policy not in POLICIES:
        raise HandeyeError(f"--policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    if rms not in RMS_SIGNALS:
        raise HandeyeError(f"--rms: expected one of {', '.join(RMS_SIGNALS)}, got {rms!r}")


def reason_key(reason: str) -> str:
    """Group reasons: the part before the first ':' or '(' (numbers vary per frame)."""
    key = (reason or "").split(":")[0].split("(")[0].strip()
    return key or WITHOUT_MARKER_KEY


def join_robot(rows, robot_track, *, stopgo: bool | None = None, time_offset: float = 0.0):
    """Pair marker poses with gripper poses by time: the robot's pose at ``t - time_offset``.

    Parameters
    ----------
    rows : sequence of objects with ``t``, ``ok``, ``cam2marker``, ``reason``
    robot_track : robot.track.PoseTrack
    stopgo : bool, optional
        Require an exact robot row at each frame's ``t`` (stop-and-go). None:
        decide from the data: stop-and-go when the robot log has about one row
        per frame (at most 1.5 per frame) and at least half of the frame times
        equal a robot row's time. A continuous log (robot sampled faster than
        the cameras) is interpolated even where some times happen to coincide.
    time_offset : float, seconds
        The camera clock runs ahead of the robot's by this (robot_t = frame_t -
        time_offset; :func:`time_offset_for`). Not applied in a stop-and-go log,
        whose rows are the still poses at the frames' own times.

    Returns
    -------
    (pairs, skipped) : list of (t, cam2marker, gripper2base) and dict reason -> count.
    """
    from irhandeye.robot.track import OutOfSpanError

    robot_t = np.asarray(robot_track.t)
    frame_t = np.array([r.t for r in rows], dtype=float)

    def exact(t):
        k = np.searchsorted(robot_t, t)
        return any(0 <= j < len(robot_t) and abs(robot_t[j] - t) <= 1e-9 for j in (k - 1, k))

    if stopgo is None:
        hits = sum(exact(t) for t in frame_t)
        stopgo = (len(frame_t) > 0 and len(robot_t) <= 1.5 * len(frame_t)
                  and hits >= 0.5 * len(frame_t))
    pairs, skipped = [], {}
    for r in rows:
        if not r.ok:
            key = reason_key(r.reason)
            skipped[key] = skipped.get(key, 0) + 1
            continue
        if stopgo and not exact(r.t):
            skipped[STOPGO_KEY] = skipped.get(STOPGO_KEY, 0) + 1
            continue
        try:
            pose = robot_track.pose_at(r.t if stopgo else r.t - time_offset)
        except OutOfSpanError:
            skipped[OUTSIDE_KEY] = skipped.get(OUTSIDE_KEY, 0) + 1
            continue
        pairs.append((r.t, r.cam2marker, pose))
    return pairs, skipped


def apply_reading(pairs, reading, *, max_offset_m=None, what: str = "", warn=None, check=None):
    """The joined stations as the estimator takes them, once what the files hold is checked against them.

    Parameters
    ----------
    pairs : list of (t, camera pose, robot pose)
        As :func:`join_robot` returns them, with the poses as the files hold them.
    reading : calib.conventions.Reading
        What the user says the files hold (``handeye.options.reading_from_args``).
    max_offset_m : float, optional
        ``--max-offset-m`` (default: the setup's, ``calib.conventions.MAX_OFFSET_M``).
    what : str
        Names the files in the message.
    warn : callable(str), optional
        Receives the check's notes (lines worth a warning when not refused).
    check : calib.conventions.ConventionCheck, optional
        ``check_reading`` of these pairs under ``reading`` already made (by
        ``check_quaternion_order``): used instead of making it again.

    Returns
    -------
    (stations, extra) : list of (t, cam2marker, gripper2base) for :meth:`StreamSolver.add`, and the
    result keys ``inputs_reading`` and ``conventions`` (the check's figures).

    Raises
    ------
    HandeyeError
        The check's one line when the data contradict the reading (it names the option that
        fixes it) or the camera's offset is implausible (it names ``--units``).
    """
    from irhandeye.calib.conventions import check_reading, estimator_inputs

    if not pairs:
        return [], {}
    t = [p[0] for p in pairs]
    P = np.array([p[1] for p in pairs], dtype=float)
    Q = np.array([p[2] for p in pairs], dtype=float)
    extra = {"inputs_reading": {"camera_poses": reading.camera_poses, "robot_poses": reading.robot_poses,
                                "camera_units": reading.camera_units, "robot_units": reading.robot_units,
                                "setup": reading.setup}}
    if len(pairs) >= 3:
        c = check if check is not None else check_reading(P, Q, reading, max_offset_m=max_offset_m, what=what)
        if c.refused:
            raise HandeyeError(c.message)
        if warn is not None:
            for note in c.notes:
                warn(f"warning: {note}")
        extra["conventions"] = {"determined": c.determined,
                                "rotation_residual_deg": c.stated.rotation_deg,
                                "translation_residual_mm": c.stated.translation_mm,
                                "noise_rotation_deg": c.noise_rotation_deg,
                                "noise_translation_mm": c.noise_translation_mm,
                                "notes": list(c.notes)}
    P_est, Q_est = estimator_inputs(P, Q, reading)
    return list(zip(t, P_est, Q_est)), extra


def time_offset_for(spec, rows, robot_track, reading=None):
    """The offset to pair with for ``--time-offset spec``, and its estimate.

    Parameters
    ----------
    spec : "auto" or float
        ``auto``: estimated with X (``calib.time_offset.estimate_time_offset``)
        from the rows with a marker pose; the offset used is
        ``calib.time_offset.offset_to_use`` (0 where not observable or within
        3 std of 0). A number: that offset, not estimated.
    rows : sequence of objects with ``t``, ``ok``, ``cam2marker``
    robot_track : robot.track.PoseTrack
    reading : calib.conventions.Reading, optional
        What the files hold: the poses are converted to the estimator's
        (``calib.conventions.estimator_inputs``) before the estimate.

    Returns
    -------
    (offset used (float, seconds), TimeOffsetEstimate or None)
    """
    if spec != "auto":
        return float(spec), None
    from irhandeye.calib.time_offset import estimate_time_offset, offset_to_use

    ok = [r for r in rows if r.ok]
    if len(ok) < 3 or len(robot_track) < 2:
        return 0.0, None
    P = np.stack([r.cam2marker for r in ok])
    Q = robot_track.gripper2base
    if reading is not None:
        from irhandeye.calib.conventions import estimator_inputs

        P = estimator_inputs(P, np.tile(np.eye(4), (len(P), 1, 1)), reading)[0]
        Q = estimator_inputs(np.tile(np.eye(4), (len(Q), 1, 1)), Q, reading)[1]
    est = estimate_time_offset(np.array([r.t for r in ok], dtype=float), P, robot_track.t, Q)
    return offset_to_use(est), est


class LivePairing:
    """Live frames paired with the robot pose at ``t - offset`` (``calibrate --time-offset``).

    In continuous capture the robot samples (``CapturedFrame.robot_rows``) and
    the marker poses are kept in a ``calib.time_offset.OnlineTimeOffset``; with
    ``auto`` it re-estimates the offset at 16, 32, 64, ... frames (O(1)
    amortised per frame), and when the offset to use changes the caller
    rebuilds its solver from :meth:`stations` (O(n) at a doubling: O(1)
    amortised). A frame whose robot time ``t - offset`` is later than the
    newest robot sample waits until the samples catch up. In stop-and-go
    capture the frame's own still pose is used (the robot stands still: no
    offset to see), and ``auto`` reports it as not observable.

    Parameters
    ----------
    spec : "auto" or float
        ``--time-offset``.
    mode : str
        ``"stopgo"`` or ``"continuous"``.
    reading : calib.conventions.Reading, optional
        What the robot's and camera's poses are: converted to the estimator's
        (``calib.conventions.estimator_inputs``) as they come; the stations
        handed out are the estimator's.
    """

    def __init__(self, spec, mode: str, reading=None):
        from irhandeye.calib.time_offset import OnlineTimeOffset

        self.reading = reading
        self.spec = spec
        self.continuous = mode == "continuous"
        self.online = OnlineTimeOffset() if self.continuous else None
        self._fixed = None if spec == "auto" else float(spec)
        self._pending: list[tuple[float, np.ndarray]] = []
        self._stopgo_reason = "stop-and-go capture: the robot stands still at the frames' times"

    @property
    def offset_s(self) -> float:
        """The offset the stations are paired with now, seconds."""
        if self._fixed is not None:
            return self._fixed if self.continuous else 0.0
        return self.online.offset_s if self.online is not None else 0.0

    @property
    def estimate(self):
        """The last ``TimeOffsetEstimate`` (None with a number, in stop-and-go, or before the first)."""
        return None if self._fixed is not None or self.online is None else self.online.estimate

    def add_frame(self, frame, cam2marker):
        """One tracked frame: ``(stations ready to add, rebuild)``.

        ``rebuild`` True: the offset to use changed; the caller starts a new
        solver and adds :meth:`stations` (the list is then empty).
        """
        cam2marker = self._convert(cam2marker, "camera")
        if not self.continuous:
            return [(frame.t, cam2marker, self._convert(frame.gripper2base, "robot"))], False
        for t, q in frame.robot_rows:
            if self.online.robot_span is None or t >= self.online.robot_span[1]:
                self.online.add_robot(t, self._convert(q, "robot"))
        before = self.offset_s
        refreshed = self._fixed is None and self.online.add_frame(frame.t, cam2marker)
        if refreshed and self.offset_s != before:
            self._pending = []
            return [], True
        self._pending.append((frame.t, cam2marker))
        return self._ready(), False

    def _convert(self, pose, which: str):
        """A camera or robot pose as the estimator takes it (the reading applied)."""
        if self.reading is None:
            return pose
        from irhandeye.calib.conventions import estimator_inputs

        one = np.eye(4)[None]
        pose = np.asarray(pose, dtype=float)[None]
        P, Q = estimator_inputs(pose, one, self.reading) if which == "camera" else \
            estimator_inputs(one, pose, self.reading)
        return P[0] if which == "camera" else Q[0]

    def _ready(self):
        span = self.online.robot_span
        ready, wait = [], []
        for t, P in self._pending:
            if span is not None and t - self.offset_s > span[1]:
                wait.append((t, P))
                continue
            Q = self.online.pose_at(t, self.offset_s)
            if Q is not None:  # before the first robot sample: never a pose
                ready.append((t, P, Q))
        self._pending = wait
        return ready

    def stations(self):
        """Every frame so far with a robot pose at ``t - offset`` (for a rebuilt solver)."""
        t, P, Q, ok = self.online.stations()
        span = self.online.robot_span
        late = t - self.offset_s > (span[1] if span else -np.inf)  # robot samples not there yet: wait
        self._pending = [(float(a), b) for a, b, w in zip(t, P, late) if w]
        return [(float(a), b, c) for a, b, c, k in zip(t, P, Q, ok & ~late) if k]

    def set_on(self, solver) -> None:
        """Record the offset on ``solver`` (:meth:`StreamSolver.set_time_offset`)."""
        reason = self._stopgo_reason if not self.continuous and self.spec == "auto" else None
        solver.set_time_offset(self.spec, self.offset_s, self.estimate, reason=reason)


def time_offset_keys(spec, used: float, est, reason: str | None = None) -> dict:
    """The result's ``time_offset_*`` keys (session format, "Calibration result")."""
    if spec != "auto":
        return {"time_offset_s": float(used), "time_offset_std_s": None, "time_offset_source": "given"}
    if est is None or est.time_offset_s is None:
        why = reason or ("too few frames to estimate it" if est is None else est.reason)
        return {"time_offset_s": None, "time_offset_std_s": None, "time_offset_source": "auto",
                "time_offset_reason": why}
    out = {"time_offset_s": float(used), "time_offset_std_s": _finite(est.time_offset_std_s),
           "time_offset_source": "estimated" if used else "estimated, within 3 std of 0: 0 used",
           "time_offset_estimate_s": float(est.time_offset_s)}
    if len(est.curve_offsets_s):
        out["time_offset_curve"] = {"offset_s": [float(v) for v in est.curve_offsets_s],
                                    "cost": [float(v) for v in est.curve_cost]}
    return out


def fused_entry(station: int, fused, cam2gripper_true=None) -> dict:
    """One ``fused_history`` entry: the fused X once station ``station`` (0-based) was added.

    With ``cam2gripper_true`` (a synthetic session's truth) the entry also
    holds the error against it, ``error_rotation_deg`` and ``error_translation_mm``.
    """
    from irhandeye.calib.transforms import (matrix_to_pose_vector, matrix_to_quaternion_xyzw, rotation_error_deg,
                                  translation_error)

    pose = matrix_to_pose_vector(fused.cam2gripper)
    extra = {}
    if cam2gripper_true is not None:
        extra = {"error_rotation_deg": float(rotation_error_deg(fused.cam2gripper, cam2gripper_true)),
                 "error_translation_mm": float(1000.0 * translation_error(fused.cam2gripper, cam2gripper_true))}
    return {
        "station": int(station),
        "translation_m": [float(v) for v in pose[:3]],
        "rotation_vector": [float(v) for v in pose[3:]],
        "quaternion_xyzw": [float(v) for v in matrix_to_quaternion_xyzw(fused.cam2gripper)],
        "std_rotation_deg": float(fused.std_rotation_deg),
        "std_translation_mm": float(fused.std_translation_mm),
        "stations_used": int(fused.stations_used),
        "converged": bool(fused.converged),
        **extra,
    }


def _finite(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


class StreamSolver:
    """Stations in, the result dict out: the one result path of ``replay``, ``solve`` and ``calibrate``.

    Parameters
    ----------
    policy, rms : str
        The motion selection policy and its RMS signal (``calib.online``).
    cam2gripper_true : (4, 4), optional
        A synthetic session's truth: per-calibration errors, ``--rms truth``
        and ``error_vs_truth`` in the result.
    use_fused : bool
        True (default): ``cam2gripper`` is the fused estimate. False (the
        paper's per-calibration path, ``--no-fuse``): the last calibration's;
        the fused estimate is still made, to be compared with it.
    setup : str
        ``"eye-in-hand"`` (default) or ``"eye-to-hand"``: the stations are then the estimator's
        (``calib.conventions.estimator_inputs``: inv(P_i) as the camera pose), its X is
        ``marker2gripper`` and its M ``cam2base``, and the result carries those (``cam2base``
        the main one: ``translation_m`` and ``quaternion_xyzw`` are its).
    """

    def __init__(self, policy: str = "adaptive", rms: str = "residual", *, cam2gripper_true=None,
                 use_fused: bool = True, setup: str = "eye-in-hand", fused_config=None) -> None:
        from irhandeye.calib.conventions import SETUPS
        from irhandeye.calib.online import OnlineCalibrator

        if setup not in SETUPS:
            raise HandeyeError(f"--setup: expected one of {', '.join(SETUPS)}, got {setup!r}")
        self.setup = setup

        check_names(policy, rms)
        if rms == "truth" and cam2gripper_true is None:
            raise HandeyeError("--rms truth needs the true cam2gripper (a synthetic session's truth.yaml, "
                               "or --truth)")
        self.policy = policy
        self.rms = rms
        self.use_fused = bool(use_fused)
        self.cam2gripper_true = None if cam2gripper_true is None else np.asarray(cam2gripper_true, dtype=float)
        self.calibrator = OnlineCalibrator(policy=policy, rms=rms, cam2gripper_true=cam2gripper_true,
                                           fused_config=fused_config)
        self.stations = 0
        self.unused: dict[str, int] = {}
        self.fused_history: list[dict] = []
        self._last_fused = None
        self._time_offset = None  # (spec, used, estimate) of set_time_offset

    def set_time_offset(self, spec, used: float, estimate=None, *, reason: str | None = None) -> None:
        """Record the time offset the stations were paired with (:func:`time_offset_for`).

        The result then carries the ``time_offset_*`` keys, and the fused
        std of X includes the offset's uncertainty where it was estimated
        (``calib.time_offset.x_std_with_offset``).
        """
        self._time_offset = (spec, float(used), estimate, reason)

    # -- input ---------------------------------------------------------------------------------
    def add(self, t: float, cam2marker, gripper2base):
        """Add one station; return ``(new_calibration_or_None, fused_changed: bool)``."""
        cal = self.calibrator.add(t, cam2marker, gripper2base)
        self.stations += 1
        fused = self.calibrator.fused
        changed = fused is not None and fused is not self._last_fused
        if changed:
            self.fused_history.append(fused_entry(self.stations - 1, fused, self.cam2gripper_true))
            self._last_fused = fused
        return cal, changed

    def count_unused(self, reason: str, n: int = 1) -> None:
        """Count ``n`` frames not used, under ``reason`` (one of the ``*_KEY`` or a vision reason)."""
        if n:
            self.unused[reason] = self.unused.get(reason, 0) + int(n)

    def count_unused_from(self, skipped: dict) -> None:
        """Count every reason of a ``{reason: n}`` dict (as :func:`join_robot` returns)."""
        for reason, n in skipped.items():
            self.count_unused(reason, n)

    # -- output --------------------------------------------------------------------------------
    def result(self, extra: dict | None = None, *, final: bool = True) -> dict:
        """The result dict (session format, "Calibration result"), the same keys from every command.

        ``final`` (default): the end of a run; the fused estimate is that of
        every station as one batch (O(n) once). ``final=False``: an
        intermediate result of a live run, from the running estimate (O(1)).

        Raises
        ------
        HandeyeError
            "no calibration: <why>" when there is neither a fused estimate nor a calibration.
        """
        from irhandeye.calib.transforms import (matrix_to_quaternion_xyzw, rotation_error_deg, translation_error)
        from irhandeye.result_json import FORMAT

        cal = self.calibrator
        fused = cal.finish() if final else cal.fused
        if final and fused is not None:
            # the history ends with the reported estimate (the batch one, of the same stations)
            entry = fused_entry(self.stations - 1, fused, self.cam2gripper_true)
            if self.fused_history and self.fused_history[-1]["station"] == entry["station"]:
                self.fused_history[-1] = entry
            else:
                self.fused_history.append(entry)
            self._last_fused = fused
        calibrations = cal.calibrations
        if self.use_fused and fused is not None:
            X = np.asarray(fused.cam2gripper, dtype=float)
            source = "fused"
        elif calibrations:
            X = np.asarray(calibrations[-1].cam2gripper, dtype=float)
            source = "last calibration"
        else:
            why = cal.why_not()
            why_f = cal.fused_why_not()
            if self.use_fused and why_f and why_f not in why:
                why = f"{why}; fused estimate: {why_f}"
            raise HandeyeError(f"no calibration: {why}")
        unused = self.unused
        fused_block = {"std_rotation_deg": None, "std_translation_mm": None, "converged": None,
                       "stations_used": None}
        if fused is not None:
            fused_block = {"std_rotation_deg": _finite(fused.std_rotation_deg),
                           "std_translation_mm": _finite(fused.std_translation_mm),
                           "converged": bool(fused.converged), "stations_used": int(fused.stations_used),
                           "std_marker_rotation_deg": _finite(fused.std_marker_rotation_deg),
                           "std_marker_translation_mm": _finite(fused.std_marker_translation_mm),
                           "residual_rotation_deg": _finite(fused.residual_rotation_deg),
                           "residual_translation_mm": _finite(fused.residual_translation_mm)}
        else:
            fused_block["why_not"] = cal.fused_why_not()
        offset_keys = {}
        if self._time_offset is not None:
            from irhandeye.calib.time_offset import x_std_with_offset

            spec, used, est, why = self._time_offset
            offset_keys = time_offset_keys(spec, used, est, why)
            if fused is not None and est is not None and est.time_offset_s is not None:
                r, t = x_std_with_offset(fused.std_rotation_deg, fused.std_translation_mm, est)
                fused_block["std_rotation_deg"], fused_block["std_translation_mm"] = _finite(r), _finite(t)
                fused_block["std_includes_time_offset"] = True
        res = {
            "format": FORMAT,
            "setup": "eye-in-hand",
            "cam2gripper": X.tolist(),
            "translation_m": X[:3, 3].tolist(),
            "quaternion_xyzw": matrix_to_quaternion_xyzw(X).tolist(),
            "cam2gripper_source": source,
            "marker2base": None if fused is None else np.asarray(fused.marker2base).tolist(),
            "policy": self.policy,
            "rms": self.rms,
            "calibrations": len(calibrations),
            "frames_used": int(self.stations),
            "frames_skipped": int(sum(unused.get(k, 0) for k in DAMAGED_KEYS)),
            "frames_without_marker": int(sum(v for k, v in unused.items()
                                             if k not in DAMAGED_KEYS and k != OUTSIDE_KEY)),
            "frames_outside_robot_span": int(unused.get(OUTSIDE_KEY, 0)),
            "frames_unused_by_reason": {k: int(v) for k, v in sorted(unused.items())},
            "stations_rejected": cal.n_rejected,
            "stations_dropped": cal.stations_dropped() if fused is not None else [],
            "fused": fused_block,
            "fused_history": self.fused_history,
            "history": cal.history,
            **offset_keys,
        }
        if source == "last calibration":
            res["last_calibration"] = self._last_calibration_check(calibrations[-1], fused)
        if self.cam2gripper_true is not None:
            res["error_vs_truth"] = {"rotation_deg": rotation_error_deg(X, self.cam2gripper_true),
                                     "translation_mm": 1000.0 * translation_error(X, self.cam2gripper_true)}
        if self.setup == "eye-to-hand":
            res = _as_eye_to_hand(res)
        if extra:
            res.update(extra)
        return res

    @staticmethod
    def _last_calibration_check(c, fused) -> dict:
        """The per-calibration X's own A X = X B residual and its distance from the fused X."""
        from irhandeye.calib.transforms import rotation_error_deg, translation_error

        block = {"number": c.number, "stations": [c.station_i, c.station_j, c.station_k],
                 "motions": len(c.motions), "rms_rotation": _finite(c.rms_rotation),
                 "rms_translation": _finite(c.rms_translation),
                 "vs_fused_rotation_deg": None, "vs_fused_translation_mm": None, "vs_fused_sigmas": None}
        if fused is not None:
            dr = rotation_error_deg(c.cam2gripper, fused.cam2gripper)
            dt = 1000.0 * translation_error(c.cam2gripper, fused.cam2gripper)
            sig = max(dr / max(fused.std_rotation_deg, 1e-12), dt / max(fused.std_translation_mm, 1e-12))
            block.update(vs_fused_rotation_deg=dr, vs_fused_translation_mm=dt, vs_fused_sigmas=sig)
        return block


def _as_eye_to_hand(res: dict) -> dict:
    """An eye-in-hand result dict renamed for eye-to-hand: X is marker2gripper, M is cam2base (the main result)."""
    from irhandeye.calib.transforms import matrix_to_quaternion_xyzw

    out = {}
    for key, value in res.items():
        if key == "cam2gripper":
            out["marker2gripper"] = value
        elif key == "marker2base":
            out["cam2base"] = value
        elif key == "cam2gripper_source":
            out["marker2gripper_source"] = value
        else:
            out[key] = value
    out["setup"] = "eye-to-hand"
    Y = out.get("cam2base")
    if Y is not None:
        Y = np.asarray(Y, dtype=float)
        out["translation_m"] = Y[:3, 3].tolist()
        out["quaternion_xyzw"] = matrix_to_quaternion_xyzw(Y).tolist()
    else:
        out["translation_m"] = out["quaternion_xyzw"] = None
    return out


def format_summary(res: dict) -> str:
    """The human summary every command prints on stdout, from a result dict."""
    from irhandeye.calib.transforms import matrix_to_pose_vector, matrix_to_quaternion_xyzw

    eye_to_hand = res.get("setup") == "eye-to-hand"
    x_name, m_name = ("marker2gripper", "cam2base") if eye_to_hand else ("cam2gripper", "marker2base")
    X = np.asarray(res[x_name], dtype=float)
    pose = matrix_to_pose_vector(X)
    q = matrix_to_quaternion_xyzw(X).tolist() if eye_to_hand else res.get("quaternion_xyzw")
    lines = []
    without = res.get("frames_without_marker", 0)
    outside = res.get("frames_outside_robot_span", 0)
    total = res["frames_used"] + res["frames_skipped"] + without + outside
    lines.append(f"frames used   {res['frames_used']} of {total}: {without} without the marker, "
                 f"{res['frames_skipped']} damaged (skipped), {outside} outside the robot log")
    for reason, n in res.get("frames_unused_by_reason", {}).items():
        lines.append(f"  not used    {n:4d}  {reason}")
    fused = res.get("fused") or {}
    dropped = res.get("stations_dropped") or []
    if fused.get("stations_used") is not None:
        line = f"stations      {fused['stations_used']} in the fused estimate, {len(dropped)} dropped"
        worst = [d for d in dropped if d.get("rotation_deg") is not None]
        if worst:
            w = max(worst, key=lambda d: (d["rotation_deg"], d["translation_mm"] or 0.0))
            line += (f" (worst at t = {w['t']:g} s: {w['rotation_deg']:.3g} deg, "
                     f"{w['translation_mm']:.3g} mm)")
        elif dropped:
            line += f" ({dropped[0]['reason']})"
        lines.append(line)
    lines.append(f"policy        {res.get('policy', '?')}")
    lines.append(f"calibrations  {res.get('calibrations', 0)}")
    has_fused = fused.get("std_rotation_deg") is not None or fused.get("converged") is not None
    source = res.get(f"{x_name}_source") or ("fused" if has_fused else "last calibration")
    lines.append(f"{x_name:<13} ({'fused estimate' if source == 'fused' else source})")
    t_mm = pose[:3] * 1000.0
    lines.append(f"  translation [{t_mm[0]:.3f}, {t_mm[1]:.3f}, {t_mm[2]:.3f}] mm")
    lines.append(f"  rotvec      [{pose[3]:.6f}, {pose[4]:.6f}, {pose[5]:.6f}] rad "
                 f"({np.degrees(np.linalg.norm(pose[3:])):.4f} deg)")
    if q is not None:
        lines.append(f"  quat xyzw   [{q[0]:.6f}, {q[1]:.6f}, {q[2]:.6f}, {q[3]:.6f}]")

    def num(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    if has_fused:
        label = "std" if source == "fused" else "fused std"
        lines.append(f"  {label:<11} {num(fused.get('std_rotation_deg'), '.4f')} deg, "
                     f"{num(fused.get('std_translation_mm'), '.3f')} mm "
                     f"({fused.get('stations_used', '?')} stations)")
        lines.append(f"  converged   {'yes' if fused.get('converged') else 'no'}")
    last = res.get("last_calibration")
    if last:
        lines.append(f"  A X = X B   rms rotation {num(last.get('rms_rotation'), '.3g')}, "
                     f"rms translation {num(last.get('rms_translation'), '.3g')} m "
                     f"(calibration {last.get('number')}, {last.get('motions')} motions)")
        if last.get("vs_fused_sigmas") is not None:
            lines.append(f"  vs fused    {last['vs_fused_rotation_deg']:.4f} deg, "
                         f"{last['vs_fused_translation_mm']:.3f} mm ({last['vs_fused_sigmas']:.1f} fused std)")
            if last["vs_fused_sigmas"] > 3.0:
                lines.append(f"warning       the last calibration is {last['vs_fused_sigmas']:.1f} fused std from "
                             f"the fused X: two motions are a poor estimate; drop --no-fuse to use every station")
    if "time_offset_source" in res:
        lines.append(_time_offset_line(res))
    M = res.get(m_name)
    if M is not None:
        tm = np.asarray(M, dtype=float)[:3, 3] * 1000.0
        lines.append(f"{m_name:<13} translation [{tm[0]:.3f}, {tm[1]:.3f}, {tm[2]:.3f}] mm, std "
                     f"{num(fused.get('std_marker_rotation_deg'), '.4f')} deg, "
                     f"{num(fused.get('std_marker_translation_mm'), '.3f')} mm")
    err = res.get("error_vs_truth")
    if err:
        lines.append(f"error vs truth {err['rotation_deg']:.4f} deg, {err['translation_mm']:.3f} mm")
    return "\n".join(lines)


def _time_offset_line(res: dict) -> str:
    """The summary line of the time offset (robot_t = frame_t - offset)."""
    off, std, source = res.get("time_offset_s"), res.get("time_offset_std_s"), res.get("time_offset_source")
    if off is None:
        return f"time offset   not observable, 0 used ({res.get('time_offset_reason', '')})"
    if source == "given":
        return f"time offset   {off * 1e3:.3f} ms (given; robot_t = frame_t - offset)"
    est = res.get("time_offset_estimate_s", off)
    std_text = "" if std is None else f" +- {std * 1e3:.3f}"
    if not off:
        return f"time offset   0 used (estimated {est * 1e3:.3f}{std_text} ms, within 3 std of 0)"
    return f"time offset   {off * 1e3:.3f}{std_text} ms (estimated with X; robot_t = frame_t - offset)"
