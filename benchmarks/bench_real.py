"""Our fused estimate against OpenCV's five hand-eye methods on real (recorded, not rendered) pose pairs.

Each dataset is a directory with a camera pose file and a robot pose file in a layout
``handeye solve`` reads (16 numbers a line, track CSV, quaternion CSV) and a ``dataset.yaml``
saying what they hold::

    name: franka_kvasios            # optional, default the directory's name
    camera: camera_marker2cam.txt   # paths relative to the directory
    robot: robot_gripper2base.txt
    camera_poses: marker2cam        # solve's --camera-poses (default cam2marker)
    robot_poses: gripper2base       # solve's --robot-poses (default gripper2base)
    units: m                        # solve's --units; camera_units / robot_units override it
    setup: eye-in-hand              # solve's --setup
    solve_args: []                  # any further options for handeye solve

Command-line options override the file's keys (for one directory, or a directory without a
``dataset.yaml``). The data stay outside the repository: the script takes their paths.

For each dataset the script

1. runs ``handeye solve`` (the product's own code path, as a subprocess of this
   interpreter's ``-m irhandeye``), keeps its exit code and stderr, and reads the result
   JSON's X (``cam2gripper``; eye-to-hand ``marker2gripper``) and its reported std
   (``fused.std_rotation_deg``, ``fused.std_translation_mm``);
2. runs ``cv2.calibrateHandEye`` with TSAI, PARK, HORAUD, ANDREFF and DANIILIDIS on the same
   stations as the estimator takes them (``calib.conventions.estimator_inputs``: Q_i X = M P_i,
   so gripper2base = Q_i and target2cam = inv(P_i); eye-to-hand this is OpenCV's usual trick
   of passing base2gripper, and X is marker2gripper);
3. bootstraps our estimator: ``--draws`` resamples of the stations with replacement (seeded),
   each refitted with ``calib.fused.FusedEstimator(FusedConfig(translation_weighting=...))``
   and ``batch_estimate()`` as ``solve`` ends. The pool is the stations ``solve`` passed to
   the fused estimator (the online calibrator's station check, which depends on the row
   order, drops some before it; ``--pool all`` resamples every station instead). The
   bootstrap std uses the reported std's definition: sqrt of the trace of the covariance of
   the draws' rotation (log of R_ref^T R_b, degrees) and translation (mm).

and prints: ours vs each OpenCV method (rotation deg, translation mm), on every station and
again on the stations our estimate kept when it dropped some (OpenCV rejects no outliers); the
OpenCV methods' spread (largest pairwise difference); whether ours lies within it (no farther
from any OpenCV method than that spread) and within 3 reported std of each method; the reported
and bootstrap std and their ratio (reported / bootstrap; 0.75-1.33 is the target).

    python benchmarks/bench_real.py DIR [DIR ...] [--draws 100] [--seed 0] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from irhandeye.calib.conventions import Reading, estimator_inputs  # noqa: E402
from irhandeye.calib.fused import FusedConfig, FusedEstimator  # noqa: E402
from irhandeye.calib.transforms import invert  # noqa: E402
from irhandeye.formats.pose_file import read_pose_file  # noqa: E402

METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
KEYS = ("name", "camera", "robot", "camera_poses", "robot_poses", "units", "camera_units", "robot_units",
        "setup", "weighting", "solve_args")


# --------------------------------------------------------------------------- geometry

def rot_deg(A, B) -> float:
    """Angle of R_A^T R_B, degrees."""
    R = np.asarray(A)[:3, :3].T @ np.asarray(B)[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def trans_mm(A, B) -> float:
    return float(1e3 * np.linalg.norm(np.asarray(A)[:3, 3] - np.asarray(B)[:3, 3]))


def log_so3(R) -> np.ndarray:
    """Rotation vector of R (radians)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def spread_std(Xs, ref) -> tuple[float, float]:
    """sqrt(trace cov) of the rotations (deg, as log(R_ref^T R) vectors) and translations (mm) of Xs."""
    w = np.array([np.degrees(log_so3(ref[:3, :3].T @ X[:3, :3])) for X in Xs])
    t = np.array([1e3 * X[:3, 3] for X in Xs])
    return (float(np.sqrt(np.trace(np.cov(w, rowvar=False)))),
            float(np.sqrt(np.trace(np.cov(t, rowvar=False)))))


