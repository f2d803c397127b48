"""``handeye simulate``: the simulation of Sec. 4.1 of the adaptive motion selection paper.

Per seeded trial, one synthetic stream (``calib.synthetic.simulate_stream``:
500 stations of a consecutive random motion, by default the ``paper`` model
that reproduces Shi's published figures, 0.1 % / 1 % uniform noise on
rotations / translations of both robot and camera poses) is fed to the
streaming calibrator (``calib.online.OnlineCalibrator``) once per selection
policy. The trials and the OpenCV anchor calls are independent tasks, each
seeded from (``--seed``, trial), mapped by ``handeye.executor`` over local
processes or Ray (``--executor``, ``--jobs``, ``--address``): the numbers do
not depend on where they ran. Reported per method, over the trials:

* ``mean_calibrations`` and ``trials_without_calibration`` (the paper: 36.43
  calibrations per trial for adaptive, 3.12 for Shi, and no calibration at
  all for Shi in 29 of 100 trials);
* ``median_rotation_deg`` / ``median_translation_mm``: the median over the
  trials of the median error (against the true X) of the estimates the
  method issued during the trial: every per-pair calibration, or, for
  ``adaptive-fused``, the fused estimate taken at each of adaptive's
  calibrations;
* ``final_rotation_deg`` / ``final_translation_mm``: the median over the
  trials of the error of the method's estimate at the end of the stream (the
  fused estimate for ``adaptive-fused``, the last calibration otherwise;
  trials without one are left out).

Anchors: ``batch-optimum`` (``calib.fused.batch_optimum``, every trial) and
``cv2.calibrateHandEye`` on all stations of a trial with each of its five
methods (``opencv-tsai`` ... ``opencv-daniilidis``), on the first
``--anchor-trials`` trials only: OpenCV forms all n(n-1)/2 station pairs and
takes 1-9 s per call at 500 stations. Over the trials with every anchor, the
fused X's RMS error and median are printed beside each anchor's, with the
criterion: RMS no larger than the best anchor's, median within 1.02 times the
best anchor's median (``opencv_criterion`` in the JSON). ``per_trial`` in the
JSON holds each trial's calibration counts and final errors (for comparing runs
trial by trial); ``motion_pairs_per_calibration`` how many motion pairs each
method's calibrations pool (2 for the paper's policies, up to 20 for adaptive+).
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import json
import os
import sys
import time

HELP = "simulate the paper's Sec. 4.1 experiment: selection policies, the fused estimate and OpenCV anchors"

PAPER = {"adaptive": 36.43, "shi": 3.12, "shi_trials_without": 29}
OPENCV_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
MOTIONS = ("paper", "random-walk", "bench-sweep", "jumpy")   # calib.synthetic.MOTIONS
DEGENERATE = ("pure-translation", "single-axis", "static")
#: Bounds of the sizes (a typing slip of a few zeros is an error, not hours of work or a MemoryError).
MAX_TRIALS = 100_000
MAX_STATIONS = 100_000
MAX_JOBS = 64


def add_arguments(parser) -> None:
    parser.add_argument("--trials", type=int, default=100, help="number of seeded trials (default 100)")
    parser.add_argument("--stations", type=int, default=500, help="stations per trial (default 500)")
    parser.add_argument("--seed", type=int, default=1, help="base seed (default 1)")
    parser.add_argument("--json", metavar="FILE", help="write the summary JSON here")
    parser.add_argument("--plot", metavar="FILE.png", help="draw Fig. 2 and Fig. 3 of the paper (needs matplotlib)")
    parser.add_argument("--anchor-trials", type=int, default=10,
                        help="trials on which the OpenCV anchors run (default 10; 0 = none)")
    parser.add_argument("--policy", action="append", metavar="NAME",
                        help="selection policy to run (repeatable; default: every policy of calib.online.POLICIES)")
    parser.add_argument("--motion", default="paper", choices=MOTIONS + DEGENERATE,
                        help="motion model of calib.synthetic (default paper: the gripper's confined random walk "
                             "that reproduces Shi's published figures; random-walk, bench-sweep, jumpy: camera "
                             "paths around the marker; the last three are degenerate and must yield nothing)")
    parser.add_argument("--rot-noise", type=float, default=0.001, help="relative rotation noise (default 0.001)")
    parser.add_argument("--trans-noise", type=float, default=0.01, help="relative translation noise (default 0.01)")
    parser.add_argument("--random-x", action="store_true", help="draw a random true X per trial")
    parser.add_argument("--rms", default="truth", choices=("truth", "paper", "residual"),
                        help="RMS signal of the adaptive algorithms (default truth, as in the paper's simulation)")
    parser.add_argument("--jobs", type=int, default=0,
                        help="workers: local processes, or CPUs of a local Ray instance, or tasks in flight on "
                             "a Ray cluster (default 0: every CPU here; no bound on a cluster)")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="run the trials in a local process pool (default) or as Ray tasks "
                             "(pip install 'handeye[ray]'); the results are the same")
    parser.add_argument("--address", metavar="ADDR",
                        help="Ray cluster address, as Ray's own (auto, ray://HOST:10001, HOST:6379); "
                             "default: start a local Ray instance")


# --------------------------------------------------------------------------- one trial


def _errors(X_est, X_true):
    import numpy as np

    from irhandeye.calib.transforms import rotation_error_deg, translation_error

    return rotation_error_deg(X_est, X_true), 1e3 * translation_error(X_est, X_true), float(
        np.sqrt(np.mean((np.asarray(X_est)[:3, :3] - np.asarray(X_true)[:3, :3]) ** 2)))


def opencv_anchor(method: str, cam2marker, gripper2base):
    """X from ``cv2.calibrateHandEye`` on all stations (method passed by keyword)."""
    import cv2
    import numpy as np

    from irhandeye.calib.transforms import invert

    target2cam = invert(cam2marker)
    flag = getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}")
    R, t = cv2.calibrateHandEye(
        list(gripper2base[:, :3, :3]), list(gripper2base[:, :3, 3]),
        list(target2cam[:, :3, :3]), list(target2cam[:, :3, 3]), method=flag)
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = np.ravel(t)
    return X


def trial_stream(task: dict):
    """The seeded stream of one trial: a function of (seed, trial) only, whichever worker draws it."""
    import numpy as np

    from irhandeye.calib.synthetic import random_cam2gripper, simulate_stream

    rng = np.random.default_rng(np.random.SeedSequence([task["seed"], task["trial"]]))
    X = random_cam2gripper(rng) if task["random_x"] else None
    return simulate_stream(rng, task["stations"], motion=task["motion"], rot_noise=task["rot_noise"],
                           trans_noise=task["trans_noise"], cam2gripper=X)


def run_task(task: dict) -> dict:
    """One unit of work for the executor: a trial's policies (``kind`` "trial") or one OpenCV anchor ("anchor")."""
    if task.get("kind") == "anchor":
        import cv2

        cv2.setNumThreads(1)
        stream = trial_stream(task)
        try:
            Xa = opencv_anchor(task["method"], stream.cam2marker, stream.gripper2base)
            err = _errors(Xa, stream.cam2gripper)[:2]
        except cv2.error:
            err = None
        return {"trial": task["trial"], "methods": {}, "anchors": {f"opencv-{task['method']}": err}, "fig3": {}}
    return run_trial({**task, "anchors": False})


