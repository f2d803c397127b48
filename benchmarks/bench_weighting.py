"""The fused estimate's translation weightings on rendered sessions, through the product's commands.

Renders ``--sessions`` sessions that no test or fixture uses (``handeye render``:
stop-and-go, continuous and approach paths, every spot model of
``vision.render.SPOT_MODELS``, raw views with distortion or rectified ones, the 4- and
5-LED markers, robot noise from none to 0.2 mm / 0.02 deg, read noise 0.2 or 1.5 DN),
tracks each once (``handeye track``: the track CSV with each pose's covariance, the
``cov_*`` columns), then solves the same track CSV with every ``--weighting``:

* ``fitted``: one translation variance ``a + c (|t_Q|^2 + |t_P|^2)`` for all stations (the
  weighting before the covariance columns were read);
* ``camera``: a camera-frame covariance estimated from the residuals (what ``auto``
  does for poses from other tools, with no covariance);
* ``covariance``: each station weighted by its pose's own covariance
  (``a I + k R_M Sigma_i R_M^T``; what ``auto`` does on a track CSV of ``handeye track``).

and prints per session X's error against the truth (rotation deg, translation mm) and
the reported std, then over all sessions: the RMS error per weighting, on how many
sessions ``covariance`` is worse than ``fitted`` by more than 1.1x (and better), and the
honesty of the std: ``sqrt(mean((error / std)^2))`` (1 when the std is the expected RMS
error; above 1: the std is too small).

    python benchmarks/bench_weighting.py [--sessions 24] [--jobs 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

WEIGHTINGS = ("fitted", "camera", "covariance")
SPOTS = ("gaussian", "disk-halo", "oblique", "crowded", "defocus", "glare")
ROBOT_NOISE = ((0.0, 0.0), (0.05, 0.005), (0.2, 0.02))  # mm, deg


def session_args(k: int) -> list[str]:
    """The ``handeye render`` options of session k (seeds from 500: no fixture or test uses them)."""
    mode = ("stopgo", "continuous", "approach")[k % 3]
    args = ["--mode", mode, "--seed", str(500 + k), "--spot", SPOTS[k % len(SPOTS)],
            "--marker", "5" if (k // 2) % 2 else "4", "--read-noise", "1.5" if (k // 3) % 2 else "0.2"]
    mm, deg = ROBOT_NOISE[(k // 4) % 3]
    if mm:
        args += ["--robot-noise-mm", str(mm), "--robot-noise-deg", str(deg)]
    if mode == "continuous" and k % 2:
        args += ["--rectified"]
    else:
        args += ["--distortion"]
    if mode == "stopgo":
        args += ["--frames", "40", "--strays", "1"]
    return args


def _cli(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "irhandeye", *args], cwd=cwd, capture_output=True, text=True)


def run_session(k: int, root: str) -> dict:
    d = Path(root) / f"s{k:02d}"
    d.mkdir(parents=True, exist_ok=True)
    spec = session_args(k)
    r = _cli("render", str(d / "session"), "--force", *spec, cwd=d)
    if r.returncode:
        return {"k": k, "spec": spec, "error": r.stderr.strip().splitlines()[-1]}
    r = _cli("track", str(d / "session"), "--out", str(d / "track.csv"), cwd=d)
    if r.returncode:
        return {"k": k, "spec": spec, "error": r.stderr.strip().splitlines()[-1]}
    out = {"k": k, "spec": spec}
    for w in WEIGHTINGS:
        res = d / f"result_{w}.json"
        r = _cli("solve", str(d / "track.csv"), str(d / "session" / "robot.csv"), "--truth",
                 str(d / "session" / "truth.yaml"), "--weighting", w, "--out", str(res), cwd=d)
        if r.returncode:
            out[w] = {"error": r.stderr.strip().splitlines()[-1]}
            continue
        j = json.loads(res.read_text())
        out[w] = {"rot": j["error_vs_truth"]["rotation_deg"], "trans": j["error_vs_truth"]["translation_mm"],
                  "std_rot": j["fused"]["std_rotation_deg"], "std_trans": j["fused"]["std_translation_mm"],
                  "stations": j["fused"]["stations_used"]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=24)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", default=None, help="keep the sessions and results in DIR")
    args = ap.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    root = args.keep or tempfile.mkdtemp(prefix="bench_weighting_")
    results = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_session, k, root) for k in range(args.sessions)]
        for f in futures:
            res = f.result()
            results.append(res)
            if "error" in res:
                print(f"s{res['k']:02d} {' '.join(res['spec'])}: {res['error']}")
                continue
            cells = []
            for w in WEIGHTINGS:
                c = res[w]
                cells.append("failed" if "error" in c else
                             f"{c['rot']:.4f}/{c['trans']:.3f} (std {c['std_rot']:.4f}/{c['std_trans']:.3f})")
            print(f"s{res['k']:02d} {' '.join(res['spec'][:6])}: " + " | ".join(
                f"{w} {cell}" for w, cell in zip(WEIGHTINGS, cells)), flush=True)
    ok = [r for r in results if "error" not in r and all("error" not in r[w] for w in WEIGHTINGS)]
    print(f"\n{len(ok)} of {len(results)} sessions solved by every weighting (X error vs truth: deg / mm)")
    print(f"{'weighting':<11} {'RMS rot':>9} {'RMS trans':>10} {'honesty rot':>12} {'honesty trans':>14}")
    for w in WEIGHTINGS:
        e = np.array([[r[w]["rot"], r[w]["trans"], r[w]["std_rot"], r[w]["std_trans"]] for r in ok])
        rms = np.sqrt(np.mean(e[:, :2] ** 2, axis=0))
        hon = np.sqrt(np.mean((e[:, :2] / e[:, 2:]) ** 2, axis=0))
        print(f"{w:<11} {rms[0]:9.4f} {rms[1]:10.3f} {hon[0]:12.2f} {hon[1]:14.2f}")
    for w in ("camera", "covariance"):
        for i, name in ((0, "rotation"), (1, "translation")):
            key = ("rot", "trans")[i]
            ratio = np.array([r[w][key] / max(r["fitted"][key], 1e-12) for r in ok])
            print(f"{w} vs fitted, {name}: worse by > 1.1x on {int(np.sum(ratio > 1.1))}, better on "
                  f"{int(np.sum(ratio < 1.0))} of {len(ok)}; median ratio {np.median(ratio):.2f}, "
                  f"worst {ratio.max():.2f}")
    print(f"sessions in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