# --------------------------------------------------------------------------- dataset

def load_spec(directory: str, overrides: dict) -> dict:
    spec = {"name": os.path.basename(os.path.normpath(directory)), "camera_poses": "cam2marker",
            "robot_poses": "gripper2base", "units": "m", "setup": "eye-in-hand", "weighting": "fitted",
            "solve_args": []}
    path = os.path.join(directory, "dataset.yaml")
    if os.path.exists(path):
        with open(path) as f:
            data = yaml.safe_load(f) or {}
        unknown = sorted(set(data) - set(KEYS))
        if unknown:
            raise SystemExit(f"{path}: unknown keys {unknown} (known: {', '.join(KEYS)})")
        spec.update(data)
    spec.update({k: v for k, v in overrides.items() if v is not None})
    for k in ("camera", "robot"):
        if not spec.get(k):
            raise SystemExit(f"{directory}: no {k} file (dataset.yaml '{k}:' or --{k})")
        spec[k] = os.path.join(directory, spec[k])
    spec.setdefault("camera_units", None)
    spec.setdefault("robot_units", None)
    spec["camera_units"] = spec["camera_units"] or spec["units"]
    spec["robot_units"] = spec["robot_units"] or spec["units"]
    return spec


def read_stations(spec: dict):
    """(t, camera poses, robot poses) as the files hold them, paired row by row on equal t."""
    warn = lambda line: print(f"  reader: {line}", file=sys.stderr)  # noqa: E731
    cam = read_pose_file(spec["camera"], what="pose", warn=warn)
    rob = read_pose_file(spec["robot"], what="robot", warn=warn)
    if len(cam.t) != len(rob.t) or not np.allclose(cam.t, rob.t):
        raise SystemExit(f"{spec['name']}: the two files' stations do not pair row by row "
                         f"({len(cam.t)} and {len(rob.t)} rows); this benchmark takes station files only")
    return np.asarray(cam.t, float), np.asarray(cam.poses, float), np.asarray(rob.poses, float)


# --------------------------------------------------------------------------- the three estimates

def run_solve(spec: dict, out_json: str):
    cmd = [sys.executable, "-m", "irhandeye", "solve", spec["camera"], spec["robot"], "--out", out_json,
           "--camera-poses", spec["camera_poses"], "--robot-poses", spec["robot_poses"],
           "--camera-units", spec["camera_units"], "--robot-units", spec["robot_units"],
           "--setup", spec["setup"], "--weighting", spec["weighting"], *map(str, spec["solve_args"])]
    p = subprocess.run(cmd, capture_output=True, text=True)
    res = None
    if p.returncode == 0 and os.path.exists(out_json):
        with open(out_json) as f:
            res = json.load(f)
    return cmd, p.returncode, p.stdout, p.stderr, res


def opencv_all(P: np.ndarray, Q: np.ndarray) -> dict:
    import cv2

    T2C = invert(P)  # target2cam
    out = {}
    for m in METHODS:
        R, t = cv2.calibrateHandEye([q[:3, :3] for q in Q], [q[:3, 3].reshape(3, 1) for q in Q],
                                    [a[:3, :3] for a in T2C], [a[:3, 3].reshape(3, 1) for a in T2C],
                                    method=getattr(cv2, f"CALIB_HAND_EYE_{m}"))
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = np.asarray(t).ravel()
        out[m] = X
    return out


def fused_fit(P, Q, config: FusedConfig):
    est = FusedEstimator(config)
    for p, q in zip(P, Q):
        est.add(p, q)
    return est.batch_estimate(), est