def run_trial(task: dict) -> dict:
    """Run every method on one seeded trial; returns plain numbers (picklable)."""
    import numpy as np

    from irhandeye.calib.fused import batch_optimum
    from irhandeye.calib.online import OnlineCalibrator

    trial = task["trial"]
    stream = trial_stream(task)
    X_true = stream.cam2gripper
    out = {"trial": trial, "methods": {}, "anchors": {}, "fig3": {}}
    t_norm = float(np.linalg.norm(X_true[:3, 3]))
    for policy in task["policies"]:
        fuse = policy == "adaptive"
        cal = OnlineCalibrator(policy, rms=task["rms"], cam2gripper_true=X_true, fuse=fuse)
        fused_err = []
        for t, P, Q in zip(stream.t, stream.cam2marker, stream.gripper2base):
            c = cal.add(t, P, Q)
            if c is not None and fuse:
                f = cal.fused
                if f is not None:
                    fused_err.append(_errors(f.cam2gripper, X_true))
        errs = [_errors(c.cam2gripper, X_true) for c in cal.calibrations]
        out["methods"][policy] = {
            "n": len(errs),
            "pairs": [len(c.motions) for c in cal.calibrations],
            "median": (float(np.median([e[0] for e in errs])), float(np.median([e[1] for e in errs])))
            if errs else None,
            "final": errs[-1][:2] if errs else None,
        }
        if trial == task["fig3_trial"]:
            out["fig3"][policy] = [(e[2], e[1] / 1e3 / t_norm) for e in errs]
            if fuse:
                out["fig3"]["adaptive-fused"] = [(e[2], e[1] / 1e3 / t_norm) for e in fused_err]
        if fuse:
            f = cal.fused
            if f is None and trial == task["fig3_trial"]:
                out["why_not"] = cal.why_not()
            out["methods"]["adaptive-fused"] = {
                "n": len(errs),
                "pairs": [],
                "median": (float(np.median([e[0] for e in fused_err])), float(np.median([e[1] for e in fused_err])))
                if fused_err else None,
                "final": _errors(f.cam2gripper, X_true)[:2] if f is not None else None,
                "std": (f.std_rotation_deg, f.std_translation_mm) if f is not None else None,
            }
    try:
        b = batch_optimum(stream.cam2marker, stream.gripper2base)
        out["anchors"]["batch-optimum"] = _errors(b.cam2gripper, X_true)[:2]
    except ValueError:
        out["anchors"]["batch-optimum"] = None
    if task["anchors"]:
        import cv2

        cv2.setNumThreads(1)
        for m in OPENCV_METHODS:
            try:
                Xa = opencv_anchor(m, stream.cam2marker, stream.gripper2base)
                out["anchors"][f"opencv-{m}"] = _errors(Xa, X_true)[:2]
            except cv2.error:
                out["anchors"][f"opencv-{m}"] = None
    return out


