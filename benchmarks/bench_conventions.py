"""How often ``calib.conventions.check_reading`` diagnoses a wrong reading of the pose files right.

Synthetic station sets (``calib.synthetic.simulate_stream``, known X) are written as a user
would have them under each wrong reading (camera direction, robot direction, mm in both files,
mm in one, and quaternions written scalar-first in a header-less file that is read
scalar-last), and checked under the default reading (the quaternion order first,
``check_quaternion_order``, as ``handeye solve`` does for such files; a false alarm of it
on any other case counts as wrong). A diagnosis is right when the check refuses
and its proposed reading is the true one (its message then names the option that fixes it);
on the true reading, right means not refused. With the proposed reading, the fused estimate
(``calib.fused.FusedEstimator``) must come back to the true X.

    python benchmarks/bench_conventions.py [--seeds 10] [--stations 8 30 88] [--cases right ...]

Noise models: ``paper`` (Sec. 4.1: 0.1 % on rotations, 1 % on translations), ``1mm-0.1deg``
(Gaussian, per axis, on every pose) and ``stereo`` (anisotropic camera noise in the camera
frame: 0.3/0.3/3 mm and 0.2/0.2/0.03 deg; robot 0.1 mm, 0.01 deg).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from irhandeye.calib.conventions import Reading, check_quaternion_order, check_reading, estimator_inputs  # noqa: E402
from irhandeye.options import check_message, check_notes, quaternion_order_words, reading_options  # noqa: E402
from irhandeye.calib.fused import FusedEstimator  # noqa: E402
from irhandeye.calib.synthetic import simulate_stream  # noqa: E402
from irhandeye.calib.transforms import invert, rotation_error_deg, translation_error  # noqa: E402
from tests.convention_oracle import as_files, noisy  # noqa: E402

#: True content of the files -> (what the user states, the reading that fixes it).
CASES = {
    "right": {},
    "camera direction": {"camera_poses": "marker2cam"},
    "robot direction": {"robot_poses": "base2gripper"},
    "mm in both": {"camera_units": "mm", "robot_units": "mm"},
    "robot in mm": {"robot_units": "mm"},
    "camera in mm": {"camera_units": "mm"},
    # header-less t x y z + 4 files (the TUM layout) written scalar-first, read scalar-last
    "robot quaternions wxyz": {"robot_quaternions": "wxyz"},
    "camera quaternions wxyz": {"camera_quaternions": "wxyz"},
}
#: The keys of CASES that are not Reading fields: the quaternion order, judged by check_quaternion_order.
ORDER_KEYS = {"camera_quaternions": "--camera-quaternion-order wxyz", "robot_quaternions": "--robot-quaternion-order wxyz"}

CAM2BASE_EYE_TO_HAND = np.eye(4)
CAM2BASE_EYE_TO_HAND[:3, :3] = Rotation.from_rotvec([2.2, 0.3, -0.4]).as_matrix()
CAM2BASE_EYE_TO_HAND[:3, 3] = [1.8, 0.4, 1.2]


def make_stations(seed: int, n: int, motion: str, noise: str, setup: str):
    """(camera poses, robot poses, true X as the estimator names it) of one synthetic set, as the files hold them by default."""
    rng = np.random.default_rng(seed)
    M = CAM2BASE_EYE_TO_HAND if setup == "eye-to-hand" else None
    if noise == "paper":
        s = simulate_stream(rng, n, motion=motion, marker2base=M)
        P, Q = s.cam2marker, s.gripper2base
    else:
        s = simulate_stream(rng, n, motion=motion, rot_noise=0.0, trans_noise=0.0, marker2base=M)
        if noise == "1mm-0.1deg":
            P = noisy(rng, s.cam2marker_true, 0.1, 1e-3)
            Q = noisy(rng, s.gripper2base_true, 0.1, 1e-3)
        else:  # stereo
            n_ = len(s.t)
            D = np.tile(np.eye(4), (n_, 1, 1))
            D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n_, 3)) * [0.2, 0.2, 0.03])).as_matrix()
            D[:, :3, 3] = rng.normal(size=(n_, 3)) * [0.3e-3, 0.3e-3, 3e-3]
            P = s.cam2marker_true @ D
            Q = noisy(rng, s.gripper2base_true, 0.01, 0.1e-3)
    if setup == "eye-to-hand":
        P = invert(P)  # the static camera's cam2marker: Q Z = Y inv(P) with Z = X, Y = M of the stream
    return P, Q, s.cam2gripper


def fused_error(P, Q, reading, X_true):
    Pe, Qe = estimator_inputs(P, Q, reading)
    est = FusedEstimator()
    for p, q in zip(Pe, Qe):
        est.add(p, q)
    e = est.estimate()
    if e is None:
        return np.nan, np.nan, np.nan
    err_r, err_t = rotation_error_deg(e.cam2gripper, X_true), 1e3 * translation_error(e.cam2gripper, X_true)
    sig = max(err_r / max(e.std_rotation_deg, 1e-12), err_t / max(e.std_translation_mm, 1e-12))
    return err_r, err_t, sig


def run_one(seed, n, motion, noise, setup, case):
    """Outcome of one set: "right", "safe" (not refused, and the fused estimator gives no X from such
    data either) or "wrong"; whether X comes back with the proposed reading; the message."""
    P0, Q0, X = make_stations(seed, n, motion, noise, setup)
    truth = CASES[case]
    P, Q = as_files(P0, Q0, truth)
    stated = Reading(setup=setup)
    # the files as TUM-layout files read scalar-last: the quaternion order is judged first (as solve does)
    q_msg, _ = quaternion_order_words(check_quaternion_order(P, Q, stated, camera="xyzw", robot="xyzw"))
    order = [ORDER_KEYS[k] for k in truth if k in ORDER_KEYS]
    if order:
        ok = bool(q_msg) and q_msg.endswith("add " + " ".join(order))
        err_r, err_t, sig = fused_error(P0, Q0, stated, X) if ok else (np.nan, np.nan, np.nan)
        x_ok = bool(ok and np.isfinite(err_r) and (sig <= 5.0 or (err_r < 0.1 and err_t < 1.0)))
        return ("right" if ok else "wrong"), q_msg, x_ok, (err_r, err_t, sig)
    if q_msg:
        return "wrong", q_msg, False, (np.nan, np.nan, np.nan)
    right = Reading(setup=setup, **truth)
    c = check_reading(P, Q, stated)
    if case == "right":
        ok = not c.refused
        use = stated
    else:
        ok = (c.refused and c.best.reading == right
              and f"add {' '.join(reading_options(right, stated))}" in check_message(c))
        use = c.best.reading if c.refused else stated
    err_r, err_t, sig = fused_error(P, Q, use, X)
    if ok:
        outcome = "right"
    elif not c.refused and case != "right" and not np.isfinite(err_r):
        outcome = "safe"
    else:
        outcome = "wrong"
    again = check_reading(P, Q, use)
    # X back: within 5 reported std of the truth (or 0.1 deg and 1 mm)
    x_ok = bool(not again.refused and np.isfinite(err_r) and (sig <= 5.0 or (err_r < 0.1 and err_t < 1.0)))
    return outcome, check_message(c) or "; ".join(check_notes(c)), x_ok, (err_r, err_t, sig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--stations", type=int, nargs="+", default=[8, 30, 88])
    ap.add_argument("--motions", nargs="+", default=["bench-sweep", "jumpy", "random-walk"])
    ap.add_argument("--noises", nargs="+", default=["paper", "1mm-0.1deg", "stereo"])
    ap.add_argument("--setups", nargs="+", default=["eye-in-hand", "eye-to-hand"])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES), metavar="CASE",
                    help=f"what the files hold (default all): {', '.join(repr(c) for c in CASES)}")
    ap.add_argument("--verbose", action="store_true", help="print every wrong diagnosis")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    table = defaultdict(lambda: defaultdict(int))  # key -> counts of outcomes, "x", "total"
    for setup in args.setups:
        for noise in args.noises:
            for motion in args.motions:
                for n in args.stations:
                    for case in args.cases:
                        for seed in range(args.seeds):
                            outcome, msg, x_ok, err = run_one(1000 * n + seed, n, motion, noise, setup, case)
                            row = "continuous" if motion == "random-walk" else "stop-and-go"
                            for key in ((row, n, case), (setup, noise, motion, n, case)):
                                table[key][outcome] += 1
                                table[key]["x"] += x_ok
                                table[key]["total"] += 1
                            if args.verbose and not (outcome == "right" and x_ok):
                                print(f"  {setup} {noise} {motion} n={n} {case} seed={1000 * n + seed}: {outcome}, "
                                      f"X {'back' if x_ok else 'NOT back'} {err[0]:.3g} deg {err[1]:.3g} mm "
                                      f"({err[2]:.3g} std): {msg or '(accepted)'}")
    cases = list(args.cases)
    print(f"diagnosis right % [wrong %] (X back with the proposed reading %), {args.seeds} seeds x "
          f"{len(args.setups)} setups x {len(args.noises)} noise models per cell; stop-and-go = "
          f"bench-sweep and jumpy motions, continuous = random-walk")
    print(f"{'motion':>12} {'stations':>8}  " + "  ".join(f"{c:>22}" for c in cases))
    for row in ("stop-and-go", "continuous"):
        for n in args.stations:
            cells = []
            for c in cases:
                v = table[(row, n, c)]
                if not v["total"]:
                    continue
                tot = v["total"]
                cells.append(f"{100.0 * v['right'] / tot:5.1f} [{100.0 * v['wrong'] / tot:4.1f}] ({100.0 * v['x'] / tot:5.1f})")
            if cells:
                print(f"{row:>12} {n:>8}  " + "  ".join(f"{s:>22}" for s in cells))
    worst = sorted(((v["right"] / v["total"], k) for k, v in table.items() if len(k) == 5 and v["total"]))[:8]
    print("worst cells (setup, noise, motion, stations, case):")
    for frac, k in worst:
        print(f"  {100 * frac:6.1f}%  {k}")
    print(f"time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
