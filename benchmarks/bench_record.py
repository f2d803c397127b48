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

Then the capture loop's side: frames handed to the recorder at ``--rate`` per
second (as ``handeye record --mode continuous`` does), with ``fsync``, written
in the loop (``background=False``) and by the writer thread (``background=True``,
what ``record`` and ``calibrate --session`` use). Prints how long each
``add_frame`` call held the loop (median, p99, max) and the ratio of the maxima:
a stall of the disk held the loop up for as long before the writer thread.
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


def _loop_waits(path: Path, frames, pose, rate: float, background: bool) -> np.ndarray:
    """Seconds each add_frame held a loop handing out frames at ``rate`` per second."""
    fixture = ROOT / "fixtures" / "stopgo-raw"
    waits = []
    rec = SessionRecorder(path, rig_path=fixture / "rig.yaml", marker_path=fixture / "marker.yaml",
                          background=background)
    next_t = time.perf_counter()
    for k, img in enumerate(frames):
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        next_t = max(next_t + 1.0 / rate, time.perf_counter())
        t0 = time.perf_counter()
        rec.add_frame(k / rate, img, img, robot=[(k / rate, pose)])
        waits.append(time.perf_counter() - t0)
    rec.close()
    assert rec.n_frames == len(frames)
    return np.array(waits)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="752x582")
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary directory)")
    ap.add_argument("--rate", type=float, default=30.0, help="frames per second handed out in the loop part")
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
        naive = rates["naive (imwrite + append, not crash-safe)"]
        for name, r in rates.items():
            print(f"ratio {name:<39} {r / naive:6.2f} x naive")
        print(f"\nthe loop's wait per frame at {args.rate:g} frames/s, fsync ({args.frames} frames)")
        worst = {}
        for name, bg in (("written in the loop", False), ("writer thread (record's)", True)):
            out = base / f"loop_{int(bg)}"
            wt = _loop_waits(out, frames, pose, args.rate, bg)
            shutil.rmtree(out)
            worst[bg] = wt.max()
            print(f"  {name:<26} median {1e3 * np.median(wt):7.2f} ms  p99 {1e3 * np.percentile(wt, 99):7.2f} ms  "
                  f"max {1e3 * wt.max():7.2f} ms")
        print(f"  ratio of the maxima (writer thread / in the loop) {worst[True] / worst[False]:.3f}")
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
