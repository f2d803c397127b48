"""``handeye rig``: calibrate the stereo rig from image pairs of a planar board, write ``rig.yaml``."""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import sys

HELP = "calibrate the stereo rig from image pairs of a chessboard or ChArUco board; write rig.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--left", required=True, metavar="PATTERN",
                   help="left images: a glob ('pairs/left_*.png') or a printf pattern ('pairs/left_%%03d.png'); "
                        "paired with --right in sorted (natural) order")
    p.add_argument("--right", required=True, metavar="PATTERN", help="right images, as --left")
    p.add_argument("--board", required=True, metavar="SPEC",
                   help="chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:25) or "
                        "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT (squares, e.g. charuco:8x6:30:22:DICT_5X5_100)")
    p.add_argument("--out", required=True, metavar="RIG_YAML", help="rig file to write (OpenCV FileStorage YAML)")
    p.add_argument("--model", choices=("5", "8", "rational"), default="5",
                   help="distortion model: 5 coefficients k1 k2 p1 p2 k3 (default, 3-10 mm lenses) or the "
                        "rational model's 8 (8 and rational are the same; wide-angle lenses)")
    p.add_argument("--report", metavar="PNG", default=None,
                   help="also draw the per-pair errors and the corners' coverage of both images (needs matplotlib)")


def expand_pattern(pattern: str, what: str) -> list:
    """The files a glob or printf pattern (``%d``, ``%03d``) names, in natural sort order."""
    import glob
    import re
    from pathlib import Path

    text = str(pattern)
    if re.search(r"%0?\d*d", text):
        parts = re.split(r"%0?\d*d", text)
        rx = re.compile("".join(re.escape(s) + (r"(\d+)" if i < len(parts) - 1 else "") for i, s in enumerate(parts)))
        names = [p for p in glob.glob("*".join(glob.escape(s) for s in parts)) if rx.fullmatch(p)]
    else:
        names = glob.glob(text)
    names = [n for n in names if not Path(n).is_dir()]  # a FIFO or a device among them is named when read

    def natural(name):
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]

    if not names:
        raise HandeyeError(f"{what} {text!r}: matches no file; give a glob such as 'pairs/left_*.png' or a printf "
                           "pattern such as 'pairs/left_%03d.png' (quote it so the shell leaves it alone)")
    return sorted(names, key=natural)