# --------------------------------------------------------------------------- summary


def summarise(results: list[dict], method_names: list[str], anchor_names: list[str], seconds: float) -> dict:
    """The JSON summary (medians over trials) of per-trial results."""
    import numpy as np

    def med(values):
        v = [x for x in values if x is not None]
        return float(np.median(v)) if v else None

    methods = {}
    for name in method_names:
        rows = [r["methods"][name] for r in results if name in r["methods"]]
        methods[name] = {
            "mean_calibrations": float(np.mean([r["n"] for r in rows])) if rows else 0.0,
            "trials_without_calibration": int(sum(r["n"] == 0 for r in rows)),
            "median_rotation_deg": med([r["median"][0] if r["median"] else None for r in rows]),
            "median_translation_mm": med([r["median"][1] if r["median"] else None for r in rows]),
            "final_rotation_deg": med([r["final"][0] if r["final"] else None for r in rows]),
            "final_translation_mm": med([r["final"][1] if r["final"] else None for r in rows]),
            "motion_pairs_per_calibration": _pairs([p for r in rows for p in r.get("pairs", [])]),
        }
    anchors = {}
    for name in anchor_names:
        vals = [r["anchors"][name] for r in results if r["anchors"].get(name) is not None]
        anchors[name] = {"rotation_deg": med([v[0] for v in vals]), "translation_mm": med([v[1] for v in vals])}
    per_trial = [{"trial": r["trial"],
                  "calibrations": {k: v["n"] for k, v in r["methods"].items()},
                  "final": {k: v["final"] for k, v in r["methods"].items()},
                  "anchors": dict(r["anchors"])} for r in results]
    return {"methods": methods, "anchors": anchors, "opencv_criterion": opencv_criterion(results),
            "per_trial": per_trial, "seconds": round(seconds, 2)}


def _pairs(counts):
    """min / median / max of the motion pairs pooled per calibration, or None."""
    if not counts:
        return None
    import numpy as np

    return {"min": int(min(counts)), "median": float(np.median(counts)), "max": int(max(counts))}


def opencv_criterion(results: list[dict]) -> dict | None:
    """Issue 9's criterion on the trials with every OpenCV anchor: the fused X's RMS error no larger than the best
    anchor's, its median within 1.02 times the best anchor's median (rotation and translation each)."""
    import numpy as np

    names = [f"opencv-{m}" for m in OPENCV_METHODS]
    rows = [r for r in results if r["methods"].get("adaptive-fused", {}).get("final") is not None
            and all(r["anchors"].get(n) is not None for n in names)]
    if not rows:
        return None
    out = {"trials": len(rows)}
    for axis, unit in ((0, "deg"), (1, "mm")):
        f = np.array([r["methods"]["adaptive-fused"]["final"][axis] for r in rows])
        a = {n: np.array([r["anchors"][n][axis] for r in rows]) for n in names}
        rms = {n: float(np.sqrt(np.mean(v ** 2))) for n, v in a.items()}
        med = {n: float(np.median(v)) for n, v in a.items()}
        best_rms = min(rms, key=rms.get)
        best_med = min(med, key=med.get)
        f_rms, f_med = float(np.sqrt(np.mean(f ** 2))), float(np.median(f))
        key = "rotation" if axis == 0 else "translation"
        out[key] = {"unit": unit, "fused_rms": f_rms, "fused_median": f_med,
                    "anchors_rms": rms, "anchors_median": med,
                    "best_rms_anchor": best_rms, "best_median_anchor": best_med,
                    "rms_ok": f_rms <= rms[best_rms], "median_ok": f_med <= 1.02 * med[best_med]}
    out["met"] = all(out[k]["rms_ok"] and out[k]["median_ok"] for k in ("rotation", "translation"))
    return out


