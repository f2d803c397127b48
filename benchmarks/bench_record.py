"""Frames per second the crash-safe session writer sustains, against a plain writer.

    python benchmarks/bench_record.py [--frames 60] [--size 752x582] [--dir /tmp]

Writes the same stereo frames (a bundled fixture's images, tiled to the size
asked) three ways in the same process: ``SessionRecorder`` with ``fsync``
after each step (the default of ``handeye record``), ``SessionRecorder`` with
``--no-fsync`` (still safe against a killed process), and the obvious
alternative (``cv2.imwrite`` both images, append the CSV rows, no temporary
names, no fsync: not crash-safe). Prints stereo frames per second of each and
the ratios. A stop-and-go recording needs about 1 frame/s; continuous
recording needs the camera rate.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from irhandeye.recorder import SessionRecorder  # noqa: E402


def _frames(n: int, size: tuple[int, int]):
    src = sorted((ROOT / "fixtures" / "stopgo-raw" / "frames").glob("*_left.png"))
    imgs = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in src[:n]]
    w, h = size
    out = []
    for a in imgs:
        reps = (int(np.ceil(h / a.shape[0])), int(np.ceil(w / a.shape[1])))
        out.append(np.tile(a, reps)[:h, :w].copy())
    while len(out) < n:
        out.append(out[len(out) % len(imgs)])
    return out


def _naive(path: Path, frames, pose) -> None:
    (path / "frames").mkdir(parents=True)
    with open(path / "frames.csv", "w") as fc, open(path / "robot.csv", "w") as fr:
        fc.write("t,left,right\n")
        fr.write("t,x,y,z,rx,ry,rz\n")
        for k, img in enumerate(frames):
            cv2.imwrite(str(path / "frames" / f"{k:06d}_left.png"), img)
            cv2.imwrite(str(path / "frames" / f"{k:06d}_right.png"), img)
            fr.write(f"{k * 0.1!r},0.1,0.2,0.3,0.0,0.0,0.0\n")
            fc.write(f"{k * 0.1!r},frames/{k:06d}_left.png,frames/{k:06d}_right.png\n")
            fc.flush()
            fr.flush()


def _recorder(path: Path, frames, pose, durable: bool) -> None:
    fixture = ROOT / "fixtures" / "stopgo-raw"
    with SessionRecorder(path, rig_path=fixture / "rig.yaml", marker_path=fixture / "marker.yaml",
                         durable=durable) as rec:
        for k, img in enumerate(frames):
            rec.add_frame(k * 0.1, img, img, robot=[(k * 0.1, pose)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="752x582")
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary directory)")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    frames = _frames(args.frames, (w, h))
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.2, 0.3]
    base = Path(tempfile.mkdtemp(dir=args.dir, prefix="bench_record_"))
    rates = {}
    try:
        for name, fn in (("naive (imwrite + append, not crash-safe)", lambda p: _naive(p, frames, pose)),
                         ("SessionRecorder, no fsync", lambda p: _recorder(p, frames, pose, False)),
                         ("SessionRecorder, fsync (default)", lambda p: _recorder(p, frames, pose, True))):
            best = 0.0
            for rep in range(2):
                out = base / f"{len(rates)}_{rep}"
                t0 = time.perf_counter()
                fn(out)
                dt = time.perf_counter() - t0
                best = max(best, args.frames / dt)
                shutil.rmtree(out)
            rates[name] = best
            print(f"{name:<45} {best:8.1f} stereo frames/s ({w}x{h}, {args.frames} frames, best of 2)")
    finally:
        shutil.rmtree(base, ignore_errors=True)
    naive = rates["naive (imwrite + append, not crash-safe)"]
    for name, r in rates.items():
        print(f"ratio {name:<39} {r / naive:6.2f} x naive")
    return 0


if __name__ == "__main__":
    sys.exit(main())