def _progress(done: int, total: int) -> None:
    tty = sys.stderr.isatty()
    if tty:
        print(f"\rhandeye rig: detecting the board: {done}/{total} pairs", end="" if done < total else "\n",
              file=sys.stderr, flush=True)
    elif done == total or done % max(1, total // 10) == 0:
        print(f"handeye rig: detecting the board: {done}/{total} pairs", file=sys.stderr, flush=True)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from irhandeye.formats.files import check_output_path
    from irhandeye.vision.board import parse_board
    from irhandeye.vision.rig import write_rig_yaml
    from irhandeye.vision.stereo_calibration import calibrate_stereo, detect_pairs

    board = parse_board(args.board)
    out = check_output_path(args.out, "--out")
    if args.report is not None:
        from irhandeye.plot import figure_format

        try:
            figure_format(args.report, "--report")
        except ModuleNotFoundError:
            raise HandeyeError("--report: matplotlib is not installed (pip install 'irhandeye[plot]' or pip "
                               "install matplotlib)") from None
    lefts = expand_pattern(args.left, "--left")
    rights = expand_pattern(args.right, "--right")
    if len(lefts) != len(rights):
        raise HandeyeError(f"--left matches {len(lefts)} files, --right {len(rights)}: every left image needs its "
                           "right image (check the two patterns)")
    dets, size = detect_pairs(lefts, rights, board, progress=_progress)
    cal = calibrate_stereo(dets, size, board, model=args.model)
    for p in cal.pairs:
        names = f"{Path(lefts[p.index]).name}, {Path(rights[p.index]).name}"
        if p.status == "used":
            print(f"pair {p.index + 1:3d} ({names}): found in both views, RMS {p.rms_px:.3f} px")
        elif p.status == "dropped":
            print(f"pair {p.index + 1:3d} ({names}): dropped: {p.reason}")
        else:
            print(f"pair {p.index + 1:3d} ({names}): not used: {p.reason}")
    n_drop = sum(p.status == "dropped" for p in cal.pairs)
    print(f"pairs used: {cal.n_used} of {len(cal.pairs)}" + (f" ({n_drop} dropped as outliers)" if n_drop else ""))
    print(f"RMS reprojection error: {cal.rms_px:.3f} px stereo (left {cal.rms_left_px:.3f} px, right "
          f"{cal.rms_right_px:.3f} px alone)")
    for name, K in (("left", cal.K1), ("right", cal.K2)):
        print(f"{name} camera: fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px")
    angle = float(np.degrees(np.arccos(np.clip((np.trace(cal.R) - 1) / 2, -1.0, 1.0))))
    print(f"baseline: {1e3 * cal.baseline_m:.2f} mm, rotation between the cameras {angle:.2f} deg")
    print(f"rectified epipolar error: {cal.epipolar_rms_px:.3f} px RMS, {cal.epipolar_max_px:.3f} px max")
    for name, cov in (("left", cal.coverage_left), ("right", cal.coverage_right)):
        line = f"corners cover {100 * cov.fraction:.0f} % of the {name} image"
        if cov.warning:
            where = f"; none in the {', the '.join(cov.uncovered)}" if cov.uncovered else ""
            print(f"warning: {line}{where}: add pairs with the board there, the lens model extrapolates "
                  "outside the corners", file=sys.stderr)
        print(line)
    write_rig_yaml(out, image_size=cal.image_size, K1=cal.K1, D1=cal.D1, K2=cal.K2, D2=cal.D2, R=cal.R, T=cal.T,
                   extra={"rms_px": cal.rms_px, "pairs": cal.n_used, "board": board.spec,
                          "distortion_model": args.model})
    print(f"{out}: written")
    if args.report is not None:
        _plot_report(cal, args.report)
        print(f"{args.report}: written")
    return 0


def _plot_report(cal, path) -> None:
    """Per-pair RMS errors (used and dropped pairs) and the corners of every used view in both images."""
    import numpy as np

    from irhandeye.plot import import_pyplot, save_figure

    plt = import_pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    ax = axes[0]
    idx = [p.index + 1 for p in cal.pairs if p.status == "used"]
    ax.bar(idx, [p.rms_px for p in cal.pairs if p.status == "used"], color="tab:blue", label="used")
    dropped = [p.index + 1 for p in cal.pairs if p.status == "dropped"]
    if dropped:
        ax.bar(dropped, [float(p.reason.split(" px")[0]) for p in cal.pairs if p.status == "dropped"],
               color="tab:red", label="dropped")
    missing = [p.index + 1 for p in cal.pairs if p.status == "missing"]
    if missing:
        ax.plot(missing, np.zeros(len(missing)), "kx", label="board not found")
    ax.axhline(cal.rms_px, color="k", lw=0.8, ls="--", label=f"stereo RMS {cal.rms_px:.3f} px")
    ax.set_xlabel("pair")
    ax.set_ylabel("RMS reprojection error, px")
    ax.legend(fontsize=8)
    w, h = cal.image_size
    used = {p.index for p in cal.pairs if p.status == "used"}
    for ax, side, cov, name in ((axes[1], 0, cal.coverage_left, "left"), (axes[2], 1, cal.coverage_right, "right")):
        ax.imshow(cov.mask, extent=(0, w, h, 0), cmap="Greys", vmin=0, vmax=4, interpolation="nearest")
        for k, det in enumerate(cal.detections):
            if k in used:
                c = det[side].corners
                ax.plot(c[:, 0], c[:, 1], ".", ms=2)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name} image: corners cover {100 * cov.fraction:.0f} %", fontsize=10)
    fig.suptitle(f"handeye rig: {cal.n_used} pairs, baseline {1e3 * cal.baseline_m:.2f} mm, epipolar error "
                 f"{cal.epipolar_rms_px:.3f} px RMS")
    fig.tight_layout()
    save_figure(fig, path, "--report")
    plt.close(fig)