def _fmt(v, spec):
    if v is None:
        width = "".join(ch for ch in spec.split(".")[0] if ch.isdigit())
        return format("-", f">{width}" if width else "")
    return format(v, spec)


def paired_comparison(results: list[dict]) -> list[str]:
    """Lines comparing adaptive-fused with every anchor on the same trials (medians and RMS)."""
    import numpy as np

    lines = []
    fused = {r["trial"]: r["methods"].get("adaptive-fused", {}).get("final") for r in results}
    names = sorted({k for r in results for k in r["anchors"]}, key=lambda k: (k != "batch-optimum", k))
    for name in names:
        pairs = [(fused[r["trial"]], r["anchors"][name]) for r in results
                 if r["anchors"].get(name) is not None and fused.get(r["trial"]) is not None]
        if not pairs:
            continue
        f = np.array([p[0] for p in pairs])
        a = np.array([p[1] for p in pairs])
        wins = int(np.sum(f[:, 1] <= a[:, 1]))
        wins_rot = int(np.sum(f[:, 0] <= a[:, 0]))
        lines.append(
            f"  vs {name:<18} {len(pairs):>3} trials: median {np.median(f[:, 0]):.5f} / {np.median(a[:, 0]):.5f} deg, "
            f"{np.median(f[:, 1]):.3f} / {np.median(a[:, 1]):.3f} mm; RMS {np.sqrt(np.mean(f[:, 0] ** 2)):.4f} / "
            f"{np.sqrt(np.mean(a[:, 0] ** 2)):.4f} deg, {np.sqrt(np.mean(f[:, 1] ** 2)):.3f} / "
            f"{np.sqrt(np.mean(a[:, 1] ** 2)):.3f} mm; fused better in {wins_rot}/{len(pairs)} (rotation), "
            f"{wins}/{len(pairs)} (translation)")
    stds = [(r["methods"]["adaptive-fused"]["std"], r["methods"]["adaptive-fused"]["final"]) for r in results
            if r["methods"].get("adaptive-fused", {}).get("std") is not None]
    if stds:
        s = np.array([x[0] for x in stds])
        e = np.array([x[1] for x in stds])
        lines.append(f"  fused uncertainty: reported std RMS {np.sqrt(np.mean(s[:, 0] ** 2)):.4f} deg, "
                     f"{np.sqrt(np.mean(s[:, 1] ** 2)):.3f} mm; actual error RMS {np.sqrt(np.mean(e[:, 0] ** 2)):.4f} deg, "
                     f"{np.sqrt(np.mean(e[:, 1] ** 2)):.3f} mm ({len(stds)} trials)")
    return lines


