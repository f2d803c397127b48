"""``handeye plan RESULT.json --rig RIG --marker MARKER --from X,Y,Z,RX,RY,RZ --stations N --out plan.csv``.

A station plan for the robot from a first short session's result: its
``cam2gripper`` and ``marker2base`` place the marker relative to the rig at any
gripper pose, its fused residuals give the noise model. ``N`` gripper poses
are chosen together to minimise X's predicted std (``calib.planning``: an
A-optimal design on the fused estimator's information), every LED inside both
images with a margin, within ``--reach-m`` of the start's TCP and
``--max-tilt-deg`` of its orientation, and ordered for a short path. They are
written in ``robot.csv``'s layout (t = station number) and, with
``--urscript``, as a URScript program of ``movel`` moves and stops to load on
the pendant: the tool never moves the robot.
"""

from __future__ import annotations

import sys

from irhandeye.calib.errors import HandeyeError

HELP = "plan N robot stations that minimise X's predicted std from a first session's result"


def add_arguments(parser) -> None:
    from irhandeye.options import add_reach_arguments

    parser.add_argument("result", metavar="RESULT.json", help="result of a first session (handeye-result/1)")
    parser.add_argument("--rig", required=True, metavar="RIG.yaml", help="stereo calibration of the rig")
    parser.add_argument("--marker", required=True, metavar="MARKER.yaml", help="LED layout of the marker")
    parser.add_argument("--from", dest="start", required=True, metavar="X,Y,Z,RX,RY,RZ",
                        help="gripper2base to start from: metres and rotation vector (radians), as the pendant shows")
    parser.add_argument("--stations", required=True, type=int, metavar="N", help="stations to plan (at least 3)")
    parser.add_argument("--out", required=True, metavar="plan.csv", help="the stations, robot.csv layout")
    parser.add_argument("--urscript", metavar="plan.script", help="also write a URScript program visiting them")
    add_reach_arguments(parser, whose="the start")
    parser.add_argument("--margin-px", type=float, default=25.0, metavar="PX",
                        help="every LED at least this far inside both images (default 25)")
    parser.add_argument("--speed", type=float, default=0.1, metavar="M/S", help="movel speed (default 0.1 m/s)")
    parser.add_argument("--accel", type=float, default=0.5, metavar="M/S2",
                        help="movel acceleration (default 0.5 m/s^2)")
    parser.add_argument("--still-time", type=float, default=2.0, metavar="S",
                        help="stop at each station, seconds (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the candidate sampling (default 0)")


def _start_pose(text: str):
    import math

    from irhandeye.calib.transforms import pose_vector_to_matrix

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise HandeyeError(f"--from: expected six numbers X,Y,Z,RX,RY,RZ (metres, rotation vector), got {text!r}")
    return pose_vector_to_matrix(values)


def _first_session(path: str):
    """(cam2gripper, marker2base, noise model) of a result, or one line naming what is missing."""
    from irhandeye.calib.planning import NoiseModel
    from irhandeye.calib.transforms import as_transform
    from irhandeye.result_json import read_result

    res = read_result(path)
    if res.get("setup", "eye-in-hand") != "eye-in-hand":
        raise HandeyeError(f"{path}: an {res.get('setup')} result: plan needs an eye-in-hand one (the rig on the "
                           f"gripper)")
    if res.get("marker2base") is None:
        raise HandeyeError(f"{path}: no marker2base (no fused estimate): plan needs the result of a session with "
                           f"a fused estimate (replay or calibrate without --no-fuse, the marker kept still)")
    X = as_transform(res.get("cam2gripper"), f"{path}: cam2gripper")
    M = as_transform(res["marker2base"], f"{path}: marker2base")
    fused = res.get("fused") or {}
    try:
        n = fused.get("stations_used")
        noise = NoiseModel.from_residuals(fused.get("residual_rotation_deg"), fused.get("residual_translation_mm"),
                                          n if isinstance(n, int) and n >= 3 else None)
    except HandeyeError as exc:
        raise HandeyeError(f"{path}: fused.residual_rotation_deg / residual_translation_mm: {exc}") from None
    return X, M, noise


def run(args) -> int:
    import math

    from irhandeye.formats.files import check_not_an_input, check_output_path
    from irhandeye.guidance import Reach, View, plan_stations
    from irhandeye.formats.robot_csv import write_robot_csv
    from irhandeye.robot.urscript import urscript_program, write_urscript
    from irhandeye.vision.marker import load_marker
    from irhandeye.vision.rig import load_rig

    if args.stations < 3:
        raise HandeyeError(f"--stations: expected at least 3, got {args.stations}")
    if not (math.isfinite(args.margin_px) and args.margin_px >= 0):
        raise HandeyeError(f"--margin-px: expected a number >= 0, got {args.margin_px}")
    reach = Reach(args.reach_m, args.max_tilt_deg)
    inputs = [args.result, args.rig, args.marker]
    check_output_path(args.out, "--out")
    check_not_an_input(args.out, inputs, "--out")
    if args.urscript:
        check_output_path(args.urscript, "--urscript")
        check_not_an_input(args.urscript, inputs + [args.out], "--urscript")
    start = _start_pose(args.start)
    X, M, noise = _first_session(args.result)
    rig = load_rig(args.rig)
    marker = load_marker(args.marker)
    # the program's text is made (and its limits checked) before anything is written
    urscript_program(start[None], speed=args.speed, accel=args.accel, still_time=args.still_time)
    view = View(rig, marker.points, args.margin_px)
    print(f"plan: choosing {args.stations} stations ...", file=sys.stderr, flush=True)
    plan = plan_stations(start, X, M, noise, args.stations, view, reach, rng=args.seed)
    write_robot_csv(args.out, list(range(1, len(plan.gripper2base) + 1)), plan.gripper2base, what="--out")
    print(f"plan          {len(plan.gripper2base)} stations (of {plan.candidates} candidates in view and in reach), "
          f"TCP path {plan.path_m:.2f} m")
    print(f"predicted std {plan.std_rotation_deg:.4f} deg, {plan.std_translation_mm:.3f} mm "
          f"(the first session's noise model)")
    print(f"stations      {args.out}")
    if args.urscript:
        write_urscript(args.urscript, plan.gripper2base, speed=args.speed, accel=args.accel,
                       still_time=args.still_time,
                       comment=f"{len(plan.gripper2base)} stations planned by handeye plan from {args.result}; "
                               f"predicted std {plan.std_rotation_deg:.4f} deg {plan.std_translation_mm:.3f} mm")
        print(f"urscript      {args.urscript}")
    return 0