def bootstrap(P, Q, config: FusedConfig, draws: int, seed: int):
    rng = np.random.default_rng(seed)
    n = len(P)
    Xs, failed, why = [], 0, {}
    for _ in range(draws):
        idx = rng.integers(0, n, size=n)
        try:
            e, est = fused_fit(P[idx], Q[idx], config)
        except Exception as exc:  # a draw the estimator refuses outright
            e, reason = None, f"{type(exc).__name__}: {exc}"
        else:
            reason = est.why_not() if e is None else ""
        if e is None:
            failed += 1
            why[reason[:80]] = why.get(reason[:80], 0) + 1
        else:
            Xs.append(np.asarray(e.cam2gripper, float))
    return Xs, failed, why


# --------------------------------------------------------------------------- one dataset

def bench(spec: dict, draws: int, seed: int, pool: str) -> dict:
    row = {"name": spec["name"], "spec": {k: spec[k] for k in spec if k != "name"}}
    t, cam, rob = read_stations(spec)
    row["stations"] = len(t)
    reading = Reading(camera_poses=spec["camera_poses"], robot_poses=spec["robot_poses"],
                      camera_units=spec["camera_units"], robot_units=spec["robot_units"], setup=spec["setup"])
    P, Q = estimator_inputs(cam, rob, reading)
    config = FusedConfig(translation_weighting=spec["weighting"])

    with tempfile.TemporaryDirectory() as tmp:
        cmd, rc, out, err, res = run_solve(spec, os.path.join(tmp, "result.json"))
    row.update(cmd=" ".join(cmd), exit_code=rc, stderr=err.strip(), stdout=out.strip())
    xkey = "cam2gripper" if spec["setup"] == "eye-in-hand" else "marker2gripper"
    row["x_name"] = xkey
    ours = None
    keep = np.ones(len(t), bool)
    if res is not None and res.get(xkey) is not None:
        ours = np.asarray(res[xkey], float)
        fused = res.get("fused") or {}
        row["ours"] = ours.tolist()
        row["ours_source"] = res.get(f"{xkey}_source")
        row["std_rot_deg"] = fused.get("std_rotation_deg")
        row["std_t_mm"] = fused.get("std_translation_mm")
        row["stations_used"] = fused.get("stations_used")
        row["converged"] = fused.get("converged")
        dropped_check = {float(d["t"]) for d in res.get("stations_dropped", [])
                         if str(d.get("reason", "")).startswith("station check")}
        if pool == "checked":
            keep = np.array([float(x) not in dropped_check for x in t])
        row["station_check_dropped"] = int(len(dropped_check))

    cv = opencv_all(P, Q)
    row["opencv"] = {m: X.tolist() for m, X in cv.items()}
    pair = [(a, b) for i, a in enumerate(METHODS) for b in METHODS[i + 1:]]
    row["cv_spread_rot_deg"] = max(rot_deg(cv[a], cv[b]) for a, b in pair)
    row["cv_spread_t_mm"] = max(trans_mm(cv[a], cv[b]) for a, b in pair)

    if ours is None:
        return row
    row["vs"] = {m: (rot_deg(ours, cv[m]), trans_mm(ours, cv[m])) for m in METHODS}
    max_r = max(v[0] for v in row["vs"].values())
    max_t = max(v[1] for v in row["vs"].values())
    row["within_spread"] = bool(max_r <= row["cv_spread_rot_deg"] and max_t <= row["cv_spread_t_mm"])
    sr, st = row["std_rot_deg"], row["std_t_mm"]
    row["within_3std"] = {m: bool(v[0] <= 3 * sr and v[1] <= 3 * st) for m, v in row["vs"].items()}

    Pp, Qp = P[keep], Q[keep]
    row["pool"] = int(keep.sum())
    e_full, est_full = fused_fit(Pp, Qp, config)
    if e_full is not None:  # the direct refit of the pool against the CLI's X (same code, same stations)
        row["refit_vs_cli"] = (rot_deg(e_full.cam2gripper, ours), trans_mm(e_full.cam2gripper, ours))
        inl = est_full.inlier_indices()
        if len(inl) < len(P):  # OpenCV again on the stations our refit kept (no outliers for it either)
            cvi = opencv_all(Pp[inl], Qp[inl])
            row["inliers"] = int(len(inl))
            row["opencv_inliers"] = {m: X.tolist() for m, X in cvi.items()}
            row["vs_inliers"] = {m: (rot_deg(ours, cvi[m]), trans_mm(ours, cvi[m])) for m in METHODS}
            row["cv_spread_inliers"] = (max(rot_deg(cvi[a], cvi[b]) for a, b in pair),
                                        max(trans_mm(cvi[a], cvi[b]) for a, b in pair))
            row["within_spread_inliers"] = bool(
                max(v[0] for v in row["vs_inliers"].values()) <= row["cv_spread_inliers"][0]
                and max(v[1] for v in row["vs_inliers"].values()) <= row["cv_spread_inliers"][1])
            row["within_3std_inliers"] = {m: bool(v[0] <= 3 * sr and v[1] <= 3 * st)
                                          for m, v in row["vs_inliers"].items()}
    Xs, failed, why = bootstrap(Pp, Qp, config, draws, seed)
    row["boot_ok"], row["boot_failed"], row["boot_why"] = len(Xs), failed, why
    if len(Xs) >= 3:
        br, bt = spread_std(Xs, ours)
        row["boot_std_rot_deg"], row["boot_std_t_mm"] = br, bt
        row["ratio_rot"] = sr / br if br > 0 else math.inf
        row["ratio_t"] = st / bt if bt > 0 else math.inf
    return row


