"""Generalised least squares in the fused estimate: X's error with a 3x3 weight per station.

Synthetic sessions (``--sessions`` per station count, ``calib.synthetic.simulate_stream``, noise-free, then the ``stereo`` noise of
``bench_conventions.py``: camera poses perturbed in the camera frame by 0.3/0.3/3 mm and
0.2/0.2/0.03 deg per axis, robot poses by 0.1 mm and 0.01 deg). For each session, X's
error (rotation deg, translation mm) of :class:`FusedEstimator` with
``translation_weighting`` ``fitted`` (the default), ``camera`` (a camera-frame covariance
estimated from the residuals) and the batch optimum weighted by the true noise (nonlinear
least squares over all stations with each residual whitened by its true covariance), and
the reported std of ``camera`` against a station bootstrap (resample stations with
replacement, refit).

    python benchmarks/bench_gls.py [--sessions 24] [--stations 30 100] [--bootstrap 60] [--noise stereo|paper]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from irhandeye.calib.fused import FusedConfig, FusedEstimator  # noqa: E402
from irhandeye.calib.model import apply_step, station_residuals  # noqa: E402
from irhandeye.calib.synthetic import simulate_stream  # noqa: E402
from irhandeye.calib.transforms import rotation_error_deg, translation_error  # noqa: E402

CAM_ROT_DEG = np.array([0.2, 0.2, 0.03])
CAM_TRANS_M = np.array([0.3e-3, 0.3e-3, 3e-3])
ROBOT_ROT_DEG, ROBOT_TRANS_M = 0.01, 0.1e-3


def stereo_session(seed: int, n: int, motion: str, noise: str = "stereo"):
    """(cam2marker, gripper2base, true cam2gripper, true marker2base) with the ``stereo`` noise.

    ``noise="paper"``: the simulation's own (Sec. 4.1, 0.1 % rotations, 1 % translations).
    """
    rng = np.random.default_rng(seed)
    if noise == "paper":
        s = simulate_stream(rng, n, motion=motion)
        return s.cam2marker, s.gripper2base, s.cam2gripper, s.marker2base
    s = simulate_stream(rng, n, motion=motion, rot_noise=0.0, trans_noise=0.0)
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * CAM_ROT_DEG)).as_matrix()
    D[:, :3, 3] = rng.normal(size=(n, 3)) * CAM_TRANS_M
    E = np.tile(np.eye(4), (n, 1, 1))
    E[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * ROBOT_ROT_DEG)).as_matrix()
    E[:, :3, 3] = rng.normal(size=(n, 3)) * ROBOT_TRANS_M
    return s.cam2marker_true @ D, s.gripper2base_true @ E, s.cam2gripper, s.marker2base


def fused(P, Q, weighting: str):
    est = FusedEstimator(FusedConfig(translation_weighting=weighting))
    for p, q in zip(P, Q):
        est.add(p, q)
    return est.batch_estimate()


def true_noise_optimum(P, Q, X0, M0):
    """Nonlinear least squares over X, M with every residual whitened by its true covariance.

    Camera noise ``P D``: the translation residual moves by ``R_Q R_X d_t`` (camera frame d_t);
    the rotation residual by the camera rotation noise; the robot's by its own; to first order.
    """
    RQ, tQ, RP, tP = Q[:, :3, :3], Q[:, :3, 3], P[:, :3, :3], P[:, :3, 3]
    sr = np.radians(ROBOT_ROT_DEG)

    def unpack(p):
        return apply_step(X0, M0, p)

    X, M = X0, M0
    for _ in range(2):  # whitening at the current estimate
        RQX = RQ @ X[:3, :3]
        RPc = np.swapaxes(RQX, 1, 2) @ M[:3, :3] @ RP  # ~ I: camera-frame rotation noise maps to residual as is
        cov_r = RPc @ np.diag(np.radians(CAM_ROT_DEG) ** 2) @ np.swapaxes(RPc, 1, 2) + sr**2 * np.eye(3)
        lever = np.einsum("nij,j->ni", RQ, X[:3, 3])
        Kx = np.zeros((len(Q), 3, 3))  # robot rotation noise (gripper frame) through the lever R_Q [t_X]x
        Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -lever[:, 2], lever[:, 1], -lever[:, 0]
        Kx = Kx - np.swapaxes(Kx, 1, 2)
        cov_t = (RQX @ np.diag(CAM_TRANS_M**2) @ np.swapaxes(RQX, 1, 2) + ROBOT_TRANS_M**2 * np.eye(3)
                 + sr**2 * Kx @ np.swapaxes(Kx, 1, 2))
        Lr = np.linalg.inv(np.linalg.cholesky(cov_r))
        Lt = np.linalg.inv(np.linalg.cholesky(cov_t))
        X0, M0 = X, M

        def fun(p):
            Xp, Mp = unpack(p)
            er, rt = station_residuals(RQ, tQ, RP, tP, Xp[:3, :3], Xp[:3, 3], Mp[:3, :3], Mp[:3, 3])
            return np.concatenate([np.einsum("nij,nj->ni", Lr, er).ravel(), np.einsum("nij,nj->ni", Lt, rt).ravel()])

        sol = least_squares(fun, np.zeros(12), method="lm", xtol=1e-12, ftol=1e-12)
        X, M = unpack(sol.x)
    return X


def bootstrap_std(P, Q, weighting: str, reps: int, rng) -> tuple[float, float]:
    """RMS rotation (deg) and translation (mm) scatter of X over station bootstraps."""
    ref = fused(P, Q, weighting).cam2gripper
    dr, dt = [], []
    for _ in range(reps):
        k = rng.integers(0, len(P), len(P))
        e = fused(P[k], Q[k], weighting)
        if e is None:
            continue
        dr.append(rotation_error_deg(e.cam2gripper, ref))
        dt.append(translation_error(e.cam2gripper, ref) * 1e3)
    return float(np.sqrt(np.mean(np.square(dr)))), float(np.sqrt(np.mean(np.square(dt))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=24)
    ap.add_argument("--stations", type=int, nargs="+", default=[30, 100])
    ap.add_argument("--motions", nargs="+", default=["bench-sweep", "random-walk"])
    ap.add_argument("--bootstrap", type=int, default=60, help="station bootstraps per session (0: none)")
    ap.add_argument("--noise", choices=["stereo", "paper"], default="stereo",
                    help="stereo (default): the anisotropic camera noise; paper: the simulation's Sec. 4.1 noise "
                         "(the true-noise optimum is then left out)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"{'session':>22} | {'fitted deg':>10} {'mm':>6} | {'camera deg':>10} {'mm':>6} | {'true deg':>8} {'mm':>6}"
          f" | std/bootstrap fitted rot trans, camera rot trans")
    worse, better, total, ratios, errs, true_worse = 0, 0, 0, [], [], 0
    for n in args.stations:
        for motion in args.motions:
            for seed in range(args.sessions // len(args.motions)):
                P, Q, X, M = stereo_session(1000 * n + seed, n, motion, args.noise)
                ef, ec = fused(P, Q, "fitted"), fused(P, Q, "camera")
                if ef is None or ec is None:
                    continue
                xt = true_noise_optimum(P, Q, ec.cam2gripper, ec.marker2base) if args.noise == "stereo" else X
                err = [(rotation_error_deg(x, X), 1e3 * translation_error(x, X))
                       for x in (ef.cam2gripper, ec.cam2gripper, xt)]
                total += 1
                errs.append(err)
                true_worse += err[2][0] > 1.1 * err[0][0] or err[2][1] > 1.1 * err[0][1]
                worse += err[1][0] > 1.1 * err[0][0] or err[1][1] > 1.1 * err[0][1]
                better += err[1][0] < err[0][0] and err[1][1] < err[0][1]
                line = (f"{motion:>12} n={n:<4} #{seed:<2} | {err[0][0]:10.4f} {err[0][1]:6.3f} | "
                        f"{err[1][0]:10.4f} {err[1][1]:6.3f} | {err[2][0]:8.4f} {err[2][1]:6.3f}")
                if args.bootstrap:
                    fr, ft = bootstrap_std(P, Q, "fitted", args.bootstrap, rng)
                    br, bt = bootstrap_std(P, Q, "camera", args.bootstrap, rng)
                    ratios.append((ef.std_rotation_deg / fr, ef.std_translation_mm / ft,
                                   ec.std_rotation_deg / br, ec.std_translation_mm / bt))
                    line += " | " + " ".join(f"{r:4.2f}" for r in ratios[-1])
                print(line, flush=True)
    e = np.array(errs)  # (sessions, method, rot/trans)
    rms = np.sqrt(np.mean(e**2, axis=0))
    print(f"RMS over {total} sessions: fitted {rms[0, 0]:.4f} deg {rms[0, 1]:.3f} mm, camera {rms[1, 0]:.4f} deg "
          f"{rms[1, 1]:.3f} mm" + (f", true-noise optimum {rms[2, 0]:.4f} deg {rms[2, 1]:.3f} mm"
                                   if args.noise == "stereo" else ""))
    print(f"camera weighting: worse than fitted by > 1.1x (rotation or translation) on {worse} of {total} sessions, "
          f"better in both on {better}" + (f"; the true-noise optimum is worse than fitted by > 1.1x on {true_worse}"
                                           if args.noise == "stereo" else ""))
    if ratios:
        r = np.array(ratios)
        for k, what in enumerate(("fitted rotation", "fitted translation", "camera rotation", "camera translation")):
            print(f"reported std / bootstrap, {what}: {r[:, k].min():.2f}-{r[:, k].max():.2f} "
                  f"(median {np.median(r[:, k]):.2f}; outside 0.75-1.33 on {int(np.sum((r[:, k] < 0.75) | (r[:, k] > 1.33)))})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
