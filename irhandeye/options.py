"""Options that several commands share, defined once (standard library only: ``handeye --help`` stays fast)."""

from __future__ import annotations

__all__ = ["add_solve_arguments", "point_mm_value", "add_reading_arguments", "reading_from_args", "time_offset_value",
           "reading_options", "check_message", "check_notes", "quaternion_order_words", "other_order_words"]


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


def point_mm_value(text: str):
    """``--tool-point-mm``: three finite numbers ``X,Y,Z`` (millimetres) as a tuple of floats."""
    import argparse
    import math

    try:
        value = tuple(float(v) for v in text.split(","))
    except ValueError:
        value = ()
    if len(value) != 3 or not all(math.isfinite(v) for v in value):
        raise argparse.ArgumentTypeError(f"expected three numbers X,Y,Z in millimetres such as 0,0,400, got {text!r}")
    return value


#: Defaults of ``--reach-m`` and ``--max-tilt-deg`` (``irhandeye.guidance.Reach``): a bench arm's
#: comfortable moves about a station that sees the marker.
REACH_M, MAX_TILT_DEG = 0.3, 35.0


def add_reach_arguments(parser, *, whose: str) -> None:
    """``--reach-m`` and ``--max-tilt-deg``: where the gripper may go, counted from ``whose``."""
    parser.add_argument("--reach-m", type=float, default=REACH_M, metavar="M",
                        help=f"largest distance of the TCP from {whose}, metres (default {REACH_M:g})")
    parser.add_argument("--max-tilt-deg", type=float, default=MAX_TILT_DEG, metavar="DEG",
                        help=f"largest rotation of the gripper from {whose}, degrees (default {MAX_TILT_DEG:g})")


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
    parser.add_argument("--tool-point-mm", type=point_mm_value, default=None, metavar="X,Y,Z",
                        help="the point, in the camera frame (mm), whose position std in the gripper frame "
                             "(eye-to-hand: the base frame) the result gives beside X's (fused.std_at_point_mm); "
                             "default the marker's mean position")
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


# --------------------------------------------------------------------------- the reading check, in words


def _differences(reading, ref) -> list[tuple[str, str]]:
    """How ``reading`` differs from ``ref`` (both ``calib.conventions.Reading``): ``(field, value)`` pairs.

    The fields are those of ``Reading``, but units the two files share, where both differ, are one
    field ``units``. The one rule that :func:`reading_options` and :func:`_describe` word.
    """
    out = []
    if reading.camera_poses != ref.camera_poses:
        out.append(("camera_poses", reading.camera_poses))
    if reading.robot_poses != ref.robot_poses:
        out.append(("robot_poses", reading.robot_poses))
    cam, rob = reading.camera_units != ref.camera_units, reading.robot_units != ref.robot_units
    if cam and rob and reading.camera_units == reading.robot_units:
        out.append(("units", reading.camera_units))
    else:
        if cam:
            out.append(("camera_units", reading.camera_units))
        if rob:
            out.append(("robot_units", reading.robot_units))
    if reading.setup != ref.setup:
        out.append(("setup", reading.setup))
    return out


def reading_options(reading, relative_to=None) -> tuple[str, ...]:
    """The options that give ``reading`` (``calib.conventions.Reading``): those that differ from ``relative_to``.

    ``relative_to`` defaults to the defaults. Units the two files share are given as ``--units``.
    """
    from irhandeye.calib.conventions import Reading

    ref = Reading() if relative_to is None else relative_to
    return tuple(f"--{field.replace('_', '-')} {value}" for field, value in _differences(reading, ref))


#: How :func:`_describe` words each difference of a reading (``setup`` is not a reading of the files).
_DESCRIBED = {"camera_poses": "the camera poses as {}", "robot_poses": "the robot poses as {}",
              "units": "both files' translations in {}", "camera_units": "the camera translations in {}",
              "robot_units": "the robot translations in {}"}


def _describe(stated, other) -> str:
    """What reading ``other`` says of the files, in the words of a message."""
    parts = [_DESCRIBED[field].format(value) for field, value in _differences(other, stated) if field in _DESCRIBED]
    return " and ".join(parts) if parts else "as stated"


def _x_name(setup: str) -> str:
    return "cam2gripper" if setup == "eye-in-hand" else "marker2gripper"


