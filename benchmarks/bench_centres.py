"""Blob centre estimators on every spot model of the renderer: centre error, pose p95 and X error.

Renders stop-and-go sessions (752x582, raw views with lens distortion, toe-in 6
degrees, the 5-LED marker, 2 strays, hidden LEDs; every other session with a
noisy sensor, ``--read-noise 1.5``) with every spot model of
``handeye render --spot`` (``vision.render.SPOT_MODELS``) and several seeds,
then runs on the same frames:

* the pipeline (``vision.pipeline.MarkerTracker``) with each candidate centre
  rule of ``vision.blobs.BlobConfig`` (``centre_background``, ``centre_fraction``,
  ``centre_weights``): ``noise floor``, weights above ``T_c``, ``k_centroid``
  noise sigmas over the frame's background; ``local floor``, the same contrast
  over each blob's local background; ``level F``, the part above F of the blob's
  height over its local background, weights above that level (``bg F``: above the
  background); ``before``, the noise floor with the deblender as it was (any better
  fit of two Gaussians splits a blob);
* the plain reference: threshold, connected components, the intensity centroid
  (weights ``I - b``) of each blob's part above a quarter of its height over
  the local background ``b``, correspondences from ``truth_blobs.csv``, the pose
  fitted through the lens model in both images (``bench_vision.plain_centroids``
  and ``fit_pose``);

and prints per estimator and session: the median and p95 centre error (px,
against ``truth_blobs.csv``), the cam2marker p95 (deg, mm; over the frames
where every estimator and the reference give a pose), its ratios to the
reference's with their 90 % interval (a paired bootstrap over the frames: the
p95 of a few dozen frames moves by 10 % or more between draws, so a ratio near
1 says little without it), and the error of X (``calib.fused.FusedEstimator``
over the frames' poses and the true robot poses).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_centres.py [--frames 30] [--seeds 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_vision import _errors, _truth_blob_table, fit_pose, label, plain_centroids, render  # noqa: E402

from irhandeye.calib.fused import FusedEstimator  # noqa: E402
from irhandeye.calib.transforms import invert, pose_vector_to_matrix, rotation_error_deg  # noqa: E402
from irhandeye.vision.blobs import BlobConfig, detect_blobs  # noqa: E402
from irhandeye.vision.pipeline import MarkerTracker, PipelineConfig  # noqa: E402
from irhandeye.vision.render import SPOT_MODELS  # noqa: E402
from irhandeye.vision.session import load_session  # noqa: E402
from irhandeye.vision.track import read_frame_image  # noqa: E402

#: Candidate centre rules: name -> BlobConfig fields.
CANDIDATES = {
    "before": {"centre_background": "frame"},  # and without the deblender's two-peak check
    "noise floor": {"centre_background": "frame"},
    "local floor": {"centre_background": "local"},
    "level 10 %": {"centre_fraction": 0.10},
    "level 25 %": {"centre_fraction": 0.25},
    "bg 10 %": {"centre_fraction": 0.10, "centre_weights": "background"},
    "bg 25 %": {"centre_fraction": 0.25, "centre_weights": "background"},
}


def x_error(poses, gripper2base, X_true):
    """(rotation deg, translation mm) of the fused X from the stations with a pose."""
    est = FusedEstimator()
    for P, Q in zip(poses, gripper2base):
        if P is not None:
            est.add(P, Q)
    fe = est.estimate()
    if fe is None:
        return np.nan, np.nan
    X = fe.cam2gripper
    return rotation_error_deg(X, X_true), 1e3 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])


def run_session(path: Path, candidates):
    import yaml

    s = load_session(path)
    truth = yaml.safe_load(open(path / "truth.yaml"))
    X_true, M_true = np.array(truth["cam2gripper"], float), np.array(truth["marker2base"], float)
    data = np.loadtxt(path / "truth_frames.csv", delimiter=",", skiprows=1, ndmin=2)
    P_true = pose_vector_to_matrix(data[:, 1:7])
    Q = M_true @ P_true @ invert(X_true)  # gripper2base of each frame (eye-in-hand, exact)
    tb = _truth_blob_table(s)
    from irhandeye.vision import blobs

    trackers = {k: MarkerTracker(s.rig, s.marker, PipelineConfig(blobs=BlobConfig(**v))) for k, v in candidates.items()}
    names = [*candidates, "reference"]
    poses = {k: [] for k in names}
    cerr = {k: [] for k in names}
    for f, T in zip(s.frames, P_true):
        left, right = read_frame_image(f.left), read_frame_image(f.right)
        tl, tr = tb.get((f.t, "left"), {}), tb.get((f.t, "right"), {})
        for k, tracker in trackers.items():
            two_peaks = blobs._two_peaks
            if k == "before":  # the detector as it was: any better two-spot fit splits a blob
                blobs._two_peaks = lambda p: True
            try:
                r = tracker.process(left, right)
                found = detect_blobs(left, tracker.config.blobs).centers, detect_blobs(right, tracker.config.blobs).centers
            finally:
                blobs._two_peaks = two_peaks
            poses[k].append(r.cam2marker if r.ok else None)
            for c, tt in zip(found, (tl, tr)):
                cerr[k] += [float(np.hypot(*(np.asarray(uv) - tt[i]))) for i, uv in label(c, tt).items()]
        pl, pr = label(plain_centroids(left), tl), label(plain_centroids(right), tr)
        cerr["reference"] += [float(np.hypot(*(np.asarray(uv) - tl[i]))) for i, uv in pl.items()]
        cerr["reference"] += [float(np.hypot(*(np.asarray(uv) - tr[i]))) for i, uv in pr.items()]
        poses["reference"].append(fit_pose(s, pl, pr, T) if len(set(pl) & set(pr)) >= 4 else None)
    common = [i for i in range(len(P_true)) if all(poses[k][i] is not None for k in names)]
    out = {}
    for k in names:
        e = np.array([_errors(poses[k][i], P_true[i]) for i in common]).reshape(-1, 2)
        p95 = np.percentile(e, 95, axis=0) if len(e) else (np.nan, np.nan)
        c = np.array(cerr[k])
        out[k] = {"centre_p50": np.median(c), "centre_p95": np.percentile(c, 95), "rot_p95": p95[0],
                  "pos_p95": p95[1], "x": x_error(poses[k], Q, X_true), "frames": len(common), "errors": e}
    for k in names:
        out[k]["ratio_ci"] = ratio_interval(out[k]["errors"], out["reference"]["errors"])
    return out


def ratio_interval(e, ref, draws=2000, seed=0):
    """90 % interval of the ratio of p95s (rotation, position) to the reference's, by a paired
    bootstrap over the frames (both estimators see the same images: the frames are resampled
    together). Returns ((lo, hi) rotation, (lo, hi) position)."""
    if len(e) < 10:
        return (np.nan, np.nan), (np.nan, np.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(e), (draws, len(e)))
    r = np.percentile(e[idx], 95, axis=1) / np.percentile(ref[idx], 95, axis=1)  # (draws, 2)
    lo, hi = np.percentile(r, [5, 95], axis=0)
    return (lo[0], hi[0]), (lo[1], hi[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seeds", type=int, default=2, help="sessions per spot model")
    ap.add_argument("--spots", default=",".join(SPOT_MODELS), help="comma-separated spot models")
    ap.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated candidate names")
    ap.add_argument("--keep", metavar="DIR", help="render into DIR (kept) instead of a temporary directory")
    args = ap.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    cands = {k: CANDIDATES[k] for k in args.candidates.split(",")}
    tmp = tempfile.TemporaryDirectory() if not args.keep else None
    root = Path(args.keep or tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    for spot in args.spots.split(","):
        for j in range(args.seeds):
            seed = 9300 + 10 * list(SPOT_MODELS).index(spot) + j
            path = root / f"{spot}-{seed}"
            if not (path / "truth_frames.csv").exists():
                noise = ["--read-noise", "1.5"] if j % 2 else []  # every other session: a noisy sensor
                render(path, "752x582", args.frames, seed, ["--toe-in", "6", "--marker", "5", "--hidden-prob", "0.1",
                                                            "--spot", spot, *noise])
            res = run_session(path, cands)
            rows.append((spot, seed, res))
            ref = res["reference"]
            print(f"\n{spot} seed {seed}: {ref['frames']} frames with a pose from every estimator", flush=True)
            print(f"  {'estimator':12s} {'centre p50':>10s} {'p95 px':>7s} {'rot p95':>9s} {'pos p95':>8s} "
                  f"{'vs ref':>11s} {'90 % interval':>23s} {'X deg':>7s} {'X mm':>6s}", flush=True)
            for k, v in res.items():
                (rl, rh), (pl, ph) = v["ratio_ci"]
                print(f"  {k:12s} {v['centre_p50']:10.4f} {v['centre_p95']:7.4f} {v['rot_p95']:9.4f} "
                      f"{v['pos_p95']:8.3f} {v['rot_p95'] / ref['rot_p95']:5.2f}/{v['pos_p95'] / ref['pos_p95']:4.2f} "
                      f"  {rl:4.2f}-{rh:4.2f}/{pl:4.2f}-{ph:4.2f} {v['x'][0]:7.4f} {v['x'][1]:6.3f}", flush=True)
    print("\nworst ratio to the reference's pose p95 (rotation, position) over the sessions, and X errors "
          "(median over sessions, deg / mm)")
    for k in [*cands, "reference"]:
        rr = max(r[k]["rot_p95"] / r["reference"]["rot_p95"] for _, _, r in rows)
        rp = max(r[k]["pos_p95"] / r["reference"]["pos_p95"] for _, _, r in rows)
        xr = np.median([r[k]["x"][0] for _, _, r in rows])
        xt = np.median([r[k]["x"][1] for _, _, r in rows])
        print(f"  {k:12s} {rr:5.2f} {rp:5.2f}   X {xr:.4f} deg {xt:.3f} mm")
    print("\npooled over the sessions of each spot model: ratio of the pose p95 to the reference's, with its "
          "90 % interval (the pooled frames resampled)")
    for spot in dict.fromkeys(r[0] for r in rows):
        mine = [r for r in rows if r[0] == spot]
        ref = np.concatenate([r[2]["reference"]["errors"] for r in mine])
        for k in cands:
            e = np.concatenate([r[2][k]["errors"] for r in mine])
            (rl, rh), (pl, ph) = ratio_interval(e, ref)
            r95 = np.percentile(e, 95, axis=0) / np.percentile(ref, 95, axis=0)
            print(f"  {spot:10s} {k:12s} {len(e):5d} frames  rotation {r95[0]:.2f} ({rl:.2f}-{rh:.2f})  "
                  f"position {r95[1]:.2f} ({pl:.2f}-{ph:.2f})")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
