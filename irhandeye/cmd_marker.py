"""``handeye marker SESSION --out marker.yaml [--initial marker.yaml]``: the LED layout learned from tracked frames.

A tool-definition step: from a session in which the marker is seen from many
directions (a short wave of it in front of the cameras, or any recorded
session), every LED is triangulated in every frame, identified against the
initial layout, and the layout and the frame poses are refined together by
bundle adjustment on the reprojection errors (``vision.marker_learning``).
The learned layout keeps the initial marker frame (a rigid re-alignment to
the initial points).
"""

from __future__ import annotations

import sys
import time

from irhandeye.calib.errors import HandeyeError

HELP = "learn the marker's LED layout from a session's frames (bundle adjustment) and write marker.yaml"

EPILOG = ("The start (--initial, default the session's marker.yaml) needs the LED count and the LED positions "
          "measured roughly (calipers, a drawing: within --tolerance-mm per LED, 2 mm by default), in the marker "
          "frame the result should keep. The session must see the marker from several directions: at least "
          "10 frames with the marker, viewing directions spread over 20 deg or more.")


def add_arguments(parser) -> None:
    parser.epilog = EPILOG
    parser.add_argument("session", metavar="SESSION", help="session directory (handeye-session/1)")
    parser.add_argument("--out", required=True, metavar="MARKER.yaml", help="learned layout to write")
    parser.add_argument("--initial", metavar="MARKER.yaml", default=None,
                        help="the start: LED count and roughly measured positions (default: the session's "
                             "marker.yaml)")
    parser.add_argument("--rig", metavar="RIG.yaml", default=None,
                        help="stereo calibration to use instead of the session's rig.yaml")
    parser.add_argument("--tolerance-mm", type=float, default=2.0, metavar="MM",
                        help="how far each LED of the start may be from its true position (default 2)")
    parser.add_argument("--min-frames", type=int, default=10, metavar="N",
                        help="fewest frames with the marker (default 10)")
    parser.add_argument("--min-spread-deg", type=float, default=20.0, metavar="DEG",
                        help="smallest spread of the viewing directions (default 20)")
    parser.add_argument("--name", default=None, help="name of the learned marker (default: the start's)")
    parser.add_argument("--jobs", type=int, default=None, metavar="N", help="threads decoding the images")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args) -> int:
    import math

    import numpy as np

    from irhandeye.formats.files import check_not_an_input, check_output_path
    from irhandeye.vision.marker import load_marker, write_marker_yaml
    from irhandeye.vision.marker_learning import LearnConfig, learn_layout, observe_frames
    from irhandeye.vision.rig import load_rig
    from irhandeye.vision.session import load_session
    from irhandeye.vision.track import native_stderr_silenced, read_frame_pairs

    check_output_path(args.out, "--out")
    for opt, value in (("--initial", args.initial), ("--rig", args.rig)):
        if value is not None and not str(value).strip():
            raise HandeyeError(f"{opt}: expected a file, got an empty value")
    if not (math.isfinite(args.tolerance_mm) and 0 < args.tolerance_mm <= 20):
        raise HandeyeError(f"--tolerance-mm: expected a number in (0, 20] mm, got {args.tolerance_mm!r}")
    if args.min_frames < 3:
        raise HandeyeError(f"--min-frames: expected at least 3, got {args.min_frames}")
    if not (math.isfinite(args.min_spread_deg) and 0 <= args.min_spread_deg <= 180):
        raise HandeyeError(f"--min-spread-deg: expected a number in [0, 180], got {args.min_spread_deg!r}")
    if args.jobs is not None and args.jobs < 1:
        raise HandeyeError(f"--jobs: expected a positive number of decoding threads, got {args.jobs}")
    session = load_session(args.session)
    initial_file = args.initial or str(session.path / "marker.yaml")
    initial = load_marker(initial_file)
    rig = session.rig if args.rig is None else load_rig(args.rig, rectified=session.rectified)
    rig_file = args.rig or str(session.path / "rig.yaml")
    inputs = session.input_files() + [initial_file, rig_file]
    check_not_an_input(args.out, inputs, "--out")
    config = LearnConfig(tolerance_m=args.tolerance_mm * 1e-3, min_frames=args.min_frames,
                         min_view_spread_deg=args.min_spread_deg)
    t0 = time.monotonic()
    n = len(session.frames)
    step = max(1, n // 10)

    def progress(done, total):
        if not args.quiet and (done % step == 0 or done == total):
            print(f"marker: {done}/{total} frames read", file=sys.stderr)

    with native_stderr_silenced():
        pairs = read_frame_pairs(session.frames, jobs=args.jobs, expected_size=tuple(rig.image_size))
        frames = observe_frames(pairs, rig, initial, progress=progress, total=n)
    learned = learn_layout(frames, initial, rig, config=config, name=args.name)
    dt = time.monotonic() - t0
    comments = [f"learned by handeye marker from {session.path}: {learned.frames_used} frames, "
                f"views spread over {learned.view_spread_deg:.0f} deg, reprojection rms {learned.rms_px:.3f} px",
                f"start: {initial_file} (marker frame kept: rigidly re-aligned to its points)"]
    write_marker_yaml(args.out, learned.marker, comments=comments)
    print(f"start         {initial_file} ({initial.n} LEDs), rig {rig_file}")
    print(f"frames used   {learned.frames_used} of {learned.frames_total} read ({learned.frames_identified} with "
          f"the marker identified; {learned.observations_dropped} LED observations dropped as outliers)")
    print(f"views         spread over {learned.view_spread_deg:.1f} deg")
    print(f"reprojection  rms {learned.rms_px:.4f} px (start {learned.initial_rms_px:.4f} px, "
          f"the start's layout registered)")
    print("LED   correction [x, y, z] mm          |corr| mm   residual px   residual mm   frames")
    for k in range(initial.n):
        c = learned.correction_m[k] * 1e3
        print(f"{k:3d}   [{c[0]:8.3f}, {c[1]:8.3f}, {c[2]:8.3f}]   {np.linalg.norm(c):9.3f}   "
              f"{learned.residual_px[k]:11.4f}   {learned.residual_m[k] * 1e3:11.4f}   {learned.led_frames[k]:6d}")
    print(f"layout        {args.out} ({dt:.1f} s); use it with: handeye replay {session.path} --marker {args.out} "
          f"--out result.json")
    return 0
