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

HELP = "calibrate cam2gripper from camera poses (track CSV) and robot poses (robot CSV)"


def add_arguments(parser) -> None:
    parser.add_argument("poses", metavar="POSES.csv", help="camera poses: t,ok,x,y,z,rx,ry,rz[,residual_m]")
    parser.add_argument("robot", metavar="ROBOT.csv", help="gripper poses: t,x,y,z,rx,ry,rz")
    parser.add_argument("--out", required=True, metavar="RESULT.json", help="result JSON (handeye-result/1)")
    parser.add_argument("--policy", default="adaptive", metavar="NAME",
                        help="motion selection policy: shi, adaptive (default) or adaptive+")
    parser.add_argument("--rms", default="residual", metavar="SIGNAL",
                        help="RMS signal of the adaptive selection: residual (default), paper, or truth (needs --truth)")
    parser.add_argument("--truth", metavar="TRUTH.yaml",
                        help="true cam2gripper (a session's truth.yaml): enables --rms truth and reports the error")
    parser.add_argument("--no-fuse", action="store_true",
                        help="no fused estimate: cam2gripper is the last selected calibration")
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
    import numpy as np

    from types import SimpleNamespace

    from calib.io import read_poses_csv, write_result_json
    from calib.online import POLICIES, OnlineCalibrator
    from calib.residuals import RMS_SIGNALS
    from calib.transforms import rotation_error_deg, translation_error
    from handeye.cmd_replay import OUTSIDE_KEY, STOPGO_KEY, join_robot
    from robot.replay import read_robot_csv

    if args.policy not in POLICIES:
        raise HandeyeError(f"--policy: expected one of {', '.join(POLICIES)}, got {args.policy!r}")
    if args.rms not in RMS_SIGNALS:
        raise HandeyeError(f"--rms: expected one of {', '.join(RMS_SIGNALS)}, got {args.rms!r}")
    truth = _load_truth(args.truth) if args.truth else None
    if args.rms == "truth" and truth is None:
        raise HandeyeError("--rms truth needs --truth TRUTH.yaml")

    poses = read_poses_csv(args.poses, warn=_warn)
    robot = read_robot_csv(args.robot, warn=_warn, max_gap=args.max_gap)
    if poses.t.size == 0:
        raise HandeyeError(f"{args.poses}: no usable pose rows ({poses.rows_skipped} damaged, "
                         f"{poses.rows_without_marker} without the marker)")
    # The join rule is replay's (handeye.cmd_replay.join_robot), so that `track` then `solve`
    # and `replay` agree: interpolated in a continuous log, never between two stations of a
    # stop-and-go log (such a frame counts as damaged, its robot row having been bad).
    rows = [SimpleNamespace(t=float(t), ok=True, cam2marker=P, reason="")
            for t, P in zip(poses.t, poses.cam2marker)]
    pairs, unused = join_robot(rows, robot.track)
    outside = int(unused.get(OUTSIDE_KEY, 0))
    stopgo_unmatched = int(unused.get(STOPGO_KEY, 0))
    if not pairs:
        t0, t1 = robot.track.span
        raise HandeyeError(f"{args.poses}: no pose row matches a robot pose of {args.robot} "
                         f"(robot span {t0:g}..{t1:g} s, pose rows span {poses.t[0]:g}..{poses.t[-1]:g} s)")

    cal = OnlineCalibrator(args.policy, rms=args.rms, cam2gripper_true=truth, fuse=not args.no_fuse)
    for t, cam2marker, gripper2base in pairs:
        cal.add(t, cam2marker, gripper2base)
    result = cal.result()   # ValueError "no calibration: <why>" -> one line, exit 2
    result["frames_used"] = cal.n_stations
    # As replay counts them: a damaged robot row is a damaged frame in a stop-and-go log (its
    # frame has no robot row then); in a continuous log it is only a gap in the robot samples.
    result["frames_skipped"] = poses.rows_skipped + stopgo_unmatched
    result["robot_rows_skipped"] = robot.rows_skipped
    result["frames_outside_robot_span"] = outside
    result["frames_without_marker"] = poses.rows_without_marker
    result["inputs"] = {"poses": str(args.poses), "robot": str(args.robot)}
    X = np.array(result["cam2gripper"])
    if truth is not None:
        result["error_vs_truth"] = {"rotation_deg": rotation_error_deg(X, truth),
                                    "translation_mm": 1000.0 * translation_error(X, truth)}
    write_result_json(args.out, result)
    _summary(args, result, cal)
    return 0


def _summary(args, result, cal) -> None:
    f = result["fused"]
    t = result["translation_m"]
    q = result["quaternion_xyzw"]
    lines = [
        f"handeye solve: {args.poses} + {args.robot} -> {args.out}",
        f"  {'frames used':<22}{result['frames_used']} (skipped {result['frames_skipped']}, outside robot span or gaps "
        f"{result['frames_outside_robot_span']}, without marker {result['frames_without_marker']}, "
        f"outliers {result['stations_rejected']})",
        f"  {'policy':<22}{result['policy']} (rms signal: {result['rms']})",
        f"  {'calibrations':<22}{result['calibrations']}",
        f"  {'cam2gripper from':<22}{result['cam2gripper_source']}",
        f"  {'translation [m]':<22}{t[0]:+.5f} {t[1]:+.5f} {t[2]:+.5f}",
        f"  {'quaternion [xyzw]':<22}{q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}",
    ]
    if f.get("std_rotation_deg") is not None:
        lines.append(f"  {'fused std':<22}{f['std_rotation_deg']:.4f} deg, {f['std_translation_mm']:.3f} mm "
                     f"({'converged' if f['converged'] else 'not converged'}, {f['stations_used']} stations)")
    if "error_vs_truth" in result:
        e = result["error_vs_truth"]
        lines.append(f"  {'error vs truth':<22}{e['rotation_deg']:.4f} deg, {e['translation_mm']:.3f} mm")
    cals = cal.calibrations[-5:]
    if cals:
        lines.append(f"  {'calibration':>12} {'stations i,j,k':>16} {'rms_rotation':>13} {'rms_translation':>16}")
        for c in cals:
            lines.append(f"  {c.number:>12} {f'{c.station_i},{c.station_j},{c.station_k}':>16} "
                         f"{c.rms_rotation:>13.3g} {c.rms_translation:>16.3g}")
    print("\n".join(lines))
