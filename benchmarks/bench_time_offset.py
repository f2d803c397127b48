"""The camera-robot time offset: ``auto`` against ``0`` and against the true offset given as a number.

    python benchmarks/bench_time_offset.py [--out-dir /tmp/bench_time_offset] [--skip-render] [--quick]

Renders unseen continuous sessions (``handeye render --mode continuous``, 15 Hz
cameras, 125 Hz robot, 120 frames, seeds and paths that no test or fixture
uses), runs the vision pipeline on each once (``handeye track``), and then, for
every camera clock offset in [-80, 80] ms, pairs the marker poses with the
robot log three ways and calibrates each as ``handeye replay`` does (the online
calibrator's fused X, ``irhandeye.cmd_replay.StreamSolver``):

* ``0``: the robot pose at the frame's stamp (today's replay);
* ``true``: at ``frame_t - offset`` with the true offset given as a number;
* ``auto``: at ``frame_t - tau`` with tau = ``calib.time_offset.offset_to_use`` of
  ``estimate_time_offset`` (0 where it says the offset is not observable or the
  estimate is within 3 stds of 0).

A session "rendered with offset tau" differs from the same session with none
only in the stamps of ``frames.csv`` (the images are the same bytes:
``tests/irhandeye/test_cli_render_time_offset.py``), so each session is rendered
and tracked once and its stamps shifted; ``--check-render`` renders one session
with ``--time-offset`` and checks that the tracked poses are the same.

Printed: one markdown row per (session, offset) with the offset's error and
std, the error of X for each way, and the ratio of auto's X error to the error
of the same session with no offset (the issue's target: <= 1.2); then the
stop-and-go and zero-offset fixtures, where ``auto`` must leave X as it is.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SESSIONS = {
    "t1": "--rectified --seed 31",
    "t2": "--rectified --strays 1 --seed 32",
    "t3": "--distortion --seed 33",
    "t4": "--distortion --strays 2 --hidden-prob 0.05 --seed 34",
    "t5": "--size 1280x1024 --marker 5 --distortion --robot-noise-mm 0.05 --robot-noise-deg 0.005 --seed 35",
    "t6": "--rectified --hidden-prob 0.05 --seed 36",
    "t7": "--distortion --toe-in 6 --strays 1 --seed 37",
}
COMMON = "--mode continuous --frames 120 --fps 15 --robot-rate 125"
OFFSETS_MS = (-80.0, -45.0, -17.0, -3.0, 0.0, 5.0, 25.0, 40.0, 62.0, 80.0)
FIXTURES = ("stopgo-raw", "approach-35", "continuous-rectified")


def _handeye(*args: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "irhandeye", *args], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"handeye {' '.join(args)} failed: {proc.stderr.strip()[-400:]}")


def track(session: Path, poses: Path, skip: bool) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,), cam2marker (n, 4, 4)) of the frames where the marker was found."""
    from irhandeye.calib.transforms import pose_vector_to_matrix

    if not (skip and poses.exists()):
        _handeye("track", str(session), "--out", str(poses))
    rows = np.genfromtxt(poses, delimiter=",", names=True)
    ok = rows["ok"] == 1
    P = pose_vector_to_matrix(np.column_stack([rows[k][ok] for k in ("x", "y", "z", "rx", "ry", "rz")]))
    return rows["t"][ok], P


def solve(ft, P, robot, offset: float):
    """The X of ``handeye replay``'s result from the poses paired at ``ft - offset`` (None if no calibration)."""
    from irhandeye.calib.errors import HandeyeError
    from irhandeye.solving import StreamSolver

    Q, ok = robot.track.poses_at(ft - offset)
    solver = StreamSolver("adaptive", "residual")
    for t, p, q in zip(ft[ok], P[ok], Q[ok]):
        solver.add(t, p, q)
    try:
        res = solver.result()
    except HandeyeError:
        return None
    return np.array(res["cam2gripper"]) if res.get("cam2gripper_source") == "fused" else None


def errors(X, X_true) -> tuple[float, float]:
    from irhandeye.calib.transforms import rotation_error_deg, translation_error

    if X is None:
        return float("nan"), float("nan")
    return rotation_error_deg(X, X_true), 1e3 * translation_error(X, X_true)


