"""``handeye calibrate --out RESULT.json --robot URL --left SRC --right SRC --rig RIG --marker MARKER``.

``record`` with the online calibrator running on every frame: each stereo
frame is tracked as it arrives, paired with the robot pose at its time and
added to the calibrator. Every new calibration and every change of the fused
estimate is printed on stdout; the run stops when the fused uncertainty is
below both targets (``--target-rotation-deg`` and ``--target-translation-mm``)
and the estimate has converged, when the cameras end, after ``--max-frames``,
or on Ctrl-C. The result is written atomically (temporary file, then rename)
after every fused update and once more at the end, so an interrupted run
leaves the last good result. ``--session DIR`` records the session too.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import os
import sys
import time

HELP = "calibrate live: record, track and calibrate each frame until the uncertainty target is met"

#: calibrate: after this many frames in a row without the marker, each is also tracked with the two
#: images exchanged; after SWAP_FRAMES such frames found so, the run stops and names the fix.
SWAP_CHECK_AFTER = 3
SWAP_FRAMES = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from irhandeye.cmd_record import add_capture_arguments
    from irhandeye.options import add_reach_arguments, add_reading_arguments, add_solve_arguments

    parser.add_argument("--out", required=True, metavar="RESULT.json", help="result file to write")
    parser.add_argument("--session", metavar="DIR", help="also record the session into DIR (new or empty)")
    parser.add_argument("--description", default="", help="free text for session.yaml (with --session)")
    parser.add_argument("--target-rotation-deg", type=float, default=0.05, metavar="DEG",
                        help="stop when the fused rotation std is below this (default 0.05)")
    parser.add_argument("--target-translation-mm", type=float, default=0.5, metavar="MM",
                        help="stop when the fused translation std is below this (default 0.5)")
    parser.add_argument("--min-calibrations", type=int, default=0, metavar="N",
                        help="do not stop before N per-pair calibrations (default 0: the fused "
                             "estimate alone decides)")
    parser.add_argument("--guide", action="store_true",
                        help="after each station, print the next motion that most reduces X's std (in view, "
                             "within --reach-m and --max-tilt-deg of where the robot is)")
    add_reach_arguments(parser, whose="where the robot is (the guide's moves)")
    add_solve_arguments(parser)
    add_reading_arguments(parser, camera=False)
    add_capture_arguments(parser)


def _say(line: str) -> None:
    print(f"calibrate: {line}", file=sys.stderr, flush=True)


def run(args) -> int:
    import numpy as np

    from irhandeye.calib.transforms import matrix_to_pose_vector
    from irhandeye.cmd_record import (check_image_size, close_inputs, install_stop_handlers, loop_config,
                                    open_inputs, session_recorder, stop_reason)
    from irhandeye.formats.files import check_output_path
    from irhandeye.result_json import write_result
    from irhandeye.calib.conventions import check_reading
    from irhandeye.options import check_message, reading_from_args
    from irhandeye.calib.time_offset import x_std_with_offset
    from irhandeye.solving import IMAGE_KEY, LivePairing, StreamSolver, format_summary, reason_key
    from irhandeye.capture import StopFlag, capture_frames
    from irhandeye.recorder import check_session_path
    from irhandeye.vision.pipeline import prepare_pipeline, swapped_views_line

    import math

    for name in ("target_rotation_deg", "target_translation_mm"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise HandeyeError(f"--{name.replace('_', '-')}: expected a positive finite number, got {value}")
    if args.min_calibrations < 0:
        raise HandeyeError(f"--min-calibrations: expected an integer >= 0, got {args.min_calibrations}")
    check_output_path(args.out, "--out")  # before the robot and the cameras are opened
    if args.session is not None:
        check_session_path(args.session)
    reading = reading_from_args(args)
    # the fused estimate's `converged` is the user's targets reached by an estimate that has stopped moving
    from irhandeye.calib.fused import FusedConfig

    fused_config = FusedConfig(target_std_rotation_deg=args.target_rotation_deg,
                               target_std_translation_mm=args.target_translation_mm)
    from irhandeye.guidance import Reach, View, guide_entry, guide_line

    reach = Reach(args.reach_m, args.max_tilt_deg)

    def new_solver():
        s = StreamSolver(args.policy, args.rms, use_fused=not args.no_fuse, setup=reading.setup,
                         fused_config=fused_config, tool_point_mm=args.tool_point_mm)
        s.use_covariances(True)  # the vision pipeline gives every pose its covariance: each station weighted by it
        s.reach = reach
        return s

    solver = new_solver()
    last_guide = -float("inf")
    # what the robot's poses are (--robot-poses, --robot-units, --setup) is checked against the
    # stations as they come, on a doubling schedule (O(1) amortised), and once more at the end
    raw_P, raw_Q, next_check, checked = [], [], 16, False
    last_write = -float("inf")
    cfg = loop_config(args)
    pairing = LivePairing(args.time_offset, cfg.mode, reading)  # the robot pose at t - offset (--time-offset)
    tracker = None

    def prepare(rig, marker):
        # the vision kernels compile on the first run of an install (~20 s): now, not at the first frame
        nonlocal tracker
        tracker = prepare_pipeline(rig, marker, say=_say)
        solver.view = View(rig, marker.points)  # the guide's candidates keep every LED in both views

    rig, marker, feed, cameras = open_inputs(args, prepare)
    stop = StopFlag()
    old = install_stop_handlers(stop, "calibrate")
    rec = None
    used, n_frames = 0, 0
    lost_in_a_row = swapped = 0  # frames without the marker since the last with it; of them, found swapped
    written = False
    damaged_counted = 0

    def check(reading):
        nonlocal checked
        c = check_reading(np.array(raw_P), np.array(raw_Q), reading, max_offset_m=args.max_offset_m)
        if not c.refused:
            checked = True
            return
        stop.set("the robot's poses contradict what was said of them")
        note = ""
        if written:  # an X made under a reading the data contradict is not left behind
            try:
                os.unlink(args.out)
                note = f" ({args.out}, written under that reading, was removed)"
            except OSError:
                pass
        raise HandeyeError(check_message(c, "the robot's poses") + note)

    def result(final=True):
        nonlocal damaged_counted
        new = cameras.frames_damaged - damaged_counted  # pairs the cameras skipped as damaged
        if new:
            solver.count_unused(IMAGE_KEY, new)
            damaged_counted += new
        pairing.set_on(solver)
        return solver.result({"session": args.session, "robot": args.robot, "rig_file": str(args.rig),
                              "marker_file": str(args.marker)}, final=final)

    try:
        if args.session:
            rec = session_recorder(args, cfg)
        for frame in capture_frames(feed, cameras, cfg, stop, progress=_say):
            n_frames += 1
            check_image_size(frame, rig, frame.index)
            if rec is not None:
                rec.add_frame(frame.t, frame.left, frame.right, robot=frame.robot_rows)
            fr = tracker.process(frame.left, frame.right)
            if not fr.ok:
                solver.count_unused(reason_key(fr.reason))
                _say(f"frame {frame.index + 1}: no marker ({fr.reason})")
                lost_in_a_row += 1
                # cameras renumbered (USB): the marker is there with the two images exchanged
                if lost_in_a_row >= SWAP_CHECK_AFTER and tracker.process(frame.right, frame.left).ok:
                    swapped += 1
                    if swapped >= SWAP_FRAMES:
                        stop.set("the cameras look exchanged")
                        raise HandeyeError(swapped_views_line(swapped, lost_in_a_row - SWAP_CHECK_AFTER + 1,
                                                              "exchange --left and --right"))
                continue
            lost_in_a_row = swapped = 0
            used += 1
            raw_P.append(fr.cam2marker)
            raw_Q.append(frame.gripper2base)
            if used >= next_check:
                check(reading)
                next_check *= 2
            # the estimator's poses (and covariances), at t - offset
            ready, rebuild = pairing.add_frame(frame, fr.cam2marker, fr.covariance_px2)
            if rebuild:  # a new offset: the stations paired again (at a doubling of the frames: O(1) amortised)
                est = pairing.estimate
                _say(f"time offset {pairing.offset_s * 1e3:.3f} ms (std {est.time_offset_std_s * 1e3:.3f} ms) "
                     f"after {used} frames: the stations paired again")
                unused = dict(solver.unused)
                solver = new_solver()
                solver.unused.update(unused)
                solver.view = View(rig, marker.points)
                ready = pairing.stations()
            cal, changed = None, False
            for t_k, P_k, Q_k, C_k in ready:
                c_k, ch_k = solver.add(t_k, P_k, Q_k, C_k)
                cal, changed = c_k or cal, changed or ch_k
            if cal is not None:
                n_cal = len(solver.calibrator.calibrations)
                p = matrix_to_pose_vector(getattr(cal, "cam2gripper", np.eye(4)))
                print(f"calibration {n_cal} at frame {frame.index + 1}: t = "
                      f"[{', '.join(f'{v * 1000:.2f}' for v in p[:3])}] mm, "
                      f"rotvec [{', '.join(f'{v:.5f}' for v in p[3:])}]", flush=True)
            fused = solver.calibrator.fused
            if changed and fused is not None:
                p = matrix_to_pose_vector(fused.cam2gripper)
                # the std includes the time offset's uncertainty where it is estimated
                std_r, std_t = x_std_with_offset(fused.std_rotation_deg, fused.std_translation_mm, pairing.estimate)
                offset_text = "" if pairing.estimate is None else f", time offset {pairing.offset_s * 1e3:.3f} ms"
                print(f"fused after {used} stations: t = [{', '.join(f'{v * 1000:.2f}' for v in p[:3])}] mm, "
                      f"std {std_r:.4f} deg {std_t:.3f} mm{offset_text}"
                      f"{' converged' if fused.converged else ''}", flush=True)
                now = time.monotonic()
                if args.guide and solver.setup == "eye-in-hand" and now - last_guide >= 1.0:  # at most once a second
                    print(guide_line(guide_entry(solver.calibrator.fused_stations(), fused, solver.view, reach)),
                          flush=True)
                    last_guide = now
                if checked and now - last_write >= 1.0:  # once the reading holds; at most once a second
                    write_result(args.out, result(final=False))
                    written, last_write = True, now
                if (fused.converged and std_r <= args.target_rotation_deg
                        and std_t <= args.target_translation_mm
                        and len(solver.calibrator.calibrations) >= args.min_calibrations):
                    # confirmed on what the result will say: every station as one batch, the noise model
                    # refitted (its std can differ from the running estimate's)
                    final = solver.calibrator.finish()
                    fr, ft = x_std_with_offset(final.std_rotation_deg, final.std_translation_mm, pairing.estimate)
                    if final.converged and fr <= args.target_rotation_deg and ft <= args.target_translation_mm:
                        stop.set("target uncertainty reached")
                    else:
                        _say(f"the batch estimate of the {used} stations has std {fr:.4f} deg {ft:.3f} mm"
                             f"{'' if final.converged else ', still moving'}: going on")
    finally:
        close_inputs(old, rec, feed, cameras)
    why = stop_reason(stop, cfg, n_frames, cameras)
    _say(f"stopped: {why} after {n_frames} frames")
    if len(raw_P) >= 3:
        check(reading)
    try:
        res = result()
    except HandeyeError as exc:  # no calibration at all
        if written:
            raise
        raise HandeyeError(f"{exc} (after {n_frames} frames; nothing written to {args.out})") from None
    write_result(args.out, res)
    print(format_summary(res))
    print(f"result        {args.out}")
    return 0