def _print_table(summary: dict, n_trials: int, n_anchor: int, n_batch: int, out=None,
                 paired: list[str] | None = None) -> None:
    out = out or sys.stdout
    m = summary["methods"]
    print(f"{'method':<16}{'calib/trial':>12}{'no calib':>10}{'median rot':>12}{'median mm':>11}"
          f"{'final rot':>11}{'final mm':>10}", file=out)
    for name, r in m.items():
        print(f"{name:<16}{r['mean_calibrations']:>12.2f}{r['trials_without_calibration']:>10d}"
              f"{_fmt(r['median_rotation_deg'], '>12.4f')}{_fmt(r['median_translation_mm'], '>11.3f')}"
              f"{_fmt(r['final_rotation_deg'], '>11.4f')}{_fmt(r['final_translation_mm'], '>10.3f')}", file=out)
    print(f"anchors (median over trials; batch-optimum on {n_batch} trials, OpenCV on the first {n_anchor}):",
          file=out)
    for name, a in summary["anchors"].items():
        print(f"  {name:<18}{_fmt(a['rotation_deg'], '>10.4f')} deg {_fmt(a['translation_mm'], '>9.3f')} mm", file=out)
    if paired:
        print("adaptive-fused final X against each anchor on the same trials (fused / anchor):", file=out)
        for line in paired:
            print(line, file=out)
    crit = summary.get("opencv_criterion")
    if crit:
        print(f"fused X against OpenCV over the {crit['trials']} trials with every anchor (RMS | median):", file=out)
        for key in ("rotation", "translation"):
            c = crit[key]
            spec = ".5f" if key == "rotation" else ".3f"
            cols = "  ".join(f"{n[7:]} {c['anchors_rms'][n]:{spec}} | {c['anchors_median'][n]:{spec}}"
                             for n in c["anchors_rms"])
            print(f"  {key:<12}fused {c['fused_rms']:{spec}} | {c['fused_median']:{spec}} {c['unit']};  {cols}", file=out)
        verdict = "met" if crit["met"] else "NOT met"
        print(f"  criterion (RMS <= best anchor's, median <= 1.02 x best anchor's median): {verdict}", file=out)
    pooled = [f"{name} {r['motion_pairs_per_calibration']['median']:g} "
              f"({r['motion_pairs_per_calibration']['min']}-{r['motion_pairs_per_calibration']['max']})"
              for name, r in m.items() if r.get("motion_pairs_per_calibration") and name != "adaptive-fused"]
    if pooled:
        print("motion pairs per calibration, median (min-max): " + ", ".join(pooled), file=out)
    paper = [f"paper, 100 trials: adaptive {PAPER['adaptive']} calibrations/trial, shi {PAPER['shi']}, "
             f"shi none in {PAPER['shi_trials_without']}/100"]
    ours = []
    for name in ("adaptive", "shi"):
        if name in m:
            ours.append(f"{name} {m[name]['mean_calibrations']:.2f}")
    if "shi" in m:
        ours.append(f"shi none in {m['shi']['trials_without_calibration']}/{n_trials}")
    print(paper[0], file=out)
    print(f"here, {n_trials} trials:  " + ", ".join(ours), file=out)


def _plot(path: str, results: list[dict], policies: list[str], fig3_trial: int) -> None:
    try:
        import matplotlib
    except ImportError as exc:
        raise HandeyeError(f"--plot {path}: matplotlib is not installed (pip install 'handeye[plot]')") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    trials = [r["trial"] + 1 for r in results]
    styles = {"adaptive": ("o-", "adaptive (paper's method)"), "shi": ("*:", "Shi [11]"),
              "adaptive-fused": ("d-", "fused X (at adaptive's calibrations)")}
    for name in policies:
        marker, label = styles.get(name, ("s--", name))
        axes[0].plot(trials, [r["methods"][name]["n"] for r in results], marker, ms=3, lw=0.8, label=label)
    axes[0].set_xlabel("trial")
    axes[0].set_ylabel("calibrations")
    axes[0].set_title("Fig. 2: calibrations per trial")
    axes[0].legend()
    fig3 = next((r["fig3"] for r in results if r["trial"] == fig3_trial), {})
    for name in policies + ["adaptive-fused"]:
        rows = fig3.get(name, [])
        if not rows:
            continue
        marker, label = styles.get(name, ("s--", name))
        k = list(range(1, len(rows) + 1))
        axes[1].plot(k, [a for a, _ in rows], marker, ms=3, lw=0.8, label=label)
        axes[2].plot(k, [b for _, b in rows], marker, ms=3, lw=0.8, label=label)
    axes[1].set_title(f"Fig. 3: RMS rotation-matrix error, trial {fig3_trial + 1}")
    axes[1].set_xlabel("calibration")
    axes[1].set_yscale("log")
    axes[1].legend()
    axes[2].set_title("Fig. 3: relative translation error |t - t^|/|t|")
    axes[2].set_xlabel("calibration")
    axes[2].set_yscale("log")
    fig.tight_layout()
    from irhandeye.plot import save_figure

    try:
        save_figure(fig, path, "--plot", dpi=110)
    finally:
        plt.close(fig)


