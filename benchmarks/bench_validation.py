"""The held-out validation's honesty ratio on rendered sessions, and on sessions with a planted bias.

    python benchmarks/bench_validation.py [--out-dir /tmp/bench_validation] [--skip-render] [--quick]

Renders unseen sessions (``handeye render``: stop-and-go and continuous, seeds
no test or fixture uses), runs the vision pipeline on each once (``handeye
track``) and calibrates from the poses (``handeye solve``, as ``replay``
does), then prints one markdown row per session with the result's
``validation`` block: held-out RMS and expected RMS (position of the marker in
the camera frame, mm; rotation, deg), their ratios, the fused std and the std
at the marker's mean position, and X's true error.

Planted biases (the ratio should exceed 1.5 and the warning appear):

* ``baseline +1 %``: a continuous session's tracked poses with every marker
  1 % farther from the camera, as a rig baseline (``T``) 1 % too long makes
  the triangulated points;
* ``offset 40 ms, not corrected``: a continuous session whose camera clock runs
  40 ms ahead, calibrated with ``--time-offset 0``;
* a stop-and-go session with ``baseline +1 %``: in a stop-and-go session
  the stations' errors are independent whatever their cause, so held-out
  validation cannot tell a scale error from noise (reported, not expected
  to warn).

Last, the cost of leave-one-out against the number of stations (synthetic
stations, ``calib.validation.validate_held_out``), which sets
``ValidationConfig.max_leave_one_out``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

STOPGO = "--mode stopgo --frames 40"
CONTINUOUS = "--mode continuous --frames 80 --fps 10 --robot-rate 125"
SESSIONS = {
    "s1": f"{STOPGO} --seed 61",
    "s2": f"{STOPGO} --distortion --strays 1 --seed 62",
    "s3": f"{STOPGO} --hidden-prob 0.05 --seed 63",
    "s4": f"{STOPGO} --marker 5 --rectified --seed 64",
    "s5": f"{STOPGO} --robot-noise-mm 0.05 --robot-noise-deg 0.005 --seed 65",
    "c1": f"{CONTINUOUS} --seed 71",
    "c2": f"{CONTINUOUS} --rectified --strays 1 --seed 72",
    "c3": f"{CONTINUOUS} --distortion --seed 73",
    "c4": f"{CONTINUOUS} --time-offset 0.025 --seed 74",
    "c5": f"{CONTINUOUS} --marker 5 --seed 75",
}
QUICK = ("s1", "s2", "c1", "c2")
BIASED = {
    # name: (session rendered, rig baseline factor, --time-offset given to solve)
    "c1 baseline +1 %": ("c1", 1.01, "auto"),
    "c2 baseline +1 %": ("c2", 1.01, "auto"),
    "c6 offset 40 ms, not corrected": (f"{CONTINUOUS} --time-offset 0.040 --seed 76", 1.0, "0"),
    "c7 offset 25 ms, not corrected": (f"{CONTINUOUS} --time-offset 0.025 --seed 77", 1.0, "0"),
    "s1 baseline +1 % (stop-and-go)": ("s1", 1.01, "auto"),
}


def _handeye(*args: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "irhandeye", *args], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"handeye {' '.join(args)} failed: {proc.stderr.strip()[-400:]}")
    return proc.stdout


def render(out: Path, spec: str, skip: bool) -> None:
    if skip and (out / "robot.csv").exists():
        return
    if out.exists():
        shutil.rmtree(out)
    _handeye("render", str(out), *spec.split())


def scaled_poses(poses: Path, out: Path, factor: float) -> Path:
    """The tracked poses with every marker ``factor`` times farther from the camera: a baseline that long."""
    from irhandeye.calib.transforms import invert, matrix_to_pose_vector, pose_vector_to_matrix

    rows = np.genfromtxt(poses, delimiter=",", names=True)
    ok = rows["ok"] == 1
    P = pose_vector_to_matrix(np.column_stack([rows[k][ok] for k in ("x", "y", "z", "rx", "ry", "rz")]))
    marker2cam = invert(P)
    marker2cam[:, :3, 3] *= factor  # triangulated points scale with the baseline about the camera centre
    v = matrix_to_pose_vector(invert(marker2cam))
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:
        f.write("t,ok,x,y,z,rx,ry,rz\n")
        for t, row in zip(rows["t"][ok], v):
            f.write(",".join(repr(float(x)) for x in (t, 1, *row)) + "\n")
    return out


def solve(session: Path, poses: Path, out: Path, offset: str, skip: bool) -> dict:
    if not (skip and poses.exists()):
        _handeye("track", str(session), "--out", str(poses))
    _handeye("solve", str(poses), str(session / "robot.csv"), "--out", str(out), "--time-offset", offset,
             "--truth", str(session / "truth.yaml"))
    return json.loads(out.read_text())


def row(name: str, r: dict) -> str:
    v, f, e = r["validation"], r["fused"], r.get("error_vs_truth") or {}
    warn = "yes" if v.get("warning") else "no"
    return (f"| {name} | {v['stations']} | {v['rms_mm']:.3f} | {v['expected_rms_mm']:.3f} | **{v['ratio_mm']:.2f}** | "
            f"{v['rms_deg']:.4f} | {v['expected_rms_deg']:.4f} | **{v['ratio_deg']:.2f}** | {warn} | "
            f"{f['std_rotation_deg']:.4f} / {f['std_translation_mm']:.3f} | {f['std_at_point_mm']:.3f} | "
            f"{e.get('rotation_deg', float('nan')):.4f} / {e.get('translation_mm', float('nan')):.3f} |")


HEADER = ("| session | stations | held-out mm | expected mm | ratio mm | held-out deg | expected deg | ratio deg | "
          "warning | std deg / mm | std at marker mm | X error deg / mm |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def loo_cost() -> list[tuple[int, float]]:
    """Seconds per station of leave-one-out, on synthetic stations (the validation alone)."""
    from irhandeye.calib.fused import FusedEstimator
    from irhandeye.calib.synthetic import simulate_stream
    from irhandeye.calib.validation import ValidationConfig, validate_held_out

    out = []
    for n in (100, 1000, 5000, 20000):
        s = simulate_stream(np.random.default_rng(1), n, motion="paper", rot_noise=0.0005, trans_noise=0.001)
        est = FusedEstimator()
        for p, q in zip(s.cam2marker, s.gripper2base):
            est.add(p, q, check=False)
        fit = est.batch_estimate()
        Q, P, b = est.inlier_stations()
        t0 = time.perf_counter()
        validate_held_out(Q, P, fit.cam2gripper, fit.marker2base, weights=b,
                          config=ValidationConfig(max_leave_one_out=10**9))
        out.append((n, (time.perf_counter() - t0) / n))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default="/tmp/bench_validation")
    ap.add_argument("--skip-render", action="store_true", help="reuse sessions and poses already in --out-dir")
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)} and the planted biases")
    args = ap.parse_args(argv)
    base = Path(args.out_dir)
    base.mkdir(parents=True, exist_ok=True)
    names = QUICK if args.quick else tuple(SESSIONS)
    print(HEADER)
    ratios = []
    for name in names:
        session = base / name
        render(session, SESSIONS[name], args.skip_render)
        r = solve(session, session / "poses.csv", session / "result.json", "auto", args.skip_render)
        ratios.append((r["validation"]["ratio_mm"], r["validation"]["ratio_deg"]))
        print(row(name, r), flush=True)
    print(f"\nrendered sessions: ratio mm {min(a for a, _ in ratios):.2f}-{max(a for a, _ in ratios):.2f}, "
          f"ratio deg {min(b for _, b in ratios):.2f}-{max(b for _, b in ratios):.2f} (target 0.7-1.5)\n")
    print("planted biases\n\n" + HEADER)
    for name, (spec, factor, offset) in BIASED.items():
        session = base / spec if spec in SESSIONS else base / name.split()[0]
        render(session, SESSIONS.get(spec, spec), args.skip_render or spec in SESSIONS)
        poses = session / "poses.csv"
        if factor != 1.0:
            if not poses.exists():
                _handeye("track", str(session), "--out", str(poses))
            poses = scaled_poses(poses, base / f"{session.name}-scaled{factor:g}.csv", factor)
        r = solve(session, poses, base / f"{session.name}-{factor:g}-{offset}.json", offset, True)
        print(row(name, r), flush=True)
        if r["validation"].get("warning"):
            print(f"|   | warning: {r['validation']['warning']} |")
    print("\nleave-one-out cost (synthetic stations)\n\n| stations | us per station |\n|---|---|")
    for n, sec in loo_cost():
        print(f"| {n} | {1e6 * sec:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
