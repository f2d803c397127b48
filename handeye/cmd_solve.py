"""``handeye solve POSES.csv ROBOT.csv --out RESULT.json``: calibrate from pose pairs alone.

POSES.csv is the track format (``t,ok,x,y,z,rx,ry,rz[,residual_m]``, P_i =
``cam2marker``), ROBOT.csv the ``robot.csv`` format (``t,x,y,z,rx,ry,rz``,
Q_i = ``gripper2base``). Each pose row is joined with the robot pose at its
``t`` (interpolated between robot samples); rows outside the robot's time
span are not used. The stations go through the online calibrator in time
order and the result JSON of the session format is written atomically.
"""

from __future__ import annotations

from calib.errors import HandeyeError

import sys

from handeye.options import add_solve_arguments

HELP = "calibrate cam2gripper from camera poses (track CSV) and robot poses (robot CSV)"


def add_arguments(parser) -> None:
    parser.add_argument("poses", metavar="POSES.csv", help="camera poses: t,ok,x,y,z,rx,ry,rz[,residual_m]")
    parser.add_argument("robot", metavar="ROBOT.csv", help="gripper poses: t,x,y,z,rx,ry,rz")
    parser.add_argument("--out", required=True, metavar="RESULT.json", help="result JSON (handeye-result/1)")
    add_solve_arguments(parser)
    parser.add_argument("--truth", metavar="TRUTH.yaml",
                        help="true cam2gripper (a session's truth.yaml): enables --rms truth and reports the error")
    parser.add_argument("--max-gap", type=float, default=0.5, metavar="SECONDS",
                        help="longest gap between robot samples to interpolate across (default 0.5 s)")


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def _load_truth(path):
    import numpy as np
    import yaml

    from calib.transforms import as_transform

    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise HandeyeError(f"{path}: truth file not found") from None
    except (OSError, yaml.YAMLError) as exc:
        raise HandeyeError(f"{path}: cannot read truth YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(doc, dict) or "cam2gripper" not in doc:
        raise HandeyeError(f"{path}: expected a mapping with cam2gripper (4x4)")
    try:
        return as_transform(np.array(doc["cam2gripper"], dtype=float), f"{path}: cam2gripper")
    except (TypeError, ValueError) as exc:
        raise HandeyeError(f"{path}: cam2gripper: expected a 4x4 rigid transform ({exc})") from None


def run(args) -> int:
    from types import SimpleNamespace

    from calib.files import check_output_path
    from calib.io import read_poses_csv
    from handeye.result_json import write_result
    from handeye.solving import POSE_ROW_KEY, StreamSolver, check_names, format_summary, join_robot
    from robot.replay import read_robot_csv

    check_names(args.policy, args.rms)
    check_output_path(args.out, "--out")
    if not (args.max_gap > 0 and args.max_gap < float("inf")):
        raise HandeyeError(f"--max-gap: expected a positive number of seconds, got {args.max_gap}")
    truth = _load_truth(args.truth) if args.truth else None
    if args.rms == "truth" and truth is None:
        raise HandeyeError("--rms truth needs --truth TRUTH.yaml")
    solver = StreamSolver(args.policy, args.rms, cam2gripper_true=truth, use_fused=not args.no_fuse)

    poses = read_poses_csv(args.poses, warn=_warn)
    robot = read_robot_csv(args.robot, warn=_warn, max_gap=args.max_gap)
    if poses.t.size == 0:
        raise HandeyeError(f"{args.poses}: no usable pose rows ({poses.rows_skipped} damaged, "
                           f"{poses.rows_without_marker} without the marker)")
    rows = [SimpleNamespace(t=float(t), ok=True, cam2marker=P, reason="")
            for t, P in zip(poses.t, poses.cam2marker)]
    pairs, unused = join_robot(rows, robot.track)
    if not pairs:
        t0, t1 = robot.track.span
        raise HandeyeError(f"{args.poses}: no pose row matches a robot pose of {args.robot} "
                           f"(robot span {t0:g}..{t1:g} s, pose rows span {poses.t[0]:g}..{poses.t[-1]:g} s)")
    solver.count_unused_from(unused)
    solver.count_unused(POSE_ROW_KEY, poses.rows_skipped)
    solver.count_unused("marker not found", poses.rows_without_marker)
    for t, cam2marker, gripper2base in pairs:
        solver.add(t, cam2marker, gripper2base)
    result = solver.result({"robot_rows_skipped": robot.rows_skipped,
                            "inputs": {"poses": str(args.poses), "robot": str(args.robot)}})
    write_result(args.out, result)
    print(f"handeye solve: {args.poses} + {args.robot} -> {args.out}")
    print(format_summary(result))
    return 0