def run(args) -> int:
    from irhandeye.formats.files import check_output_path, write_text_atomic
    from irhandeye.calib.online import POLICIES

    if not 1 <= args.trials <= MAX_TRIALS:
        raise HandeyeError(f"--trials: expected an integer from 1 to {MAX_TRIALS}, got {args.trials}")
    if not 10 <= args.stations <= MAX_STATIONS:
        raise HandeyeError(f"--stations: expected an integer from 10 to {MAX_STATIONS}, got {args.stations}")
    if args.anchor_trials < 0:
        raise HandeyeError(f"--anchor-trials: expected an integer >= 0, got {args.anchor_trials}")
    if args.seed < 0:
        raise HandeyeError(f"--seed: expected an integer >= 0, got {args.seed}")
    if args.jobs > MAX_JOBS and getattr(args, "executor", "local") != "ray":
        raise HandeyeError(f"--jobs: expected at most {MAX_JOBS} local processes, got {args.jobs}")
    policies = list(dict.fromkeys(args.policy)) if args.policy else list(POLICIES)
    for p in policies:
        if p not in POLICIES:
            raise HandeyeError(f"--policy: expected one of {', '.join(POLICIES)}, got {p!r}")
    for name in ("rot_noise", "trans_noise"):
        v = getattr(args, name)
        if not (v >= 0 and v < 1):
            raise HandeyeError(f"--{name.replace('_', '-')}: expected a number in [0, 1), got {v}")
    for opt, path in (("--json", args.json), ("--plot", args.plot)):
        if path and not os.path.isdir(os.path.dirname(os.path.abspath(path))):
            raise HandeyeError(f"{opt} {path}: the directory does not exist")
    if args.json is not None:
        check_output_path(args.json, "--json")
    if args.plot is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError as exc:
            raise HandeyeError(f"--plot {args.plot}: matplotlib is not installed (pip install 'handeye[plot]')") from exc
        from irhandeye.plot import figure_format

        figure_format(args.plot, "--plot")
    from irhandeye.executor import default_jobs, map_tasks

    if args.jobs < 0:
        raise HandeyeError(f"--jobs: expected an integer >= 0, got {args.jobs}")
    if args.address is not None and args.executor != "ray":
        raise HandeyeError("--address: only with --executor ray")
    n_anchor = min(args.anchor_trials, args.trials)
    base = {"seed": args.seed, "stations": args.stations, "motion": args.motion, "rot_noise": args.rot_noise,
            "trans_noise": args.trans_noise, "random_x": args.random_x}
    # One task per trial (policies, fused X, batch optimum) and one per OpenCV anchor call (1-9 s each):
    # every task draws its trial's stream from (seed, trial), so the results do not depend on the executor.
    tasks = [{**base, "kind": "trial", "trial": k, "rms": args.rms, "policies": policies, "fig3_trial": 0}
             for k in range(args.trials)]
    tasks += [{**base, "kind": "anchor", "trial": k, "method": m} for k in range(n_anchor) for m in OPENCV_METHODS]
    weights = [1.0 if t["kind"] == "trial" else 20.0 for t in tasks]
    t0 = time.perf_counter()

    def progress(done, total):
        if done == total or done % max(1, total // 20) == 0:
            print(f"simulate: {done}/{total} tasks ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)

    where = (f"Ray at {args.address}" if args.address else "a local Ray instance") if args.executor == "ray" \
        else "local processes"
    workers = args.jobs or (default_jobs() if args.executor == "local" or args.address is None else 0)
    print(f"simulate: {args.trials} trials x {args.stations} stations, motion {args.motion}, "
          f"policies {', '.join(policies)}, OpenCV anchors on {n_anchor} trials, "
          f"{len(tasks)} tasks on {where}, {workers or 'all'} worker(s)", file=sys.stderr)
    parts = map_tasks(run_task, tasks, executor=args.executor, jobs=args.jobs, address=args.address,
                      weights=weights, on_result=progress)
    results = parts[:args.trials]
    for part in parts[args.trials:]:
        results[part["trial"]]["anchors"].update(part["anchors"])
    results.sort(key=lambda r: r["trial"])
    seconds = time.perf_counter() - t0
    method_names = []
    for p in policies:
        method_names.append(p)
        if p == "adaptive":
            method_names.append("adaptive-fused")
    anchor_names = ["batch-optimum"] + ([f"opencv-{m}" for m in OPENCV_METHODS] if n_anchor else [])
    summary = summarise(results, method_names, anchor_names, seconds)
    n_batch = sum(r["anchors"].get("batch-optimum") is not None for r in results)
    _print_table(summary, args.trials, n_anchor, n_batch, paired=paired_comparison(results))
    if results and results[0].get("why_not"):
        print(f"trial 1: no fused X: {results[0]['why_not']}")
    print(f"time: {seconds:.1f} s", file=sys.stdout)
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(summary, indent=2) + "\n", "--json")
    if args.plot:
        _plot(args.plot, results, policies, 0)
    return 0
