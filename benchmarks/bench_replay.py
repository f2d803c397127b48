"""Accuracy of ``handeye replay`` against truth: the bundled fixtures and freshly rendered sessions.

    python benchmarks/bench_replay.py [--out-dir /tmp/bench_replay] [--skip-render]

Renders the unseen sessions of the README's accuracy table (``handeye render``
with the seeds and options below), replays every session with the default
policy, and prints one markdown row per session: frames used, rotation and
translation error of the fused X against ``truth.yaml``, the fused standard
deviations, and the wall time of the replay. Then the paper's real experiment
(Sec. 4.2, Table 1): ``fixtures/approach-35`` with each policy and its number
of calibrations.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

UNSEEN = {
    "u1": "--mode stopgo --frames 50 --distortion --strays 2 --hidden-prob 0.05 --seed 17",
    "u2": "--mode continuous --frames 60 --rectified --fps 10 --robot-rate 125 --seed 18",
    "u3": "--mode approach --size 1280x1024 --marker 5 --toe-in 6 --distortion --seed 19",
    "u4": "--mode stopgo --frames 40 --size 1280x1024 --marker 5 --toe-in 6 --distortion --strays 3 "
          "--hidden-prob 0.1 --seed 20",
    "u5": "--mode stopgo --frames 50 --bit-depth 16 --distortion --robot-noise-mm 0.1 --robot-noise-deg 0.01 "
          "--strays 1 --seed 21",
    "u6": "--mode continuous --frames 60 --size 1280x1024 --marker 5 --distortion --robot-noise-mm 0.05 "
          "--robot-noise-deg 0.005 --seed 22",
}
FIXTURES = ("stopgo-raw", "continuous-rectified", "approach-35")


def _handeye(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "irhandeye", *args], capture_output=True, text=True)


def _replay(session: Path, out: Path, policy: str = "adaptive") -> tuple[dict, float]:
    t0 = time.perf_counter()
    p = _handeye("replay", str(session), "--out", str(out), "--policy", policy, "--quiet")
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"replay {session} failed: {p.stderr.strip()}")
    return json.loads(out.read_text()), dt


def _errors(res: dict, session: Path) -> tuple[float, float]:
    import numpy as np
    import yaml

    from irhandeye.calib.transforms import rotation_error_deg, translation_error

    X = np.array(res["cam2gripper"])
    X_true = np.array(yaml.safe_load((session / "truth.yaml").read_text())["cam2gripper"])
    return rotation_error_deg(X, X_true), 1000.0 * translation_error(X, X_true)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default="/tmp/bench_replay", type=Path)
    ap.add_argument("--skip-render", action="store_true", help="reuse sessions rendered before")
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    sessions = [(f"`fixtures/{n}`", ROOT / "fixtures" / n, "see `fixtures/README.md`") for n in FIXTURES]
    for name, opts in UNSEEN.items():
        path = args.out_dir / name
        if not (args.skip_render and (path / "session.yaml").is_file()):
            p = _handeye("render", str(path), *opts.split(), "--force")
            if p.returncode != 0:
                raise SystemExit(f"render {name} failed: {p.stderr.strip()}")
        sessions.append((name, path, f"`{opts}`"))

    print("| session | made with | frames used | rotation error | translation error | fused std | replay |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    worst = (0.0, 0.0)
    for name, path, how in sessions:
        res, dt = _replay(path, args.out_dir / f"{path.name}.json")
        rot, trans = _errors(res, path)
        worst = (max(worst[0], rot), max(worst[1], trans))
        n = (res["frames_used"] + res["frames_skipped"] + res["frames_without_marker"]
             + res["frames_outside_robot_span"])
        f = res["fused"]
        print(f"| {name} | {how} | {res['frames_used']} / {n} | {rot:.4f} deg | {trans:.3f} mm | "
              f"{f['std_rotation_deg']:.4f} deg, {f['std_translation_mm']:.3f} mm | {dt:.1f} s |")
    print(f"\nworst: {worst[0]:.4f} deg, {worst[1]:.3f} mm (target 0.1 deg, 1.5 mm)")

    approach = ROOT / "fixtures" / "approach-35"
    print("\n| policy | calibrations | fused X vs truth |")
    print("| --- | --- | --- |")
    from irhandeye.calib.online import POLICIES

    for policy in POLICIES:
        res, _ = _replay(approach, args.out_dir / f"approach-{policy}.json", policy)
        rot, trans = _errors(res, approach)
        print(f"| {policy} | {res['calibrations']} | {rot:.4f} deg, {trans:.3f} mm |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
