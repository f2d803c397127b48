"""Guided stations against a fixed pattern and random stations: stations needed, and X's true error there.

Pose-level simulation (no images): a stereo rig (``vision.render.default_rig``,
three geometries), a marker (``vision.render.default_marker``), a true X and
M (``vision.scene``); a station is a gripper pose Q_i, its camera pose is
P_i = inv(M) Q_i X, and it is usable only when every LED projects inside both
images 25 px from the border (the rig's projection with distortion,
``irhandeye.guidance.View``, as ``handeye plan`` and the guide check it). The
measured poses carry Gaussian noise: ``low`` (camera 0.02 deg / 0.2 mm per
axis, robot 0.01 deg / 0.1 mm) and ``stereo`` (camera noise anisotropic in the
camera frame, 0.04/0.04/0.015 deg and 0.15/0.15/0.8 mm, depth the worst;
robot 0.01 deg / 0.1 mm). The guide's noise model (isotropic) does not know
the anisotropy. Every procedure starts at the same start pose and feeds
``calib.fused.FusedEstimator``; "needed" is the first station count at which
the estimator's reported std (batch estimate) is below 0.05 deg and 0.5 mm.

* guided: a simulated operator who follows the guide exactly (the ``guide``
  entry of every result: ``irhandeye.guidance.guide_entry``, candidates in view
  and within 0.3 m and 35 deg of where the robot is); the first three stations
  are the fixed pattern's (the guide needs an estimate).
* fixed: an easy_handeye-like pattern: the start, then +-15 deg about the
  gripper's x, y and z axes about the start (about the TCP), repeated; where
  the marker leaves a view at 15 deg, the largest of 10, 7.5 and 5 deg that
  keeps it in view (an operator cannot use a station without it).
* random: stations drawn at random from the candidates in view within 0.3 m
  and 35 deg of the start (the same reach as the plan).
* plan vs random: ``handeye plan``'s stations (``irhandeye.guidance.plan_stations``,
  noise model from a first session of the fixed pattern's first 8 stations)
  against as many random stations in the same reach: fused std and true error
  (RMS over noise draws and random sets).

    python benchmarks/bench_guidance.py [--seeds 5] [--plan-stations 12] [--out benchmarks/output/guidance.md]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from irhandeye.calib.fused import FusedEstimator  # noqa: E402
from irhandeye.calib.planning import NoiseModel  # noqa: E402
from irhandeye.calib.transforms import invert, make_transform, rotation_error_deg, translation_error  # noqa: E402
from irhandeye.guidance import Reach, View, feasible_candidates, guide_entry, plan_stations  # noqa: E402
from irhandeye.vision.render import default_marker, default_rig  # noqa: E402
from irhandeye.vision.scene import (default_cam2gripper, default_marker2base, random_cam2gripper,  # noqa: E402
                                    random_marker2base, stopgo_path)

TARGET_DEG, TARGET_MM = 0.05, 0.5
MAX_STATIONS = 150
REACH = Reach(0.3, 35.0)
PATTERN_DEG = 15.0

#: name -> (camera rotation deg per axis (x, y, z, camera frame), camera translation mm per axis, robot deg, robot mm)
NOISE = {
    "low": ((0.02, 0.02, 0.02), (0.2, 0.2, 0.2), 0.01, 0.1),
    "stereo": ((0.04, 0.04, 0.015), (0.15, 0.15, 0.8), 0.01, 0.1),
}


def geometries():
    """name -> (rig, marker points, X, M)."""
    rng = np.random.default_rng(2026)
    m5 = default_marker(5).points
    m4 = default_marker(4).points
    return {
        "default rig, 5 LEDs": (default_rig(distortion=True), m5, default_cam2gripper(), default_marker2base()),
        "wide baseline 0.3 m, 4 LEDs": (default_rig(baseline_m=0.3, toe_in_deg=8.0, distortion=True), m4,
                                        random_cam2gripper(rng), random_marker2base(rng)),
        "narrow lens (1.6x focal), 5 LEDs": (default_rig(focal_scale=1.6), m5, random_cam2gripper(rng),
                                             random_marker2base(rng)),
    }


def measure(rng, Q, X, M, noise):
    """Noisy (P, Q) of true gripper poses Q (n, 4, 4)."""
    cam_deg, cam_mm, rob_deg, rob_mm = noise
    n = len(Q)
    P = invert(M) @ Q @ X
    Pm = P.copy()
    Pm[:, :3, :3] = P[:, :3, :3] @ Rotation.from_rotvec(np.radians(rng.normal(0, 1, (n, 3)) * cam_deg)).as_matrix()
    Pm[:, :3, 3] += np.einsum("nij,nj->ni", P[:, :3, :3], rng.normal(0, 1, (n, 3)) * np.asarray(cam_mm) * 1e-3)
    Qm = Q.copy()
    Qm[:, :3, :3] = Q[:, :3, :3] @ Rotation.from_rotvec(np.radians(rng.normal(0, rob_deg, (n, 3)))).as_matrix()
    Qm[:, :3, 3] += rng.normal(0, rob_mm * 1e-3, (n, 3))
    return Pm, Qm


def fixed_pattern(Q0, view, X, M, n):
    """The start and +-15 deg about each of the gripper's axes (about the TCP), repeated. (n, 4, 4).

    Where the marker leaves a view at 15 deg the operator takes the largest of 10, 7.5 and 5 deg
    that keeps it in view, and leaves that motion out when none does.
    """
    poses = [Q0]
    for axis in range(3):
        for sign in (1.0, -1.0):
            for angle in (PATTERN_DEG, 10.0, 7.5, 5.0):
                rv = np.zeros(3)
                rv[axis] = sign * np.radians(angle)
                Q = Q0 @ make_transform(Rotation.from_rotvec(rv).as_matrix(), [0, 0, 0])
                if view.sees(invert(M) @ Q @ X)[0]:
                    poses.append(Q)
                    break
    poses = np.stack(poses)
    reps = -(-n // len(poses))
    return np.concatenate([poses] * reps)[:n]


class Session:
    """Stations measured so far and the fused estimate of them."""

    def __init__(self, rng, X, M, noise):
        self.rng, self.X, self.M, self.noise = rng, X, M, noise
        self.est = FusedEstimator()
        self.P, self.Q = [], []

    def add(self, Q_true):
        P, Q = measure(self.rng, Q_true[None], self.X, self.M, self.noise)
        self.est.add(P[0], Q[0])
        self.P.append(P[0])
        self.Q.append(Q[0])

    def fused(self):
        return self.est.batch_estimate() if len(self.P) >= 3 else None

    def done(self, e):
        return e is not None and e.std_rotation_deg <= TARGET_DEG and e.std_translation_mm <= TARGET_MM

    def errors(self, e):
        if e is None:
            return np.nan, np.nan
        return rotation_error_deg(e.cam2gripper, self.X), 1e3 * translation_error(e.cam2gripper, self.X)


def needed(session, next_pose):
    """Stations until the target std; ``next_pose(session, k)`` gives the k-th true gripper pose."""
    e = None
    for k in range(MAX_STATIONS):
        session.add(next_pose(session, k))
        if k >= 2:
            e = session.fused()
            if session.done(e):
                return k + 1, session.errors(e)
    return np.inf, session.errors(e)


def run_cell(geom, noise, seed, plan_n):
    rig, pts, X, M = geom
    view = View(rig, pts)
    rng = np.random.default_rng(seed)
    Q0 = stopgo_path(rng, rig, pts, X, M, n=2).gripper2base[0]
    pattern = fixed_pattern(Q0, view, X, M, MAX_STATIONS)
    cq, _ = feasible_candidates(Q0, X, M, view, REACH, rng=np.random.default_rng(seed + 1))
    out = {}

    def guided(s, k):
        if k < 3:
            return pattern[k]
        g = guide_entry((np.array(s.Q), np.array(s.P)), s.fused(), view, REACH, rng=seed * 1000 + k)
        return np.array(g["gripper2base"]) if g.get("next") else pattern[k]

    out["guided"] = needed(Session(np.random.default_rng(seed + 10), X, M, noise), guided)
    out["fixed"] = needed(Session(np.random.default_rng(seed + 10), X, M, noise), lambda s, k: pattern[k])
    order = np.random.default_rng(seed + 2).permutation(len(cq))
    out["random"] = needed(Session(np.random.default_rng(seed + 10), X, M, noise),
                           lambda s, k: cq[order[k % len(order)]])
    # plan vs random at plan_n stations: first session = the fixed pattern's first 8 stations
    first = Session(np.random.default_rng(seed + 20), X, M, noise)
    for q in pattern[:8]:
        first.add(q)
    e1 = first.fused()
    nm = NoiseModel.from_residuals(e1.residual_rotation_deg, e1.residual_translation_mm, e1.stations_used)
    plan = plan_stations(Q0, e1.cam2gripper, e1.marker2base, nm, plan_n, view, REACH, rng=seed)
    figs = {"plan": [], "random": []}
    draw = np.random.default_rng(seed + 30)
    for rep in range(4):
        for name, Qs in (("plan", plan.gripper2base), ("random", cq[draw.choice(len(cq), plan_n, replace=False)])):
            s = Session(np.random.default_rng(seed + 40 + rep), X, M, noise)
            for q in Qs:
                s.add(q)
            e = s.fused()
            figs[name].append((e.std_rotation_deg, e.std_translation_mm, *s.errors(e)))
    out["plan_vs_random"] = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in figs.items()}
    out["plan_predicted"] = (plan.std_rotation_deg, plan.std_translation_mm)
    return out


def rendered(seed: int, n: int, work: str, randoms: int = 3) -> dict:
    """The plan on rendered sessions: a first session of 12 stop-and-go stations rendered and replayed,
    ``handeye plan`` from its result, then ``randoms`` sessions rendered at the plan's stations and
    ``randoms`` at sets of as many random stations in the same reach, each replayed (images, tracking,
    fused estimate); RMS over each group."""
    import json
    from pathlib import Path

    from irhandeye.calib.transforms import matrix_to_pose_vector, pose_vector_to_matrix
    from irhandeye.cli import main as handeye
    from irhandeye.vision.render import render_session

    rig, marker = default_rig(distortion=True), default_marker(5)
    rng = np.random.default_rng(seed)
    X, M = random_cam2gripper(rng), random_marker2base(rng)
    root = Path(work)

    def session(name, Q, k=0):
        d = root / name
        render_session(d, rig=rig, marker=marker, cam2gripper=X, marker2base=M, gripper2base_path=Q,
                       t=np.arange(1.0, len(Q) + 1.0), seed=seed + 1000 * k, robot_noise_mm=0.1,
                       robot_noise_deg=0.01)
        assert handeye(["replay", str(d), "--out", str(d / "result.json"), "--quiet"]) == 0
        res = json.loads((d / "result.json").read_text())
        return (res["fused"]["std_rotation_deg"], res["fused"]["std_translation_mm"],
                res["error_vs_truth"]["rotation_deg"], res["error_vs_truth"]["translation_mm"])

    first = stopgo_path(rng, rig, marker.points, X, M, n=12).gripper2base
    session("first", first)
    start = ",".join(repr(float(v)) for v in matrix_to_pose_vector(first[0]))
    assert handeye(["plan", str(root / "first" / "result.json"), "--rig", str(root / "first" / "rig.yaml"),
                    "--marker", str(root / "first" / "marker.yaml"), "--from", start, "--stations", str(n),
                    "--out", str(root / "plan.csv")]) == 0
    Qp = pose_vector_to_matrix(np.loadtxt(root / "plan.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:])
    cq, _ = feasible_candidates(first[0], X, M, View(rig, marker.points), REACH, rng=np.random.default_rng(seed + 1))
    draw = np.random.default_rng(seed + 2)
    # as many renders (image and robot noise drawn anew) of the plan as random sets: a session's std
    # varies with its residuals by about 13 % (30 degrees of freedom at 12 stations)
    rand = [session(f"random{k}", cq[draw.choice(len(cq), n, replace=False)], k + 1) for k in range(randoms)]
    plan = [session(f"plan{k}", Qp, k + 1) for k in range(randoms)]
    return {"plan": np.sqrt(np.mean(np.square(plan), axis=0)), "random": np.sqrt(np.mean(np.square(rand), axis=0))}


def _count(n: float) -> str:
    return f">{MAX_STATIONS}" if not np.isfinite(n) else f"{n:.0f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--plan-stations", type=int, default=12)
    ap.add_argument("--out", default=None, help="also write the table (markdown) here")
    ap.add_argument("--pose-level", type=int, default=1, choices=(0, 1),
                    help="the pose-level table (default 1; 0: the rendered cases alone)")
    ap.add_argument("--rendered", type=int, default=3, metavar="K",
                    help="also K rendered cases of the plan against random stations (default 3; 0: none)")
    args = ap.parse_args(argv)
    lines = ["| geometry | noise | stations to 0.05 deg / 0.5 mm: guided / fixed / random | guided / fixed | "
             "X error there (deg, mm): guided / fixed / random | plan std / random std at "
             f"{args.plan_stations} stations (deg, mm) | X error plan / random (deg, mm) |",
             "|---|---|---|---|---|---|---|"] if args.pose_level else []
    ok_half, ok_plan = True, True
    t0 = time.time()
    for gname, geom in (geometries() if args.pose_level else {}).items():
        for nname, noise in NOISE.items():
            cells = [run_cell(geom, noise, 100 * s + 7, args.plan_stations) for s in range(args.seeds)]
            med = {k: float(np.median([c[k][0] for c in cells])) for k in ("guided", "fixed", "random")}
            err = {k: np.sqrt(np.nanmean([np.square(c[k][1]) for c in cells], axis=0)) for k in med}
            ratio = med["guided"] / med["fixed"]
            pr = {k: np.sqrt(np.mean([np.square(c["plan_vs_random"][k]) for c in cells], axis=0))
                  for k in ("plan", "random")}
            std_ratio = pr["plan"][:2] / pr["random"][:2]
            ok_half &= all(c["guided"][0] <= 0.5 * c["fixed"][0] for c in cells)
            ok_plan &= bool(np.all(std_ratio <= 0.7) and np.all(pr["plan"][2:] <= pr["random"][2:]))
            ratio_text = f"{ratio:.2f}" if np.isfinite(med["fixed"]) else f"< {med['guided'] / MAX_STATIONS:.2f}"
            lines.append(
                f"| {gname} | {nname} | {_count(med['guided'])} / {_count(med['fixed'])} / {_count(med['random'])} | "
                f"{ratio_text} | "
                f"{err['guided'][0]:.3f}, {err['guided'][1]:.2f} / {err['fixed'][0]:.3f}, {err['fixed'][1]:.2f} / "
                f"{err['random'][0]:.3f}, {err['random'][1]:.2f} | {std_ratio[0]:.2f}, {std_ratio[1]:.2f} | "
                f"{pr['plan'][2]:.3f}, {pr['plan'][3]:.2f} / {pr['random'][2]:.3f}, {pr['random'][3]:.2f} |")
            print(lines[-1], flush=True)
    if args.pose_level:
        lines.append("")
        lines.append(f"guided in at most half the fixed pattern's stations in every run: {'yes' if ok_half else 'NO'}; "
                     f"plan std at most 0.7x random's and X error no worse in every cell: {'yes' if ok_plan else 'NO'} "
                     f"({args.seeds} seeds per cell, median stations, RMS errors; {time.time() - t0:.0f} s)")
        print(lines[-1])
    if args.rendered:
        import tempfile

        lines += ["", f"Rendered sessions (752x582, distortion, 5 LEDs, robot noise 0.1 mm / 0.01 deg; {args.plan_stations} "
                  "stations): fused std and X's true error, plan / random (RMS of 3 renders of the plan and of 3 random sets)", "",
                  "| case | std deg | std mm | error deg | error mm | std ratio (deg, mm) |", "|---|---|---|---|---|---|"]
        for k in range(args.rendered):
            with tempfile.TemporaryDirectory() as work:
                r = rendered(500 + k, args.plan_stations, work)
            p, q = r["plan"], r["random"]
            lines.append(f"| {k + 1} | {p[0]:.4f} / {q[0]:.4f} | {p[1]:.3f} / {q[1]:.3f} | {p[2]:.4f} / {q[2]:.4f} | "
                         f"{p[3]:.3f} / {q[3]:.3f} | {p[0] / q[0]:.2f}, {p[1] / q[1]:.2f} |")
            print(lines[-1], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
