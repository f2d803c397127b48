"""``handeye replay SESSION --out RESULT.json [--policy NAME]``: track, then solve.

``handeye replay SESSION... --out-dir DIR`` replays several sessions (a
fleet's periodic checks) into DIR (created if new, in an existing
directory), one result JSON each (``DIR/<session>.json``) and a
summary table (``DIR/summary.csv``, also printed), on ``--jobs N`` local
processes or, with ``--executor ray [--address ADDR]``, on a Ray cluster
(``handeye.executor``). A session that fails is one line in the table and
on stderr; the others go on (exit status 2 if any failed).

Runs the vision pipeline over every stereo frame of a recorded session, joins
each marker pose ``cam2marker`` with the gripper pose ``gripper2base`` of
``robot.csv`` at the frame's time, streams the pairs through the online
calibrator and writes the result JSON of the session format. Progress and
warnings go to stderr; the summary to stdout.

The join, the accounting of frames and the result are ``handeye.solving``'s,
the same as ``solve``'s and ``calibrate``'s.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import sys

from irhandeye.options import add_reading_arguments, add_solve_arguments

HELP = "track a recorded session and calibrate from it (track + solve)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", nargs="+", help="session directory (handeye-session/1)")
    parser.add_argument("--out", metavar="RESULT.json", help="result file to write (one session)")
    parser.add_argument("--out-dir", metavar="DIR",
                        help="several sessions: one DIR/<session>.json each and DIR/summary.csv; "
                             "--jobs sessions at a time (DIR is created if its parent exists)")
    parser.add_argument("--executor", default="local", choices=("local", "ray"),
                        help="with --out-dir: local processes (default) or a Ray cluster")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="with --executor ray: the cluster's address, as Ray's own (default: a local instance)")
    add_solve_arguments(parser)
    add_reading_arguments(parser, camera=False)
    parser.add_argument("--poses", metavar="POSES.csv", help="also write the per-frame marker poses (track format)")
    from irhandeye.cmd_track import add_file_arguments, add_vision_arguments

    add_vision_arguments(parser)
    add_file_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr (warnings still)")


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def quiet_opencv() -> None:
    """Silence OpenCV's own log lines (a damaged PNG is reported once, by us)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


def run(args) -> int:
    from irhandeye.formats.files import check_output_path

    if args.out_dir is not None or len(args.session) > 1:
        return _run_many(args)
    if args.out is None:
        raise HandeyeError("--out: expected a result file (or --out-dir DIR for several sessions)")
    if args.executor != "local" or args.address is not None:
        raise HandeyeError("--executor/--address: only with --out-dir (several sessions)")
    check_names_and_outputs(args)
    res = replay_session(args, args.session[0], args.out, args.poses)
    from irhandeye.solving import format_summary

    print(format_summary(res))
    print(f"result        {args.out}")
    return 0


def check_names_and_outputs(args) -> None:
    """What fails before the long part: names of the policy and signal, the output paths."""
    from irhandeye.formats.files import check_output_path
    from irhandeye.solving import check_names

    check_names(args.policy, args.rms)
    if args.out is not None:
        check_output_path(args.out, "--out")
    if args.poses is not None:
        check_output_path(args.poses, "--poses")
    if args.jobs is not None and args.jobs < 1:
        raise HandeyeError(f"--jobs: expected a positive number, got {args.jobs}")


