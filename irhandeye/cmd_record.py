"""``handeye record SESSION --robot URL --left SRC --right SRC --rig RIG --marker MARKER``.

Records a session in the ``handeye-session/1`` format while the robot moves:
robot poses from ``ur://HOST``, ``serial:///dev/ttyUSB0?...`` or
``sim://robot.csv``, stereo frames from two ``cv2.VideoCapture`` sources. The
session on disk is valid after every frame (see ``handeye/recorder.py``), so
Ctrl-C, a crash or a power cut loses at most the frame in flight.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import signal
import sys

HELP = "record a session (robot poses + stereo frames) from a live robot and cameras"


def add_capture_arguments(parser: argparse.ArgumentParser) -> None:
    """The robot, camera and capture options shared by ``record`` and ``calibrate``."""
    g = parser.add_argument_group("robot and cameras")
    g.add_argument("--robot", required=True, metavar="URL",
                   help="ur://HOST[:PORT]?frequency=125, serial:///dev/ttyUSB0?baud=115200&..., "
                        "or sim://robot.csv[?speed=N]")
    g.add_argument("--left", required=True, metavar="SRC",
                   help="left camera: device index, image pattern (frames/%%06d_left.png) or video source")
    g.add_argument("--right", required=True, metavar="SRC", help="right camera, as --left")
    g.add_argument("--rig", required=True, metavar="RIG.yaml", help="stereo calibration (OpenCV YAML)")
    g.add_argument("--marker", required=True, metavar="MARKER.yaml", help="IR marker geometry")
    g.add_argument("--rectified", action="store_true",
                   help="the cameras deliver rectified images (rig.yaml then has R1, P1, P2)")
    c = parser.add_argument_group("capture")
    c.add_argument("--mode", choices=("stopgo", "continuous"), default="stopgo",
                   help="stopgo: one frame each time the robot comes to rest (default); "
                        "continuous: frames while moving, robot logged at its own rate")
    c.add_argument("--still-time", type=float, default=0.5, metavar="S",
                   help="stopgo: seconds the robot must be still before a frame (default 0.5)")
    c.add_argument("--still-tol-mm", type=float, default=0.2, metavar="MM",
                   help="stopgo: motion below this counts as still (default 0.2 mm)")
    c.add_argument("--still-tol-deg", type=float, default=0.05, metavar="DEG",
                   help="stopgo: rotation below this counts as still (default 0.05 deg)")
    c.add_argument("--rate", type=float, default=30.0, metavar="HZ",
                   help="continuous: at most this many frames per second (default 30)")
    c.add_argument("--camera-latency", type=float, default=0.0, metavar="S",
                   help="continuous: seconds from exposure to receipt of a frame (default 0)")
    c.add_argument("--discard", type=int, default=None, metavar="N",
                   help="stopgo: frames to drop before each capture (default 2 for devices, "
                        "0 for image sequences and files)")
    c.add_argument("--camera-set", action="append", default=[], metavar="NAME=VALUE",
                   help="a device setting for both cameras, repeatable: exposure, auto_exposure, gain, fps, "
                        "fourcc (MJPG, GREY), convert_rgb, ... (OpenCV's CAP_PROP_*; the size is the rig's); "
                        "a value the driver does not take is said")
    c.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    c.add_argument("--timeout", type=float, default=2.0, metavar="S",
                   help="robot: seconds without a sample before giving up (default 2)")
    c.add_argument("--no-fsync", action="store_true",
                   help="do not fsync after each frame (still safe against a killed process, "
                        "not against a power cut)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session directory to create (must be new or empty)")
    parser.add_argument("--description", default="", help="free text for session.yaml")
    add_capture_arguments(parser)


def loop_config(args):
    from irhandeye.capture import LoopConfig

    return LoopConfig(mode=args.mode, still_time=args.still_time, still_tol_mm=args.still_tol_mm,
                      still_tol_deg=args.still_tol_deg, rate=args.rate,
                      camera_latency=args.camera_latency, max_frames=args.max_frames)


#: Largest --discard: a device buffers a handful of frames; more is a typo that would stall each capture.
MAX_DISCARD = 100
#: Largest --timeout, seconds: a robot silent for more than an hour is not coming back.
MAX_TIMEOUT = 3600.0


def check_timeout(args) -> float:
    """``--timeout`` as seconds in (0, MAX_TIMEOUT] (HandeyeError naming the option otherwise)."""
    t = args.timeout
    if not (t > 0 and t <= MAX_TIMEOUT):  # also refuses nan and inf
        raise HandeyeError(f"--timeout: expected seconds in (0, {MAX_TIMEOUT:g}] to wait for a robot sample, "
                           f"got {t!r}")
    return float(t)


def default_discard(args) -> int:
    if args.discard is not None:
        if not 0 <= args.discard <= MAX_DISCARD:
            raise HandeyeError(f"--discard: expected a number of frames in [0, {MAX_DISCARD}], got {args.discard}")
        return args.discard
    devices = str(args.left).isdigit() or str(args.right).isdigit()
    return 2 if devices and args.mode == "stopgo" else 0


def install_stop_handlers(stop, prog: str):
    """Ctrl-C / SIGTERM set ``stop`` (a clean stop); a second Ctrl-C interrupts at once."""
    def handler(signum, frame):
        if stop:
            raise KeyboardInterrupt
        print(f"handeye {prog}: stopping (signal {signal.Signals(signum).name}); "
              "press Ctrl-C again to abort", file=sys.stderr)
        stop.set("stopped by signal")

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old


def restore_handlers(old) -> None:
    for sig, h in old.items():
        signal.signal(sig, h)


def open_inputs(args, prepare=None):
    """Validate rig and marker, open robot and cameras. Returns (rig, marker, feed, cameras).

    ``prepare(rig, marker)``, if given, runs before cameras and robot are opened
    (work that must not hold up the first frames).
    """
    from irhandeye.cameras import StereoCameras, parse_camera_settings
    from irhandeye.robot_feed import RobotFeed
    from irhandeye.robot.sources import open_source
    from irhandeye.vision.marker import load_marker
    from irhandeye.vision.rig import load_rig

    timeout = check_timeout(args)
    discard = default_discard(args)
    settings = parse_camera_settings(args.camera_set)
    rig = load_rig(args.rig, rectified=args.rectified)
    marker = load_marker(args.marker)
    if prepare is not None:
        prepare(rig, marker)
    cameras = StereoCameras(args.left, args.right, discard=discard, size=rig.image_size, settings=settings)
    for line in cameras.notes:
        print(f"warning: {line}", file=sys.stderr, flush=True)
    try:
        source = open_source(args.robot, timeout=timeout)
    except BaseException:
        cameras.close()
        raise
    feed = RobotFeed(source, timeout=timeout, start=False)  # polled from the capture's start
    return rig, marker, feed, cameras


def close_inputs(old_handlers, rec, feed, cameras) -> None:
    """End a live loop: signal handlers back, the session (if any), robot feed and cameras closed."""
    restore_handlers(old_handlers)
    try:
        if rec is not None:
            rec.close()  # writes the frames still queued; raises a write error of one of them
    finally:
        feed.close()
        cameras.close()


def stop_reason(stop, cfg, n_frames: int, cameras=None) -> str:
    """Why a live loop ended (the stop flag's reason, the frame limit, or the cameras' end, saying which
    camera ended where), and the damaged frames the cameras skipped."""
    why = stop.reason or ("max frames reached" if cfg.max_frames and n_frames >= cfg.max_frames
                          else "cameras ended")
    damaged = getattr(cameras, "frames_damaged", 0)
    if damaged:
        why += f"; {damaged} damaged frame{'s' if damaged != 1 else ''} skipped"
    return why


def check_image_size(frame, rig, index: int) -> None:
    w, h = rig.image_size
    for side, img in (("left", frame.left), ("right", frame.right)):
        if img.shape != (h, w):
            raise HandeyeError(f"{side} camera: frame {index} is {img.shape[1]}x{img.shape[0]}, "
                             f"rig.yaml expects {w}x{h}")


def session_recorder(args, cfg):
    """The session writer of a live command (``record SESSION``, ``calibrate --session``): the frames
    written by its writer thread, synced unless ``--no-fsync``."""
    from irhandeye.recorder import SessionRecorder

    return SessionRecorder(args.session, rig_path=args.rig, marker_path=args.marker,
                           description=args.description, rectified=args.rectified,
                           metadata={"mode": cfg.mode, "robot": args.robot},
                           durable=not args.no_fsync, background=True)


def run(args) -> int:
    from irhandeye.capture import StopFlag, capture_frames
    from irhandeye.recorder import check_session_path

    cfg = loop_config(args)
    check_session_path(args.session)  # before the robot and the cameras are opened
    rec = None

    def prepare(rig, marker):
        # the session's files (synced: up to a second on a busy disk) before the robot is connected,
        # whose clock (an emulator's, a sim:// log's) may start then
        nonlocal rec
        rec = session_recorder(args, cfg)

    try:
        rig, marker, feed, cameras = open_inputs(args, prepare)
    except BaseException:
        if rec is not None:  # the cameras or the robot did not open: nothing was recorded
            rec.discard()
        raise
    stop = StopFlag()
    old = install_stop_handlers(stop, "record")
    try:
        say = lambda line: print(f"record: {line}", file=sys.stderr, flush=True)  # noqa: E731
        for frame in capture_frames(feed, cameras, cfg, stop, progress=say):
            check_image_size(frame, rig, frame.index)
            rec.add_frame(frame.t, frame.left, frame.right, robot=frame.robot_rows)
            say(f"frame {frame.index + 1} t={frame.t:.3f} s "
                f"({len(frame.robot_rows)} robot row{'s' if len(frame.robot_rows) != 1 else ''})")
    finally:
        close_inputs(old, rec, feed, cameras)
    why = stop_reason(stop, cfg, rec.n_frames, cameras)
    print(f"recorded {rec.n_frames} frames and {rec.n_robot_rows} robot rows to {args.session} ({why})")
    return 0
