"""``handeye rig``: wall time on 30 pairs of 1280x1024, and accuracy against the rendered truth.

Renders 30 stereo pairs of a 9x6 chessboard (25 mm squares) at 1280x1024 with
``handeye render --board`` (the default rig with lens distortion, 140 mm
baseline, 4 deg toe-in), then times ``handeye rig`` on them end to end (a fresh
process: imports, reading the PNGs, detection in a process pool over the
cores, both calibrations, writing rig.yaml), and prints the errors of the
result against the true rig.yaml. It then compares, on the same detections,
the two ways of the stereo step (refine the per-camera intrinsics in
``stereoCalibrate`` or fix them) and the two distortion models, against the
truth, on the chessboard and on a ChArUco board:

    python benchmarks/bench_rig.py [--pairs 30] [--size 1280x1024] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HANDEYE = [sys.executable, "-m", "irhandeye"]


def _errors(rig, truth) -> str:
    import cv2

    f = max(abs(rig.K1[0, 0] / truth.K1[0, 0] - 1), abs(rig.K1[1, 1] / truth.K1[1, 1] - 1),
            abs(rig.K2[0, 0] / truth.K2[0, 0] - 1), abs(rig.K2[1, 1] / truth.K2[1, 1] - 1))
    c = max(np.abs(rig.K1[:2, 2] - truth.K1[:2, 2]).max(), np.abs(rig.K2[:2, 2] - truth.K2[:2, 2]).max())
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(rig.R @ truth.R.T)[0]))
    return (f"focal {100 * f:.3f} % max, principal point {c:.2f} px max, baseline "
            f"{1e3 * (rig.baseline_m - truth.baseline_m):+.3f} mm, T {1e3 * np.abs(rig.T - truth.T).max():.3f} mm max, "
            f"R {ang:.4f} deg")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--size", default="1280x1024")
    ap.add_argument("--keep", type=Path, default=None, help="render into (and keep) this directory")
    args = ap.parse_args(argv)

    from irhandeye.vision.board import parse_board
    from irhandeye.vision.rig import load_rig
    from irhandeye.vision.stereo_calibration import calibrate_stereo, detect_pairs

    root = Path(tempfile.mkdtemp(prefix="bench_rig_")) if args.keep is None else args.keep
    try:
        for spec in ("chessboard:9x6:25", "charuco:10x7:25:18:DICT_5X5_100"):
            d = root / spec.split(":")[0]
            root.mkdir(parents=True, exist_ok=True)
            if not (d / "rig.yaml").exists():
                t = time.perf_counter()
                subprocess.run([*HANDEYE, "render", str(d), "--board", spec, "--frames", str(args.pairs), "--size",
                                args.size, "--seed", "7"], check=True, stderr=subprocess.DEVNULL)
                print(f"rendered {args.pairs} pairs of {spec} at {args.size} in {time.perf_counter() - t:.1f} s")
            out = d / "out.yaml"
            import resource

            t = time.perf_counter()
            cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            run = subprocess.run([*HANDEYE, "rig", "--left", str(d / "left_*.png"), "--right", str(d / "right_*.png"),
                                  "--board", spec, "--out", str(out)], check=True, capture_output=True, text=True)
            wall = time.perf_counter() - t
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
            print(f"handeye rig on {args.pairs} pairs of {args.size}, {spec}: {wall:.1f} s wall, {cpu:.1f} s CPU "
                  f"(all processes; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
            for line in run.stdout.splitlines():
                if line.startswith(("pairs used", "RMS", "baseline", "rectified", "corners")):
                    print("   ", line)
            truth = load_rig(d / "rig.yaml")
            print("    vs truth:", _errors(load_rig(out), truth))
            board = parse_board(spec)
            lefts, rights = sorted(d.glob("left_*.png")), sorted(d.glob("right_*.png"))
            t = time.perf_counter()
            dets, size = detect_pairs(lefts, rights, board)
            print(f"    detection alone: {time.perf_counter() - t:.1f} s")
            for model in ("5", "8"):
                for intr in ("refine", "fixed"):
                    cal = calibrate_stereo(dets, size, board, model=model, intrinsics=intr)
                    from irhandeye.vision.rig import make_rig

                    rig = make_rig(image_size=size, K1=cal.K1, D1=cal.D1, K2=cal.K2, D2=cal.D2, R=cal.R, T=cal.T)
                    print(f"    model {model}, {intr:6s}: stereo RMS {cal.rms_px:.4f} px, epipolar "
                          f"{cal.epipolar_rms_px:.4f} px; {_errors(rig, truth)}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