# --------------------------------------------------------------------------- output

def fmt(row: dict) -> str:
    L = [f"== {row['name']}: {row['stations']} stations, {row['spec']['setup']}, X = {row['x_name']}",
         f"   solve exit {row['exit_code']}" + (f"; stderr: {row['stderr']}" if row["stderr"] else "")]
    if "ours" not in row:
        L.append(f"   OpenCV spread (max pairwise): {row['cv_spread_rot_deg']:.3f} deg, {row['cv_spread_t_mm']:.2f} mm")
        for m in METHODS:
            X = np.asarray(row["opencv"][m])
            L.append(f"   {m:<10} t = [{', '.join(f'{1e3 * v:.1f}' for v in X[:3, 3])}] mm")
        return "\n".join(L)
    o = np.asarray(row["ours"])
    L.append(f"   ours ({row['ours_source']}, {row['stations_used']} stations): t = "
             f"[{', '.join(f'{1e3 * v:.2f}' for v in o[:3, 3])}] mm, converged {row['converged']}")
    L.append(f"   {'vs OpenCV':<12}{'rot deg':>9}{'trans mm':>10}   within 3 std")
    for m in METHODS:
        r, t = row["vs"][m]
        L.append(f"   {m:<12}{r:9.3f}{t:10.2f}   {'yes' if row['within_3std'][m] else 'no'}")
    L.append(f"   {'OpenCV spread':<12}{row['cv_spread_rot_deg']:9.3f}{row['cv_spread_t_mm']:10.2f}   "
             f"ours within it: {'yes' if row['within_spread'] else 'no'}")
    if "vs_inliers" in row:
        L.append(f"   OpenCV on the {row['inliers']} stations our refit of the pool kept (of {row['stations']}):")
        for m in METHODS:
            r, t = row["vs_inliers"][m]
            L.append(f"   {m:<12}{r:9.3f}{t:10.2f}   {'yes' if row['within_3std_inliers'][m] else 'no'}")
        sp = row["cv_spread_inliers"]
        L.append(f"   {'OpenCV spread':<12}{sp[0]:9.3f}{sp[1]:10.2f}   "
                 f"ours within it: {'yes' if row['within_spread_inliers'] else 'no'}")
    L.append(f"   {'reported std':<12}{row['std_rot_deg']:9.4f}{row['std_t_mm']:10.3f}")
    if "boot_std_rot_deg" in row:
        L.append(f"   {'bootstrap std':<12}{row['boot_std_rot_deg']:9.4f}{row['boot_std_t_mm']:10.3f}   "
                 f"({row['boot_ok']} draws of {row['pool']} stations"
                 + (f", {row['boot_failed']} without an estimate" if row["boot_failed"] else "") + ")")
        ok = lambda r: "ok" if 0.75 <= r <= 1.33 else "OUT"  # noqa: E731
        L.append(f"   {'ratio rep/boot':<12}{row['ratio_rot']:9.2f}{row['ratio_t']:10.2f}   "
                 f"rotation {ok(row['ratio_rot'])}, translation {ok(row['ratio_t'])} (target 0.75-1.33)")
    else:
        L.append(f"   bootstrap: {row.get('boot_ok', 0)} usable draws; {row.get('boot_why')}")
    if "refit_vs_cli" in row:
        L.append(f"   refit of the pool vs the CLI's X: {row['refit_vs_cli'][0]:.2e} deg, {row['refit_vs_cli'][1]:.2e} mm")
    return "\n".join(L)


