"""``handeye replay SESSION --out RESULT.json [--policy NAME]``: track, then solve.

Runs the vision pipeline over every stereo frame of a recorded session, joins
each marker pose ``cam2marker`` with the gripper pose ``gripper2base`` of
``robot.csv`` at the frame's time, streams the pairs through the online
calibrator and writes the result JSON of the session format. Progress and
warnings go to stderr; the summary to stdout.

The join, the accounting of frames and the result are ``handeye.solving``'s,
the same as ``solve``'s and ``calibrate``'s.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import argparse
import sys

from handeye.options import add_reading_arguments, add_solve_arguments

HELP = "track a recorded session and calibrate from it (track + solve)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session directory (handeye-session/1)")
    parser.add_argument("--out", required=True, metavar="RESULT.json", help="result file to write")
    add_solve_arguments(parser)
    add_reading_arguments(parser, camera=False)
    parser.add_argument("--poses", metavar="POSES.csv", help="also write the per-frame marker poses (track format)")
    from handeye.cmd_track import add_vision_arguments

    add_vision_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr (warnings still)")


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def quiet_opencv() -> None:
    """Silence OpenCV's own log lines (a damaged PNG is reported once, by us)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


def run(args) -> int:
    from calib.files import check_not_an_input, check_output_path
    from calib.io import write_track_csv
    from handeye.result_json import write_result
    from handeye.options import reading_from_args
    from handeye.solving import (FRAMES_ROW_KEY, IMAGE_KEY, StreamSolver, apply_reading, check_names,
                                 format_summary, join_robot,
                                 time_offset_for)
    from robot.replay import read_robot_csv
    from vision.pipeline import prepare_pipeline
    from vision.session import load_session
    from vision.track import track_session

    check_names(args.policy, args.rms)  # bad names and paths fail before the long part
    check_output_path(args.out, "--out")
    if args.poses is not None:
        check_output_path(args.poses, "--poses")
    quiet_opencv()
    session = load_session(args.session)
    check_not_an_input(args.out, session.input_files(), "--out")
    if args.poses is not None:
        check_not_an_input(args.poses, session.input_files() + [args.out], "--poses")
    if args.rms == "truth" and session.truth is None:
        raise HandeyeError(f"--rms truth: {session.path} has no truth.yaml")
    reading = reading_from_args(args, setup_default=getattr(session, "setup", None) or "eye-in-hand")
    # the truth of the estimator's X: cam2gripper, or eye-to-hand marker2gripper (calib.conventions)
    truth_X = None if session.truth is None else session.truth.get(
        "marker2gripper" if reading.setup == "eye-to-hand" else "cam2gripper")
    solver = StreamSolver(args.policy, args.rms, cam2gripper_true=truth_X, use_fused=not args.no_fuse,
                          setup=reading.setup)
    robot = read_robot_csv(session.robot_csv, warn=lambda line: _stderr(f"warning: {line}"))

    n = len(session.frames)
    step = max(1, n // 10)

    def progress(done, total, row=None):
        if not args.quiet and (done % step == 0 or done == total):
            _stderr(f"track: {done}/{total} frames")

    if args.jobs is not None and args.jobs < 1:
        raise HandeyeError(f"--jobs: expected a positive number of decoding threads, got {args.jobs}")
    tracker = prepare_pipeline(session.rig, session.marker, backend=args.backend, frames=len(session.frames),
                               say=None if args.quiet else lambda line: _stderr(f"track: {line}"))
    log = track_session(session, progress=progress, warn=lambda line: _stderr(f"warning: {line}"), tracker=tracker,
                        jobs=args.jobs, quiet_native=True)
    if args.poses is not None:
        write_track_csv(args.poses, log.rows, "--poses")

    offset, offset_estimate = time_offset_for(args.time_offset, log.rows, robot.track, reading)
    solver.set_time_offset(args.time_offset, offset, offset_estimate)
    pairs, skipped = join_robot(log.rows, robot.track, time_offset=offset)
    solver.count_unused_from(skipped)
    # frames the tracker could not read have no row; its count includes damaged frames.csv rows
    solver.count_unused(FRAMES_ROW_KEY, session.frame_rows_skipped)
    solver.count_unused(IMAGE_KEY, log.frames_skipped - session.frame_rows_skipped)
    stations, checked = apply_reading(pairs, reading, max_offset_m=args.max_offset_m,
                                      what=f"{session.path}", warn=_stderr)
    for t, cam2marker, gripper2base in stations:
        solver.add(t, cam2marker, gripper2base)
    res = solver.result({"session": str(session.path), "robot_rows_skipped": robot.rows_skipped, **checked})
    write_result(args.out, res)
    print(format_summary(res))
    print(f"result        {args.out}")
    return 0