def replay_session(args, session_path, out, poses=None) -> dict:
    """Track and solve one session, write its result to ``out``; return the result dict."""
    from irhandeye.formats.files import check_not_an_input
    from irhandeye.formats.track_csv import write_track_csv
    from irhandeye.guidance import View
    from irhandeye.result_json import write_result
    from irhandeye.options import reading_from_args
    from irhandeye.solving import FRAMES_ROW_KEY, IMAGE_KEY, StreamSolver, solve_stations
    from irhandeye.robot.replay import read_robot_csv
    from irhandeye.vision.pipeline import prepare_pipeline
    from irhandeye.vision.session import load_session
    from irhandeye.vision.track import track_session

    from irhandeye.cmd_track import session_with_files

    quiet_opencv()
    session, rig_file, marker_file = session_with_files(load_session(session_path), args)
    inputs = session.input_files() + [rig_file, marker_file]
    check_not_an_input(out, inputs, "--out")
    if poses is not None:
        check_not_an_input(poses, inputs + [out], "--poses")
    if args.rms == "truth" and session.truth is None:
        raise HandeyeError(f"--rms truth: {session.path} has no truth.yaml")
    reading = reading_from_args(args, setup_default=getattr(session, "setup", None) or "eye-in-hand")
    # the truth of the estimator's X: cam2gripper, or eye-to-hand marker2gripper (calib.conventions)
    truth_X = None if session.truth is None else session.truth.get(
        "marker2gripper" if reading.setup == "eye-to-hand" else "cam2gripper")
    solver = StreamSolver(args.policy, args.rms, cam2gripper_true=truth_X, use_fused=not args.no_fuse,
                          setup=reading.setup, tool_point_mm=getattr(args, "tool_point_mm", None))
    solver.view = View(session.rig, session.marker.points)  # the guide's candidates keep the marker in view
    robot = read_robot_csv(session.robot_csv, warn=lambda line: _stderr(f"warning: {line}"))

    n = len(session.frames)
    step = max(1, n // 10)

    def progress(done, total, row=None):
        if not args.quiet and (done % step == 0 or done == total):
            _stderr(f"track: {done}/{total} frames")

    tracker = prepare_pipeline(session.rig, session.marker, backend=args.backend, frames=len(session.frames),
                               say=None if args.quiet else lambda line: _stderr(f"track: {line}"))
    log = track_session(session, progress=progress, warn=lambda line: _stderr(f"warning: {line}"), tracker=tracker,
                        jobs=args.jobs, quiet_native=True, marker_file=getattr(args, "marker", None) or "marker.yaml",
                        initial=getattr(args, "marker", None), rig_file=getattr(args, "rig", None))
    if poses:
        write_track_csv(poses, log.rows, "--poses")

    # frames the tracker could not read have no row; its count includes damaged frames.csv rows
    files = {"rig_file": rig_file, "marker_file": marker_file}
    if log.layout_mismatch:
        files["layout_mismatch"] = log.layout_mismatch
    if log.cameras_swapped:
        files["cameras_swapped"] = log.cameras_swapped
    try:
        res = solve_stations(solver, log.rows, robot.track, reading, time_offset=args.time_offset,
                             unused={FRAMES_ROW_KEY: session.frame_rows_skipped,
                                     IMAGE_KEY: log.frames_skipped - session.frame_rows_skipped},
                             max_offset_m=args.max_offset_m, what=f"{session.path}", warn=_stderr,
                             extra={"session": str(session.path), "robot_rows_skipped": robot.rows_skipped,
                                    **files})
    except HandeyeError:
        if log.mismatch:  # the reason there are no stations
            raise HandeyeError(log.mismatch) from None
        raise
    if log.mismatch:  # some frames found the marker all the same
        _stderr(f"warning: {log.mismatch}")
    write_result(out, res, "--out")
    return res


#: Columns of the fleet's summary table (``--out-dir``).
SUMMARY_COLUMNS = ("session", "status", "frames_used", "stations_used", "stations_dropped", "calibrations",
                   "std_rotation_deg", "std_translation_mm", "converged", "translation_mm", "result")


def _replay_task(task: dict) -> dict:
    """One session of ``--out-dir`` (a module-level function: it runs in a worker process or on Ray)."""
    import argparse as _argparse

    args = _argparse.Namespace(**task["args"])
    row = {"session": task["session"], "result": task["out"]}
    try:
        res = replay_session(args, task["session"], task["out"])
    except (HandeyeError, OSError) as exc:
        return {**row, "status": f"error: {' '.join(str(exc).split())}"}
    fused = res.get("fused") or {}
    t_mm = [round(1e3 * v, 3) for v in res["translation_m"]]
    return {**row, "status": "ok", "frames_used": res["frames_used"], "stations_used": fused.get("stations_used"),
            "stations_dropped": len(res.get("stations_dropped") or []), "calibrations": res["calibrations"],
            "std_rotation_deg": fused.get("std_rotation_deg"), "std_translation_mm": fused.get("std_translation_mm"),
            "converged": fused.get("converged"), "translation_mm": " ".join(f"{v:g}" for v in t_mm)}


def _run_many(args) -> int:
    """``replay SESSION... --out-dir DIR``: the sessions on the executor, one result each, one table."""
    import csv
    import io
    from pathlib import Path

    from irhandeye.formats.files import check_output_path, write_text_atomic
    from irhandeye.executor import map_tasks

    if args.out_dir is None:
        raise HandeyeError("several sessions: expected --out-dir DIR (one result each), not --out")
    if args.out is not None or args.poses:
        raise HandeyeError("--out-dir: --out and --poses are for one session")
    if args.address is not None and args.executor != "ray":
        raise HandeyeError("--address: only with --executor ray")
    check_names_and_outputs(args)
    if not str(args.out_dir).strip():  # Path("") is ".": the results would land in the working directory
        raise HandeyeError("--out-dir: expected a directory name, got an empty one")
    out_dir = Path(args.out_dir)
    if not out_dir.exists() and not out_dir.is_symlink():  # a new directory, in one that exists
        if not out_dir.parent.is_dir():
            raise HandeyeError(f"--out-dir: {out_dir} does not exist, nor does its parent {out_dir.parent}: "
                               f"expected a directory or a new one in an existing directory")
        try:
            out_dir.mkdir()
        except OSError as exc:
            raise HandeyeError(f"--out-dir: cannot create {out_dir} ({exc.strerror or exc})") from None
    if not out_dir.is_dir():
        raise HandeyeError(f"--out-dir: {out_dir} is not a directory")
    names: dict[str, int] = {}
    tasks = []
    plain = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    plain.update(quiet=True, jobs=1)  # one decoding thread per session: the sessions are the parallel work
    for session in args.session:
        base = Path(session).resolve().name or "session"
        k = names[base] = names.get(base, 0) + 1
        out = out_dir / (f"{base}.json" if k == 1 else f"{base}-{k}.json")
        check_output_path(out, "--out-dir")
        tasks.append({"session": str(session), "out": str(out), "args": plain})

    def progress(done, total):
        if not args.quiet:
            _stderr(f"replay: {done}/{total} sessions")

    rows = map_tasks(_replay_task, tasks, executor=args.executor, jobs=args.jobs or 0, address=args.address,
                     on_result=progress)
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_COLUMNS})
    write_text_atomic(out_dir / "summary.csv", text.getvalue(), "--out-dir")
    print(f"{'session':<40} {'status':<8} {'used':>5} {'drop':>5} {'std deg':>8} {'std mm':>7}  result")
    for r in rows:
        ok = r["status"] == "ok"
        print(f"{r['session'][-40:]:<40} {'ok' if ok else 'error':<8} "
              f"{r.get('stations_used') or 0:>5} {r.get('stations_dropped') or 0:>5} "
              f"{(r.get('std_rotation_deg') or float('nan')):>8.4f} {(r.get('std_translation_mm') or float('nan')):>7.3f}  "
              f"{r['result'] if ok else r['status']}")
    failed = [r for r in rows if r["status"] != "ok"]
    for r in failed:
        _stderr(f"handeye replay: {r['session']}: {r['status']}")
    print(f"summary       {out_dir / 'summary.csv'} ({len(rows) - len(failed)} of {len(rows)} sessions calibrated)")
    return 2 if failed else 0