def fmt(e) -> str:
    return f"{e[0]:.4f} / {e[1]:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default="/tmp/bench_time_offset", type=Path)
    ap.add_argument("--skip-render", action="store_true", help="reuse sessions and poses already in --out-dir")
    ap.add_argument("--quick", action="store_true", help="two sessions only")
    ap.add_argument("--check-render", action="store_true",
                    help="also render t1 with --time-offset 0.04 and check its tracked poses equal t1's")
    args = ap.parse_args(argv)

    from irhandeye.calib.time_offset import estimate_time_offset, offset_to_use
    from irhandeye.robot.replay import read_robot_csv

    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    names = list(SESSIONS)[:2] if args.quick else list(SESSIONS)
    offsets = ", ".join(f"{o:g}" for o in OFFSETS_MS)
    print(f"sessions: handeye render {COMMON} + the options below; offsets {offsets} ms")
    print()
    print("| session | offset ms | auto ms (std) | auto err ms | X err 0 (deg / mm) | X err true | X err auto "
          "| auto / no offset | joint X err | auto s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    worst_offset, worst_ratio, worst_ratio_mm = 0.0, 0.0, 0.0
    for name in names:
        sdir = out / name
        if not (args.skip_render and (sdir / "frames.csv").exists()):
            _handeye("render", str(sdir), *COMMON.split(), *SESSIONS[name].split(), "--force")
        ft0, P = track(sdir, out / f"{name}_poses.csv", args.skip_render)
        robot = read_robot_csv(sdir / "robot.csv", warn=lambda line: None)
        X_true = np.array(yaml.safe_load((sdir / "truth.yaml").read_text())["cam2gripper"])
        ref = errors(solve(ft0, P, robot, 0.0), X_true)  # the same session with no offset
        for off_ms in OFFSETS_MS:
            tau = off_ms * 1e-3
            ft = ft0 + tau  # the stamps of the session rendered with --time-offset tau
            t0 = time.perf_counter()
            est = estimate_time_offset(ft, P, robot.track.t, robot.track.gripper2base, curve=False)
            dt = time.perf_counter() - t0
            tau_hat = offset_to_use(est)
            e0 = errors(solve(ft, P, robot, 0.0), X_true)
            et = errors(solve(ft, P, robot, tau), X_true)
            ea = errors(solve(ft, P, robot, tau_hat), X_true)
            ej = errors(est.cam2gripper, X_true)
            ratio = (ea[0] / ref[0], ea[1] / ref[1])
            worst_offset = max(worst_offset, abs(tau_hat - tau) if est.time_offset_s is None
                               else abs(est.time_offset_s - tau))
            worst_ratio = max(worst_ratio, ratio[0])
            worst_ratio_mm = max(worst_ratio_mm, ratio[1])
            shown = "None: " + est.reason if est.time_offset_s is None else \
                f"{1e3 * est.time_offset_s:.3f} ({1e3 * est.time_offset_std_s:.3f}){'' if tau_hat else ', 0 used'}"
            err = tau_hat - tau if est.time_offset_s is None else est.time_offset_s - tau
            print(f"| {name} | {off_ms:g} | {shown} | {1e3 * err:+.3f} | {fmt(e0)} | {fmt(et)} | "
                  f"{fmt(ea)} | {ratio[0]:.2f} / {ratio[1]:.2f} | {fmt(ej)} | {dt:.2f} |", flush=True)
    print()
    print(f"worst offset error {1e3 * worst_offset:.3f} ms (target 2, goal 0.5); worst X error ratio auto / no "
          f"offset {worst_ratio:.2f} (rotation), {worst_ratio_mm:.2f} (translation) (target 1.2)")

    print()
    print("| fixture | auto | X err today (deg / mm) | X err auto |")
    print("|---|---|---|---|")
    for name in FIXTURES:
        sdir = ROOT / "fixtures" / name
        ft, P = track(sdir, out / f"fixture_{name}_poses.csv", args.skip_render)
        robot = read_robot_csv(sdir / "robot.csv", warn=lambda line: None)
        X_true = np.array(yaml.safe_load((sdir / "truth.yaml").read_text())["cam2gripper"])
        truth_off = float(yaml.safe_load((sdir / "truth.yaml").read_text()).get("time_offset_s", 0.0))
        est = estimate_time_offset(ft, P, robot.track.t, robot.track.gripper2base, curve=False)
        tau_hat = offset_to_use(est)
        shown = "None: " + est.reason if est.time_offset_s is None else \
            (f"{1e3 * est.time_offset_s:.3f} ms ({1e3 * est.time_offset_std_s:.3f}){'' if tau_hat else ', 0 used'}, "
             f"true {1e3 * truth_off:g} ms")
        print(f"| {name} | {shown} | {fmt(errors(solve(ft, P, robot, 0.0), X_true))} | "
              f"{fmt(errors(solve(ft, P, robot, tau_hat), X_true))} |", flush=True)

    if args.check_render:
        sdir = out / "t1_offset"
        _handeye("render", str(sdir), *COMMON.split(), *SESSIONS["t1"].split(), "--time-offset", "0.04", "--force")
        fa, Pa = track(sdir, out / "t1_offset_poses.csv", False)
        fb, Pb = track(out / "t1", out / "t1_poses.csv", True)
        same = np.array_equal(Pa, Pb) and np.allclose(fa - fb, 0.04, atol=1e-12)
        print()
        print(f"t1 rendered with --time-offset 0.04: tracked poses {'equal' if same else 'DIFFER from'} t1's, "
              f"stamps 40 ms later")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
