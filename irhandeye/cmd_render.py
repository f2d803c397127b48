"""``handeye render OUT``: render a synthetic session (IR stereo frames, robot poses and the truth)."""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import sys

HELP = "render a synthetic session: IR stereo frames of a static marker, robot poses and the truth"


#: Bounds of what ``render`` makes: far beyond any real session, close enough that a slip of a few
#: zeros is an error rather than hours of rendering or a MemoryError.
MAX_SIDE = 8192
MAX_FRAMES = 10_000
MAX_ROBOT_SAMPLES = 2_000_000
MAX_STRAYS = 1000


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 752x582, got {text!r}") from None
    if w < 64 or h < 48:
        raise argparse.ArgumentTypeError(f"image size must be at least 64x48, got {text!r}")
    if w > MAX_SIDE or h > MAX_SIDE:
        raise argparse.ArgumentTypeError(f"image size must be at most {MAX_SIDE}x{MAX_SIDE}, got {text!r}")
    return w, h


def _finite(opt: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> None:
    """``value`` must be a finite number in [lo, hi] (``(lo, hi]`` with ``lo_open``)."""
    import math

    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise HandeyeError(f"{opt}: expected a number in {interval}, got {value!r}")


def _prob(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        p = float("nan")
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return p


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B such as 0.6,0.55, got {text!r}") from None
    return a, b


def _pair_or_free(text: str):
    return None if text.strip().lower() == "free" else _pair(text)


#: The approach mode's options and their defaults (the literal reading of Sec. 4.2).
APPROACH_DEFAULTS = {"approach_distance": (1.15, 0.55), "approach_move": (0.04, 0.12), "approach_lateral": None,
                     "approach_rotation": (10.0, 40.0)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", metavar="OUT", help="session directory to write")
    p.add_argument("--mode", choices=("stopgo", "continuous", "approach"), default="stopgo",
                   help="stop-and-go stations, a continuous path, or the approach path (each station closer)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="stations or frames (default 50 stopgo, 60 continuous, 35 approach)")
    p.add_argument("--size", type=_size, default=(752, 582), metavar="WxH", help="image size (default 752x582)")
    p.add_argument("--rectified", action="store_true", help="render rectified views (frames_rectified: true)")
    p.add_argument("--seed", type=int, default=0, help="random seed: same seed, same bytes (default 0)")
    p.add_argument("--marker", type=int, choices=(4, 5), default=4,
                   help="4 coplanar LEDs or 5 with one raised off the plane (default 4)")
    p.add_argument("--strays", type=int, default=0, metavar="K", help="stray reflectors near the marker (default 0)")
    p.add_argument("--hidden-prob", type=_prob, default=0.0, metavar="P",
                   help="probability per frame that one LED is hidden in one or both views (default 0)")
    p.add_argument("--distortion", action="store_true", help="mild lens distortion (raw views)")
    p.add_argument("--toe-in", type=float, default=4.0, metavar="DEG", help="convergence of the cameras (default 4)")
    p.add_argument("--baseline", type=float, default=0.14, metavar="M", help="baseline in metres (default 0.14)")
    p.add_argument("--bit-depth", type=int, choices=(8, 16), default=8, help="PNG bit depth (default 8)")
    p.add_argument("--spot", choices=("gaussian", "disk-halo", "oblique", "crowded", "defocus", "glare"),
                   default="gaussian",
                   help="LED spot model: Gaussian (default), a saturated disk with a halo, elliptic at oblique "
                        "views, with wide overlapping halos, defocused, or overexposed with glare "
                        "(vision.render.SPOT_MODELS)")
    p.add_argument("--read-noise", type=float, default=None, metavar="DN", help="read noise, 8-bit DN (default 0.2)")
    p.add_argument("--robot-noise-mm", type=float, default=0.0, help="noise added to robot.csv positions, mm")
    p.add_argument("--robot-noise-deg", type=float, default=0.0, help="noise added to robot.csv rotations, degrees")
    p.add_argument("--fps", type=float, default=10.0, help="camera rate of the continuous mode (default 10 Hz)")
    p.add_argument("--robot-rate", type=float, default=125.0, help="robot rate of the continuous mode (default 125 Hz)")
    p.add_argument("--time-offset", type=float, default=0.0, metavar="SECONDS",
                   help="continuous mode: the camera clock runs ahead of the robot's by SECONDS "
                        "(robot_t = frame_t - SECONDS; truth.yaml gets time_offset_s; default 0)")
    p.add_argument("--setup", choices=("eye-in-hand", "eye-to-hand"), default="eye-in-hand",
                   help="eye-in-hand (default: the camera on the gripper, a static marker) or eye-to-hand "
                        "(a static camera watching a marker on the flange; truth.yaml: cam2base, marker2gripper)")
    p.add_argument("--truth", choices=("random", "default"), default="random",
                   help="X and the marker pose drawn from the seed (default) or the fixed defaults")
    p.add_argument("--force", action="store_true", help="write into OUT even if it is not empty")
    p.add_argument("--board", metavar="SPEC", default=None,
                   help="render stereo pairs of a calibration board instead of a session: "
                        "chessboard:COLSxROWS:SQUARE_MM or charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT; OUT gets "
                        "left_NNN.png, right_NNN.png (raw views through the distorted lenses) and the true rig.yaml "
                        "(--frames pairs, default 20; --size, --baseline, --toe-in, --seed apply)")
    a = p.add_argument_group("approach mode (the paper's Sec. 4.2; calib.synthetic.approach_poses)")
    a.add_argument("--approach-distance", type=_pair, default=APPROACH_DEFAULTS["approach_distance"],
                   metavar="FAR,NEAR",
                   help="distance of the stereo pair from the marker at the first and last station, metres "
                        "(default 1.15,0.55)")
    a.add_argument("--approach-move", type=_pair_or_free, default=APPROACH_DEFAULTS["approach_move"],
                   metavar="FIRST,LAST|free",
                   help="the gripper's move between stations, growing from FIRST to LAST metres (+-30 %%), or "
                        "free (default 0.04,0.12)")
    a.add_argument("--approach-lateral", type=float, default=APPROACH_DEFAULTS["approach_lateral"],
                   metavar="M",
                   help="keep the stereo pair within M metres of the marker's axis (default: anywhere within "
                        "45 degrees of it)")
    a.add_argument("--approach-rotation", type=_pair, default=APPROACH_DEFAULTS["approach_rotation"],
                   metavar="LO,HI",
                   help="rotation between stations, degrees (default 10,40)")


def run(args) -> int:
    import math
    from pathlib import Path

    import numpy as np

    from irhandeye.vision import render, scene

    if not str(args.out).strip():
        raise HandeyeError("OUT: expected a session directory name, got an empty one")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise HandeyeError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise HandeyeError(f"{out}: directory is not empty (use --force to write into it)")
    if not out.exists() and not out.parent.is_dir():
        raise HandeyeError(f"{out}: directory {out.parent} does not exist")
    if out.is_dir():  # --force: nothing render replaces may be a link (it would write through it) or a special file
        from irhandeye.formats.files import check_output_path

        frames = out / "frames"
        if frames.is_symlink() or (frames.exists() and not frames.is_dir()):
            raise HandeyeError(f"{frames}: expected a directory of frames (not a link or a file)")
        for entry in [*out.iterdir(), *(frames.iterdir() if frames.is_dir() else ())]:
            if entry != frames:
                check_output_path(entry, "OUT")
    if args.board is not None:
        return _run_board(args, out)
    if args.frames is not None and not 2 <= args.frames <= MAX_FRAMES:
        raise HandeyeError(f"--frames: expected an integer from 2 to {MAX_FRAMES}, got {args.frames}")
    if not 0 <= args.strays <= MAX_STRAYS:
        raise HandeyeError(f"--strays: expected an integer from 0 to {MAX_STRAYS}, got {args.strays}")
    if args.seed < 0:
        raise HandeyeError(f"--seed: expected an integer >= 0, got {args.seed}")
    _finite("--robot-noise-mm", args.robot_noise_mm, 0.0, 1000.0)
    _finite("--robot-noise-deg", args.robot_noise_deg, 0.0, 180.0)
    _finite("--baseline", args.baseline, 1e-3, 2.0)
    _finite("--toe-in", args.toe_in, -45.0, 45.0)
    _finite("--fps", args.fps, 0.0, 1000.0, lo_open=True)
    _finite("--robot-rate", args.robot_rate, 0.0, 10000.0, lo_open=True)
    if args.read_noise is not None:
        _finite("--read-noise", args.read_noise, 0.0, 100.0)
    if args.mode == "continuous":
        n_frames = args.frames or 60
        samples = n_frames / args.fps * args.robot_rate
        if samples > MAX_ROBOT_SAMPLES:
            raise HandeyeError(f"--fps/--robot-rate: {n_frames} frames at {args.fps:g} Hz make {samples:.3g} robot "
                               f"samples at {args.robot_rate:g} Hz, at most {MAX_ROBOT_SAMPLES} expected")
    if not np.isfinite(args.time_offset) or abs(args.time_offset) > 0.19:
        raise HandeyeError(f"--time-offset: expected seconds within +-0.19 (the robot path runs 0.2 s past "
                           f"the frames), got {args.time_offset!r}")
    if args.time_offset != 0.0 and args.mode != "continuous":
        raise HandeyeError(f"--time-offset: needs --mode continuous (a {args.mode} session pairs each frame "
                           f"with the robot row of its own t), got --mode {args.mode}")

    approach = {}
    if args.mode == "approach":
        far, near = args.approach_distance
        lo_d, hi_d = render.DEPTH_RANGE_M
        if not (math.isfinite(far) and math.isfinite(near) and hi_d - 0.1 >= far > near >= lo_d + 0.1):
            raise HandeyeError(f"--approach-distance: expected FAR,NEAR metres with {hi_d - 0.1:g} >= FAR > NEAR "
                               f">= {lo_d + 0.1:g} (the renderer draws LEDs {lo_d:g}-{hi_d:g} m away), "
                               f"got {far:g},{near:g}")
        if args.approach_move is not None:
            first, last = args.approach_move
            if not all(math.isfinite(v) and 0.001 <= v <= 1.0 for v in (first, last)):
                raise HandeyeError(f"--approach-move: expected FIRST,LAST metres in [0.001, 1] or free, "
                                   f"got {first:g},{last:g}")
        lo, hi = args.approach_rotation
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi <= 90.0):
            raise HandeyeError(f"--approach-rotation: expected LO,HI degrees with 0 <= LO < HI <= 90, "
                               f"got {lo:g},{hi:g}")
        if args.approach_lateral is not None:
            _finite("--approach-lateral", args.approach_lateral, 0.0, 3.0, lo_open=True)
        approach = {"distance": (far, near), "gripper_step": args.approach_move, "lateral": args.approach_lateral,
                    "limits": scene.ViewLimits(step_angle=(lo, hi))}
    else:
        given = ["--" + name.replace("_", "-") for name, default in APPROACH_DEFAULTS.items()
                 if getattr(args, name) != default]
        if given:
            raise HandeyeError(f"{', '.join(given)}: needs --mode approach, got --mode {args.mode}")

    rig = render.default_rig(*args.size, baseline_m=args.baseline, toe_in_deg=args.toe_in,
                             distortion=args.distortion)
    marker = render.default_marker(args.marker)
    if args.truth == "random":
        truth_rng = np.random.default_rng([args.seed, 4])
        X = scene.random_cam2gripper(truth_rng)
        M = scene.random_marker2base(truth_rng)
    else:
        X, M = scene.default_cam2gripper(), scene.default_marker2base()
    extra = {"frame_rate": args.fps, "robot_rate": args.robot_rate} if args.mode == "continuous" else approach
    try:
        path = scene.make_path(args.mode, np.random.default_rng([args.seed, 0]), rig, marker.points, X, M,
                               args.frames, rectified=args.rectified, **extra)
    except HandeyeError as exc:
        if args.mode != "approach":
            raise
        raise HandeyeError(f"--mode approach: {exc}; ask for a path this rig can see (--approach-distance, "
                           "--approach-move, --approach-lateral, --approach-rotation)") from None
    gripper2base, frame_gripper2base = path.gripper2base, path.frame_gripper2base
    if args.setup == "eye-to-hand":
        # The same camera views of the marker, now made by moving the marker: with
        # P = inv(M) Q X (the views), the robot holds the marker at Q' = Y inv(P) inv(Z).
        from irhandeye.calib.transforms import invert

        X, M, gripper2base, frame_gripper2base = _eye_to_hand(
            np.random.default_rng([args.seed, 5]), X, M, gripper2base, frame_gripper2base, invert)
    cfg = {"strays": args.strays, "hidden_prob": args.hidden_prob, "bit_depth": args.bit_depth, "spot": args.spot}
    if args.read_noise is not None:
        cfg["read_noise"] = args.read_noise
    config = render.RenderConfig(**cfg)
    view = "rectified" if args.rectified else ("raw, distorted" if args.distortion else "raw")
    description = (f"synthetic {args.mode} session rendered by handeye render (seed {args.seed}): "
                   f"{len(path.frame_t)} frames, {args.size[0]}x{args.size[1]} {view}, "
                   f"{args.marker}-LED marker, {args.strays} strays, hidden LED probability {args.hidden_prob:g}")
    if approach:
        move = "free moves" if args.approach_move is None else \
            f"moves {100 * args.approach_move[0]:g} -> {100 * args.approach_move[1]:g} cm"
        description += (f", approach {far:g} -> {near:g} m, {move}, {lo:g}-{hi:g} deg per station"
                        + ("" if args.approach_lateral is None else f", within {args.approach_lateral:g} m of the "
                           "marker's axis"))
    if args.spot != "gaussian":
        description += f", {args.spot} spots"
    if args.setup == "eye-to-hand":
        description += ", eye-to-hand (static camera, marker on the flange)"
    if args.time_offset != 0.0:
        description += f", camera clock {1e3 * args.time_offset:g} ms ahead of the robot's"
    render.render_session(
        out, rig=rig, marker=marker, cam2gripper=X, marker2base=M, gripper2base_path=gripper2base,
        t=path.t, mode=args.mode, rectified=args.rectified, seed=args.seed, frame_t=path.frame_t,
        frame_gripper2base=frame_gripper2base, config=config, setup=args.setup, robot_noise_mm=args.robot_noise_mm,
        robot_noise_deg=args.robot_noise_deg, description=description,
        progress=lambda line: print(f"handeye render: {line}", file=sys.stderr),
        time_offset_s=args.time_offset,
    )
    print(f"{out}: {description}")
    return 0


#: Options of a session that board pairs do not take (name -> default).
_SESSION_ONLY = {"mode": "stopgo", "rectified": False, "marker": 4, "strays": 0, "hidden_prob": 0.0,
                 "distortion": False, "bit_depth": 8, "read_noise": None, "robot_noise_mm": 0.0,
                 "robot_noise_deg": 0.0, "fps": 10.0, "robot_rate": 125.0, "time_offset": 0.0,
                 "setup": "eye-in-hand", "truth": "random", **APPROACH_DEFAULTS}


def _run_board(args, out) -> int:
    """``render OUT --board SPEC``: stereo pairs of a board through the default rig's distorted lenses."""
    from irhandeye.vision import render
    from irhandeye.vision.board import parse_board, render_board_pairs

    board = parse_board(args.board)
    given = ["--" + k.replace("_", "-") for k, v in _SESSION_ONLY.items() if getattr(args, k) != v]
    if given:
        raise HandeyeError(f"{', '.join(given)}: a session option; --board renders board pairs (it takes "
                           "--frames, --size, --baseline, --toe-in, --seed, --force)")
    n = 20 if args.frames is None else args.frames
    if not 1 <= n <= 1000:
        raise HandeyeError(f"--frames: expected 1 to 1000 board pairs, got {n}")
    if args.seed < 0:
        raise HandeyeError(f"--seed: expected an integer >= 0, got {args.seed}")
    _finite("--baseline", args.baseline, 1e-3, 2.0)
    _finite("--toe-in", args.toe_in, -45.0, 45.0)
    out.mkdir(exist_ok=True)
    rig = render.default_rig(*args.size, baseline_m=args.baseline, toe_in_deg=args.toe_in, distortion=True)
    render_board_pairs(out, board, rig=rig, n_pairs=n, seed=args.seed,
                       progress=lambda line: print(f"handeye render: {line}", file=sys.stderr))
    print(f"{out}: {n} stereo pairs of {board.spec}, {args.size[0]}x{args.size[1]} raw distorted views "
          f"(seed {args.seed}), the true rig in {out / 'rig.yaml'}")
    return 0


def _eye_to_hand(rng, X, M, gripper2base, frame_gripper2base, invert):
    """Re-express an eye-in-hand path (camera views P = inv(M) Q X) as an eye-to-hand rig.

    Returns ``(marker2gripper Z, cam2base Y, robot samples, robot poses at the frames)``: a marker
    5-12 cm off the flange, a camera 1.1-1.5 m from the base looking at the workspace, and the
    gripper poses Q' = Y inv(P) inv(Z) that show the camera the same views.
    """
    from scipy.spatial.transform import Rotation

    import numpy as np

    Z = np.eye(4)
    Z[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.6, 3)).as_matrix()
    Z[:3, 3] = rng.uniform(-0.05, 0.05, 3) + [0.0, 0.0, 0.08]
    Y = np.eye(4)
    Y[:3, :3] = Rotation.from_euler("xyz", [rng.uniform(-2.6, -2.2), rng.uniform(-0.3, 0.3),
                                            rng.uniform(-np.pi, np.pi)]).as_matrix()
    Y[:3, 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0] + np.array([0.9, 0.0, 0.8])

    def convert(Q):
        if Q is None:
            return None
        P = invert(M) @ np.asarray(Q, dtype=float) @ X
        return Y @ invert(P) @ invert(Z)

    return Z, Y, convert(gripper2base), convert(frame_gripper2base)
