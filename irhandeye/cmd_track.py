"""``handeye track SESSION --out POSES.csv``: the vision pipeline alone."""

from __future__ import annotations

import sys
import time

from irhandeye.calib.errors import HandeyeError

HELP = "find the marker in every stereo frame of a session and write the camera poses (track CSV)"


def add_arguments(parser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session directory (handeye-session/1)")
    parser.add_argument("--out", required=True, metavar="POSES.csv",
                        help="output CSV: t,ok,x,y,z,rx,ry,rz,residual_m (cam2marker per frame)")
    add_vision_arguments(parser)
    add_file_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def add_file_arguments(parser) -> None:
    """``--rig`` and ``--marker``: other files than the session's own (shared with ``replay``)."""
    parser.add_argument("--rig", metavar="RIG.yaml", default=None,
                        help="stereo calibration to use instead of the session's rig.yaml")
    parser.add_argument("--marker", metavar="MARKER.yaml", default=None,
                        help="LED layout to use instead of the session's marker.yaml (e.g. one learned by "
                             "handeye marker)")


def session_with_files(session, args):
    """The session with ``--rig``/``--marker`` in place of its own files; and the two files used."""
    import dataclasses

    from irhandeye.vision.marker import load_marker
    from irhandeye.vision.rig import load_rig

    rig_file, marker_file = session.path / "rig.yaml", session.path / "marker.yaml"
    changes = {}
    for opt, value in (("--rig", getattr(args, "rig", None)), ("--marker", getattr(args, "marker", None))):
        if value is not None and not str(value).strip():
            raise HandeyeError(f"{opt}: expected a file, got an empty value")
    if getattr(args, "rig", None):
        rig_file = args.rig
        changes["rig"] = load_rig(args.rig, rectified=session.rectified)
    if getattr(args, "marker", None):
        marker_file = args.marker
        changes["marker"] = load_marker(args.marker)
    return (dataclasses.replace(session, **changes) if changes else session), str(rig_file), str(marker_file)


def add_vision_arguments(parser) -> None:
    """``--jobs`` and ``--backend``, shared with ``replay``."""
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="threads decoding the images (default: all cores)")
    parser.add_argument("--backend", default="auto", choices=("auto", "compiled", "numpy"),
                        help="vision kernels: auto (default: compiled when cached, numpy while they compile "
                             "in the background), compiled, or numpy")


def run(args) -> int:
    from irhandeye.vision.session import load_session
    from irhandeye.vision.pipeline import prepare_pipeline
    from irhandeye.formats.files import check_not_an_input, check_output_path
    from irhandeye.formats.track_csv import write_track_csv
    from irhandeye.vision.track import track_session

    check_output_path(args.out, "--out")
    session, rig_file, marker_file = session_with_files(load_session(args.session), args)
    check_not_an_input(args.out, session.input_files() + [rig_file, marker_file], "--out")
    total = len(session.frames)
    step = max(1, total // 10)
    t0 = time.monotonic()
    ok = [0]

    def progress(done, n, row):
        if row is not None and row.ok:
            ok[0] += 1
        if not args.quiet and (done % step == 0 or done == n):
            print(f"track: {done}/{n} frames, {ok[0]} with the marker", file=sys.stderr)

    say = None if args.quiet else (lambda line: print(f"track: {line}", file=sys.stderr))
    if args.jobs is not None and args.jobs < 1:
        raise HandeyeError(f"--jobs: expected a positive number of decoding threads, got {args.jobs}")
    tracker = prepare_pipeline(session.rig, session.marker, say=say, backend=args.backend,
                               frames=len(session.frames))
    log = track_session(session, progress=progress, tracker=tracker, jobs=args.jobs, quiet_native=True,
                        marker_file=args.marker or "marker.yaml", initial=args.marker, rig_file=args.rig)
    write_track_csv(args.out, log.rows)
    dt = time.monotonic() - t0
    print(
        f"track: {log.frames_ok} of {len(log.rows)} frames with the marker, {log.frames_skipped} skipped, "
        f"{dt:.1f} s -> {args.out} (rig {rig_file}, marker {marker_file})",
        file=sys.stderr,
    )
    if log.mismatch:
        print(f"track: warning: {log.mismatch}", file=sys.stderr)
    truth = session.path / "truth_frames.csv"
    if truth.is_file() and not args.quiet:  # a rendered session: how far the poses are from the true ones
        print(_vs_truth(log.rows, truth), file=sys.stderr)
    return 0


def _vs_truth(rows, truth_csv) -> str:
    """One line: the 95th percentiles of the poses' rotation and translation errors against truth_frames.csv."""
    import numpy as np

    from irhandeye.calib.transforms import rotation_error_deg, translation_error
    from irhandeye.formats.truth_csv import read_truth_frames_csv

    t_true, P_true = read_truth_frames_csv(truth_csv)
    index = {float(t): k for k, t in enumerate(t_true)}
    rot, trans = [], []
    for r in rows:
        k = index.get(float(r.t))
        if r.ok and k is not None:
            rot.append(rotation_error_deg(r.cam2marker, P_true[k]))
            trans.append(1e3 * translation_error(r.cam2marker, P_true[k]))
    if not rot:
        return f"track: no pose to compare with {truth_csv}"
    return (f"track: vs {truth_csv.name} (a rendered session): p95 {np.percentile(rot, 95):.4f} deg, "
            f"{np.percentile(trans, 95):.3f} mm over {len(rot)} poses")
