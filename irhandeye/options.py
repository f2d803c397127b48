"""Options that several commands share, defined once (standard library only: ``handeye --help`` stays fast)."""

from __future__ import annotations

__all__ = ["add_solve_arguments", "add_reading_arguments", "reading_from_args", "time_offset_value"]


def time_offset_value(text: str):
    """``--time-offset``: ``"auto"`` or a finite number of seconds (float)."""
    import argparse
    import math

    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected auto or a number of seconds such as 0.03, got {text!r}")
    return value


def add_solve_arguments(parser) -> None:
    """The options of the calibration stage, the same on ``solve``, ``replay`` and ``calibrate``."""
    parser.add_argument("--policy", default="adaptive", metavar="NAME",
                        help="motion selection policy: shi, adaptive (the paper's, default) or "
                             "adaptive+ (improved); the fused X uses every station whatever the policy")
    parser.add_argument("--rms", default="residual", metavar="NAME",
                        help="RMS signal driving the adaptive thresholds: residual (default), paper, "
                             "or truth (needs the true X: a session's truth.yaml, or --truth)")
    parser.add_argument("--time-offset", type=time_offset_value, default="auto", metavar="auto|SECONDS",
                        help="camera-robot clock offset: robot_t = frame_t - offset. auto (default): "
                             "estimated with X in a continuous session (0 where the robot is still at the "
                             "frames, as in stop-and-go, or where the estimate is within 3 std of 0); "
                             "a number fixes it")
    parser.add_argument("--no-fuse", action="store_true",
                        help="the paper's per-calibration path: cam2gripper is the last selected "
                             "calibration (compared with the fused X in the summary)")


def add_reading_arguments(parser, *, camera: bool = True) -> None:
    """What the pose files hold (``calib.conventions.Reading``), checked against the data before X is returned.

    ``camera=False`` (``replay``: the camera poses are the tracker's own) offers the robot file's
    options and the setup only.
    """
    if camera:
        parser.add_argument("--camera-poses", default=None, metavar="DIRECTION",
                            help="what a camera pose is: cam2marker (default; the camera in the marker frame) "
                                 "or marker2cam (OpenCV's target2cam)")
    parser.add_argument("--robot-poses", default=None, metavar="DIRECTION",
                        help="what a robot pose is: gripper2base (default; the TCP pose) or base2gripper")
    parser.add_argument("--units", default=None, metavar="UNIT",
                        help=("translation unit of both files: m (default) or mm" if camera else
                              "translation unit of the robot poses: m (default) or mm"))
    if camera:
        parser.add_argument("--camera-units", default=None, metavar="UNIT",
                            help="translation unit of the camera poses alone (overrides --units)")
    parser.add_argument("--robot-units", default=None, metavar="UNIT",
                        help="translation unit of the robot poses alone (overrides --units)")
    parser.add_argument("--setup", default=None, metavar="SETUP",
                        help="eye-in-hand (default; the camera on the gripper, result cam2gripper) or "
                             "eye-to-hand (a static camera watching a marker on the gripper: result "
                             "cam2base and marker2gripper)")
    parser.add_argument("--max-offset-m", type=float, default=None, metavar="METRES",
                        help="refuse a result whose camera is farther than this from the gripper "
                             "(eye-in-hand, default 2) or from the base (eye-to-hand, default 10)")


def reading_from_args(args, setup_default: str = "eye-in-hand"):
    """The ``calib.conventions.Reading`` the options of :func:`add_reading_arguments` give."""
    from irhandeye.calib.conventions import UNITS, Reading
    from irhandeye.calib.errors import HandeyeError

    def given(name, default):       # an option left out is None; an empty value is a value, and refused
        value = getattr(args, name, None)
        return default if value is None else value

    units = given("units", "m")
    if units not in UNITS:
        raise HandeyeError(f"--units: expected one of {', '.join(UNITS)}, got {units!r}")
    return Reading(camera_poses=given("camera_poses", "cam2marker"),
                   robot_poses=given("robot_poses", "gripper2base"),
                   camera_units=given("camera_units", units if hasattr(args, "camera_poses") else "m"),
                   robot_units=given("robot_units", units),
                   setup=given("setup", setup_default))