def check_message(check, what: str = "") -> str:
    """The one line of a refused ``calib.conventions.ConventionCheck``, naming the options that fix it ('' if not).

    ``what`` (the files, e.g. ``poses.csv + robot.csv``) starts the line.
    """
    r = check.refusal
    if r is None:
        return ""
    stated = check.stated.reading
    prefix = f"{what}: " if what else ""
    if r.kind == "offset":
        offset_name = "cam2gripper" if stated.setup == "eye-in-hand" else "cam2base"
        unit_fix = f": add {' '.join(reading_options(r.proposal, stated))}" if r.proposal is not None else ""
        return (f"{prefix}{offset_name} translation {r.offset_m:.4g} m is implausible for "
                f"{stated.setup} (--max-offset-m {r.limit_m:g}): check --units (the translations' unit)"
                f"{unit_fix}")
    if r.kind == "offset-no-fit":
        offset_name = "cam2gripper" if stated.setup == "eye-in-hand" else "cam2base"
        st = check.stated
        if r.proposal is not None:
            hint = (f"; the poses fit read with {_describe(stated, r.proposal)}: add "
                    f"{' '.join(reading_options(r.proposal, stated))}")
        elif r.unit_ratio_off:
            hint = (f"; the camera file's translations are {check.unit_ratio:.4g} times the robot file's for "
                    f"the same length, neither m nor mm: convert a file to m or mm")
        else:
            hint = "; check --camera-poses, --robot-poses and --units"
        return (f"{prefix}{offset_name} translation {r.offset_m:.4g} m is implausible for {stated.setup} "
                f"(--max-offset-m {r.limit_m:g}), and the poses do not fit as stated (residual "
                f"{st.rotation_deg:.3g} deg, {st.translation_mm:.3g} mm against noise levels of "
                f"{check.noise_rotation_deg:.3g} deg, {check.noise_translation_mm:.3g} mm){hint}")
    message = (f"{prefix}the poses fit {r.factor:.3g}x better read with {_describe(stated, r.proposal)}: "
               f"add {' '.join(reading_options(r.proposal, stated))}")
    extra = []
    if r.alternative is not None:
        extra.append(f"{' '.join(reading_options(r.alternative.reading, stated))} fits as well, with "
                     f"{_x_name(stated.setup)} {r.alternative_offset_m:.3g} m from the flange instead of "
                     f"{r.proposal_offset_m:.3g} m")
    if r.setup_hint is not None:
        extra.append(f"if the camera is {'static' if r.setup_hint == 'eye-to-hand' else 'on the gripper'}: "
                     f"--setup {r.setup_hint}")
    if extra:
        message += " (" + "; ".join(extra) + ")"
    return message


def check_notes(check) -> tuple[str, ...]:
    """The notes of a ``calib.conventions.ConventionCheck`` in words (lines worth a warning)."""
    stated = check.stated.reading
    x_name = _x_name(stated.setup)
    lines = []
    for n in check.notes:
        if n.kind == "no-fit":
            lines.append(f"no reading of the pose files fits at the noise level (stated: rotation residual "
                         f"{n.stated.rotation_deg:.3g} deg, translation {n.stated.translation_mm:.3g} mm; "
                         f"predicted noise {n.noise_rotation_deg:.3g} deg)")
        elif n.kind == "exchanged":
            lines.append(f"{x_name} is {n.near_m:.3g} m from the flange; with both files inverted "
                         f"({' '.join(reading_options(n.reading, stated))}) the data fit as well with "
                         f"{n.other_m:.3g} m (X and the other unknown exchanged)")
        elif n.kind == "tiny":
            across_name = "marker2base" if stated.setup == "eye-in-hand" else "cam2base"
            lines.append(f"{x_name} is {1e3 * n.near_m:.3g} mm from the flange and {across_name} "
                         f"{1e3 * n.other_m:.3g} mm from the robot's base: if the files are in metres (read as "
                         f"millimetres every length is 1000 times too short), give "
                         f"{' '.join(reading_options(n.reading, stated))}")
        elif n.kind == "unit-ratio":
            lines.append(f"the camera file's translations are {n.unit_ratio:.4g} times the robot file's for the "
                         f"same length: neither m nor mm")
        else:
            raise ValueError(f"check_notes: unknown note kind {n.kind!r}")
    return tuple(lines)


def quaternion_order_words(verdict, what: str = "") -> tuple[str, str]:
    """A ``calib.conventions.QuaternionOrderCheck`` in words: ``(refusal, also)``.

    ``refusal``: one line naming ``--camera-quaternion-order`` / ``--robot-quaternion-order`` (and,
    after ``then``, what the reading check says under that order), or ''. ``also``: where the
    orders are not told apart (``verdict.close``), the other order's options, for the caller to
    name beside the reading check's verdict (:func:`other_order_words`), or ''.
    """
    opts = " ".join(f"--{name}-quaternion-order {order}" for name, order in verdict.other_orders)
    if not verdict.refused:
        return "", (opts if verdict.close else "")
    c = verdict.other
    message = check_message(c)
    then = f"; then {message.split(': add ', 1)[-1]}" if c.refused and ": add " in message else ""
    prefix = f"{what}: " if what else ""
    return (f"{prefix}the translations fit {verdict.residual_as_read_mm / verdict.residual_other_mm:.3g}x better "
            f"with the quaternions read in the other order (residual {verdict.residual_as_read_mm:.3g} mm as "
            f"read, {verdict.residual_other_mm:.3g} mm so): add {opts}{then}"), ""


def other_order_words(also: str, what: str = "") -> tuple[str, str]:
    """``(suffix, warning)`` naming the other quaternion order beside the reading check's verdict ('' without ``also``).

    ``suffix`` ends the reading check's refusal; ``warning`` is said when the reading is not refused.
    """
    if not also:
        return "", ""
    return (f" (or the quaternions are in the other order: add {also})",
            f"{what}: the poses do not fit as stated, and they fit about as well with the quaternions read in "
            f"the other order: if that is what the files hold, add {also}")
