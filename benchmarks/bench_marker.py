"""``handeye marker``: speed on 100 frames, and X from a learned layout against X from the true one.

    python benchmarks/bench_marker.py [--out-dir /tmp/bench_marker] [--skip-render] [--sessions m1,m2]

Renders unseen sessions (``handeye render``, the options below; the rendered
``marker.yaml`` is the true layout), then for each:

1. ``handeye replay`` with the true layout: the reference error of X;
2. for each perturbation (0.3 mm: calipers; 1 mm: a rough drawing), every LED
   of ``marker.yaml`` moved by that much in a seeded random direction:
   ``handeye replay --marker`` with it (what a user would get), then
   ``handeye marker --initial`` it and ``replay --marker`` the learned layout;
3. the learned LEDs against the truth in the same marker frame (the truth
   rigidly aligned to the start, which the learned layout keeps).

Prints one markdown row per session and perturbation, and the wall and CPU
time of ``handeye marker`` on the 100-frame session (target: under 10 s).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SESSIONS = {
    "m1": "--mode stopgo --frames 100 --marker 5 --distortion --seed 41",
    "m2": "--mode stopgo --frames 60 --size 1280x1024 --marker 5 --toe-in 6 --distortion --strays 2 --seed 42",
    "m3": "--mode stopgo --frames 50 --marker 4 --hidden-prob 0.05 --seed 43",
    "m4": "--mode continuous --frames 60 --marker 5 --rectified --seed 44",
}
PERTURBATIONS_MM = (0.3, 1.0)


def _handeye(*args: str) -> tuple[subprocess.CompletedProcess, float, float]:
    """Run handeye; (process, wall s, CPU s of the child)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "irhandeye", *args], capture_output=True, text=True)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return p, wall, cpu


def perturbed(points, mm: float, seed: int) -> np.ndarray:
    """Every LED moved by ``mm`` in a random direction (seeded)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=np.shape(points))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(points, float) + 1e-3 * mm * d


def _error(path: Path, label: str) -> tuple[float, float]:
    if not path.is_file():
        return float("nan"), float("nan")
    import numpy as np

    from irhandeye.calib.transforms import rotation_error_deg, translation_error
    from irhandeye.vision.session import load_session

    res = json.loads(path.read_text())
    truth = load_session(res["session"]).truth["cam2gripper"]
    X = np.array(res["cam2gripper"])
    return rotation_error_deg(X, truth), 1e3 * translation_error(X, truth)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default="/tmp/bench_marker")
    ap.add_argument("--skip-render", action="store_true")
    ap.add_argument("--sessions", default=",".join(SESSIONS))
    args = ap.parse_args(argv)
    from irhandeye.vision.marker import load_marker, make_marker, write_marker_yaml
    from irhandeye.vision.pose import kabsch

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [s for s in args.sessions.split(",") if s]
    print("| session | start off by | replay with the start: deg, mm | true layout: deg, mm | learned: deg, mm "
          "| ratio rot, trans | learned LEDs vs truth: max mm | frames used | marker wall s (CPU s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        s = out / name
        if not args.skip_render or not s.is_dir():
            p, _, _ = _handeye("render", str(s), *SESSIONS[name].split(), "--force")
            if p.returncode:
                print(p.stderr, file=sys.stderr)
                return 1
        truth = load_marker(s / "marker.yaml")
        ref = out / f"{name}-true.json"
        _handeye("replay", str(s), "--out", str(ref), "--quiet")
        e_true = _error(ref, "true")
        for k, mm in enumerate(PERTURBATIONS_MM):
            start = out / f"{name}-start-{mm:g}.yaml"
            write_marker_yaml(start, make_marker(perturbed(truth.points, mm, 100 + k), "perturbed"))
            r_start = out / f"{name}-start-{mm:g}.json"
            p0, _, _ = _handeye("replay", str(s), "--marker", str(start), "--out", str(r_start), "--quiet")
            e_start = _error(r_start, "start") if p0.returncode == 0 else (float("nan"), float("nan"))
            learned = out / f"{name}-learned-{mm:g}.yaml"
            p, wall, cpu = _handeye("marker", str(s), "--initial", str(start), "--out", str(learned), "--quiet")
            if p.returncode:
                print(f"| {name} | {mm:g} mm | marker refused: {p.stderr.strip()} |")
                continue
            r_learned = out / f"{name}-learned-{mm:g}.json"
            _handeye("replay", str(s), "--marker", str(learned), "--out", str(r_learned), "--quiet")
            e_learned = _error(r_learned, "learned")
            L = load_marker(learned).points
            f = kabsch(truth.points, load_marker(start).points, backend="numpy")
            exp = truth.points @ f.R.T + f.t
            led_err = 1e3 * np.linalg.norm(L - exp, axis=1).max()
            used = next((line.split()[2] for line in p.stdout.splitlines() if line.startswith("frames used")), "?")
            start_text = "no calibration" if p0.returncode else f"{e_start[0]:.4f}, {e_start[1]:.3f}"
            print(f"| {name} | {mm:g} mm | {start_text} | {e_true[0]:.4f}, {e_true[1]:.3f} | "
                  f"{e_learned[0]:.4f}, {e_learned[1]:.3f} | {e_learned[0] / e_true[0]:.2f}, "
                  f"{e_learned[1] / e_true[1]:.2f} | {led_err:.4f} | {used} | {wall:.1f} ({cpu:.1f}) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
