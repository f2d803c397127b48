"""``handeye replay SESSION --out RESULT.json [--policy NAME]``: track, then solve.

Runs the vision pipeline over every stereo frame of a recorded session, joins
each marker pose ``cam2marker`` with the gripper pose ``gripper2base`` of
``robot.csv`` at the frame's time, streams the pairs through the online
calibrator and writes the result JSON of the session format. Progress and
warnings go to stderr; the summary to stdout.

Every frame not used is counted once, with its reason in
``frames_unused_by_reason``, and in one of three totals, as ``handeye solve``
counts them: ``frames_skipped`` (damaged: a bad ``frames.csv`` row, an
unreadable, missing, wrong-size or wrong-depth image, or -- in a stop-and-go
session, where every frame has a robot row of its own ``t`` -- a frame whose
robot row was damaged: its pose is never interpolated between two stations),
``frames_without_marker`` (the vision pipeline found no sure marker pose) and
``frames_outside_robot_span`` (no robot pose at the frame's time: outside the
robot log or inside a gap). ``frames_used`` plus the three is the number of
frames in ``frames.csv``.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import argparse
import sys

HELP = "track a recorded session and calibrate from it (track + solve)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session directory (handeye-session/1)")
    parser.add_argument("--out", required=True, metavar="RESULT.json", help="result file to write")
    add_solve_arguments(parser)
    parser.add_argument("--poses", metavar="POSES.csv", help="also write the per-frame marker poses (track format)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr (warnings still)")


def add_solve_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", default="adaptive", metavar="NAME",
                        help="motion selection policy: shi, adaptive (the paper's, default) or "
                             "adaptive+ (improved); the fused X uses every station whatever the policy")
    parser.add_argument("--rms", default="residual", metavar="NAME",
                        help="RMS signal driving the adaptive thresholds: residual (default), paper, "
                             "or truth (replay of a synthetic session with truth.yaml)")


STOPGO_KEY = "no robot row at the frame time (stop-and-go)"
OUTSIDE_KEY = "no robot pose at the frame time (outside the log or in a gap)"
FRAMES_ROW_KEY = "damaged frames.csv row"
IMAGE_KEY = "damaged image (unreadable, missing, wrong size or depth)"
DAMAGED_KEYS = (STOPGO_KEY, FRAMES_ROW_KEY, IMAGE_KEY)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def check_names(policy: str, rms: str) -> None:
    """One-line ValueError for an unknown policy or RMS signal name."""
    from calib.online import POLICIES
    from calib.residuals import RMS_SIGNALS

    if policy not in POLICIES:
        raise HandeyeError(f"--policy: unknown policy {policy!r}, expected one of {', '.join(POLICIES)}")
    if rms not in RMS_SIGNALS:
        raise HandeyeError(f"--rms: unknown signal {rms!r}, expected one of {', '.join(RMS_SIGNALS)}")


def make_calibrator(policy: str, rms: str, cam2gripper_true=None):
    """An ``OnlineCalibrator`` for ``policy``; unknown names are a one-line ValueError.

    ``cam2gripper_true`` (a synthetic session's truth) only adds each
    calibration's error to ``history``; the selection never sees it unless
    ``rms == "truth"``.
    """
    from calib.online import OnlineCalibrator

    check_names(policy, rms)
    if rms == "truth" and cam2gripper_true is None:
        raise HandeyeError("--rms truth needs the true cam2gripper (a synthetic session's truth.yaml)")
    return OnlineCalibrator(policy=policy, rms=rms, cam2gripper_true=cam2gripper_true)


def fused_entry(station: int, fused, cam2gripper_true=None) -> dict:
    """One ``fused_history`` entry: the fused X once station ``station`` (0-based) was added.

    With ``cam2gripper_true`` (a synthetic session's truth) the entry also
    holds the error against it, ``error_rotation_deg`` and ``error_translation_mm``.
    """
    from calib.transforms import (matrix_to_pose_vector, matrix_to_quaternion_xyzw, rotation_error_deg,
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


class StreamSolver:
    """Feed (t, cam2marker, gripper2base) to an ``OnlineCalibrator`` and keep what the result needs.

    Used by ``replay`` (offline) and ``calibrate`` (live); records
    ``fused_history``, one entry per station at which the fused X changed.
    """

    def __init__(self, policy: str = "adaptive", rms: str = "residual", *, cam2gripper_true=None) -> None:
        self.policy = policy
        self.cam2gripper_true = cam2gripper_true
        self.calibrator = make_calibrator(policy, rms, cam2gripper_true)
        self.stations = 0
        self.fused_history: list[dict] = []
        self._last_fused = None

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

    def result(self, *, frames_used: int, unused: dict, extra: dict | None = None) -> dict:
        """The result JSON: the calibrator's fields plus the frame counts (see the module docstring).

        ``unused`` maps a reason to its number of frames; reasons other than
        the damaged and outside-the-robot-log ones count as without the marker.
        """
        res = dict(self.calibrator.result())
        res["frames_used"] = int(frames_used)
        res["frames_skipped"] = int(sum(unused.get(k, 0) for k in DAMAGED_KEYS))
        res["frames_without_marker"] = int(sum(v for k, v in unused.items()
                                               if k not in DAMAGED_KEYS and k != OUTSIDE_KEY))
        res["frames_outside_robot_span"] = int(unused.get(OUTSIDE_KEY, 0))
        res["frames_unused_by_reason"] = {k: int(v) for k, v in sorted(unused.items())}
        res["policy"] = self.policy
        res["fused_history"] = self.fused_history
        if extra:
            res.update(extra)
        return res


def _reason_key(reason: str) -> str:
    """Group reasons: the part before the first ':' or '(' (numbers vary per frame)."""
    key = reason.split(":")[0].split("(")[0].strip()
    return key or "unknown"


def join_robot(rows, robot_track, *, stopgo: bool | None = None):
    """Pair marker poses with gripper poses by time.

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

    Returns
    -------
    (pairs, skipped) : list of (t, cam2marker, gripper2base) and dict reason -> count.
    """
    import numpy as np

    from robot.track import OutOfSpanError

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
            key = "marker not found" if not r.reason else _reason_key(r.reason)
            skipped[key] = skipped.get(key, 0) + 1
            continue
        if stopgo and not exact(r.t):
            key = STOPGO_KEY
            skipped[key] = skipped.get(key, 0) + 1
            continue
        try:
            pose = robot_track.pose_at(r.t)
        except OutOfSpanError:
            key = OUTSIDE_KEY
            skipped[key] = skipped.get(key, 0) + 1
            continue
        pairs.append((r.t, r.cam2marker, pose))
    return pairs, skipped


def format_summary(res: dict, *, truth=None, n_frames: int | None = None) -> str:
    """The human summary printed on stdout."""
    import numpy as np

    from calib.transforms import matrix_to_pose_vector, rotation_error_deg, translation_error

    X = np.asarray(res["cam2gripper"], dtype=float)
    pose = matrix_to_pose_vector(X)
    q = res.get("quaternion_xyzw")
    lines = []
    without = res.get("frames_without_marker", 0)
    outside = res.get("frames_outside_robot_span", 0)
    total = res["frames_used"] + res["frames_skipped"] + without + outside
    lines.append(f"frames        {res['frames_used']} used of {total}: {without} without the marker, "
                 f"{res['frames_skipped']} damaged (skipped), {outside} outside the robot log")
    for reason, n in res.get("frames_unused_by_reason", {}).items():
        lines.append(f"  not used    {n:4d}  {reason}")
    lines.append(f"policy        {res.get('policy', '?')}")
    lines.append(f"calibrations  {res.get('calibrations', 0)}")
    fused = res.get("fused") or {}
    if fused.get("std_rotation_deg") is None and fused.get("converged") is None:
        fused = {}
    source = "fused estimate" if fused else "last calibration"
    lines.append(f"cam2gripper   ({source})")
    t_mm = pose[:3] * 1000.0
    lines.append(f"  translation [{t_mm[0]:.3f}, {t_mm[1]:.3f}, {t_mm[2]:.3f}] mm")
    lines.append(f"  rotvec      [{pose[3]:.6f}, {pose[4]:.6f}, {pose[5]:.6f}] rad "
                 f"({np.degrees(np.linalg.norm(pose[3:])):.4f} deg)")
    if q is not None:
        lines.append(f"  quat xyzw   [{q[0]:.6f}, {q[1]:.6f}, {q[2]:.6f}, {q[3]:.6f}]")
    if fused:
        def num(v, fmt):
            return "n/a" if v is None else format(v, fmt)

        lines.append(f"  std         {num(fused.get('std_rotation_deg'), '.4f')} deg, "
                     f"{num(fused.get('std_translation_mm'), '.3f')} mm "
                     f"({fused.get('stations_used', '?')} stations)")
        lines.append(f"  converged   {'yes' if fused.get('converged') else 'no'}")
    if truth is not None:
        true_X = np.asarray(truth["cam2gripper"], dtype=float)
        lines.append(f"vs truth.yaml {rotation_error_deg(X, true_X):.4f} deg, "
                     f"{translation_error(X, true_X) * 1000.0:.3f} mm")
    return "\n".join(lines)


def quiet_opencv() -> None:
    """Silence OpenCV's own log lines (a damaged PNG is reported once, by us)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


def write_result(path, res: dict) -> None:
    """Write the result JSON atomically (``calib.io.write_result_json``: temporary file, then rename)."""
    from calib.io import write_result_json

    write_result_json(path, res)


def run(args) -> int:
    from robot.replay import read_robot_csv
    from vision.session import load_session
    from vision.pipeline import prepare_pipeline
    from vision.track import track_session, write_track_csv

    check_names(args.policy, args.rms)  # a bad name fails before the long part
    quiet_opencv()
    session = load_session(args.session)
    if args.rms == "truth" and session.truth is None:
        raise HandeyeError(f"--rms truth: {session.path} has no truth.yaml")
    robot = read_robot_csv(session.robot_csv, warn=lambda line: _stderr(f"warning: {line}"))

    n = len(session.frames)
    step = max(1, n // 10)

    def progress(done, total, row=None):
        if not args.quiet and (done % step == 0 or done == total):
            _stderr(f"track: {done}/{total} frames")

    prepare_pipeline(session.rig, session.marker, say=None if args.quiet else lambda line: _stderr(f"track: {line}"))
    log = track_session(session, progress=progress, warn=lambda line: _stderr(f"warning: {line}"))
    if args.poses:
        write_track_csv(args.poses, log.rows)

    pairs, skipped = join_robot(log.rows, robot.track)
    # frames the tracker could not read have no row; its count includes damaged frames.csv rows
    if session.frame_rows_skipped:
        skipped[FRAMES_ROW_KEY] = session.frame_rows_skipped
    damaged_images = log.frames_skipped - session.frame_rows_skipped
    if damaged_images:
        skipped[IMAGE_KEY] = damaged_images
    truth_X = None if session.truth is None else session.truth["cam2gripper"]
    solver = StreamSolver(args.policy, args.rms, cam2gripper_true=truth_X)
    for t, cam2marker, gripper2base in pairs:
        solver.add(t, cam2marker, gripper2base)
    res = solver.result(frames_used=len(pairs), unused=skipped,
                        extra={"session": str(session.path), "robot_rows_skipped": robot.rows_skipped})
    write_result(args.out, res)
    print(format_summary(res, truth=session.truth))
    print(f"result        {args.out}")
    return 0