def summary(rows) -> str:
    head = (f"{'dataset':<16}{'n':>4}{'rc':>3}{'max vs CV':>17}{'CV spread':>17}{'in spr':>7}{'in 3sd':>7}"
            f"{'reported std':>17}{'bootstrap std':>17}{'ratio':>12}")
    L = [head, f"{'':<24}{'deg':>8}{'mm':>9}{'deg':>8}{'mm':>9}{'':>14}{'deg':>8}{'mm':>9}{'deg':>8}{'mm':>9}"
         f"{'rot':>6}{'t':>6}"]
    for r in rows:
        if "ours" not in r:
            L.append(f"{r['name']:<16}{r['stations']:>4}{r['exit_code']:>3}{'-':>8}{'-':>9}"
                     f"{r['cv_spread_rot_deg']:8.3f}{r['cv_spread_t_mm']:9.2f}   (solve gave no X)")
            continue
        mr = max(v[0] for v in r["vs"].values())
        mt = max(v[1] for v in r["vs"].values())
        n3 = sum(r["within_3std"].values())
        b = (f"{r['boot_std_rot_deg']:8.4f}{r['boot_std_t_mm']:9.3f}{r['ratio_rot']:6.2f}{r['ratio_t']:6.2f}"
             if "boot_std_rot_deg" in r else f"{'-':>8}{'-':>9}{'-':>6}{'-':>6}")
        L.append(f"{r['name']:<16}{r['stations']:>4}{r['exit_code']:>3}{mr:8.3f}{mt:9.2f}"
                 f"{r['cv_spread_rot_deg']:8.3f}{r['cv_spread_t_mm']:9.2f}{'yes' if r['within_spread'] else 'no':>7}"
                 f"{f'{n3}/5':>7}{r['std_rot_deg']:8.4f}{r['std_t_mm']:9.3f}{b}")
        if "vs_inliers" in r:
            mr = max(v[0] for v in r["vs_inliers"].values())
            mt = max(v[1] for v in r["vs_inliers"].values())
            n3 = sum(r["within_3std_inliers"].values())
            sp = r["cv_spread_inliers"]
            L.append(f"{'  CV on ours':<16}{r['inliers']:>4}{'':>3}{mr:8.3f}{mt:9.2f}{sp[0]:8.3f}{sp[1]:9.2f}"
                     f"{'yes' if r['within_spread_inliers'] else 'no':>7}{f'{n3}/5':>7}")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", nargs="+", metavar="DIR", help="dataset directories")
    ap.add_argument("--draws", type=int, default=100, help="bootstrap draws (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    ap.add_argument("--pool", choices=("checked", "all"), default="checked",
                    help="stations the bootstrap resamples: those solve's fused estimator was given "
                         "(default) or every station")
    ap.add_argument("--json", metavar="OUT.json", help="also write every figure to this file")
    for k in ("camera", "robot", "camera_poses", "robot_poses", "units", "camera_units", "robot_units", "setup",
              "weighting"):
        ap.add_argument("--" + k.replace("_", "-"), dest=k, default=None, help=f"overrides dataset.yaml's {k}")
    args = ap.parse_args(argv)
    overrides = {k: getattr(args, k) for k in ("camera", "robot", "camera_poses", "robot_poses", "units",
                                               "camera_units", "robot_units", "setup", "weighting")}
    rows = []
    for d in args.dirs:
        row = bench(load_spec(d, overrides), args.draws, args.seed, args.pool)
        rows.append(row)
        print(fmt(row), flush=True)
        print()
    print(summary(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
