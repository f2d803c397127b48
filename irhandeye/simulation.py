"""The simulation of Sec. 4.1 of the adaptive motion selection paper: seeded trials, their statistics, the anchors.

One trial (:func:`run_trial`) draws a synthetic stream from (seed, trial)
(``calib.synthetic.simulate_stream``), feeds it to the streaming calibrator
(``calib.online.OnlineCalibrator``) once per selection policy, and compares
the final X with the batch optimum (``calib.fused.batch_optimum``) and,
as an outside reference, with ``cv2.calibrateHandEye`` (:func:`opencv_anchor`:
OpenCV is imported here, at the edge, never by ``calib``). :func:`run_task`
is the unit of work ``handeye.executor.map_tasks`` maps over processes or
Ray; :func:`summarise`, :func:`opencv_criterion` and
:func:`paired_comparison` turn the per-trial numbers into the summary
``handeye simulate`` prints and writes (its docstring says what each figure is).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

__all__ = ["SimulationRun", "simulation_tasks", "run_simulation", "PAPER", "OPENCV_METHODS", "MOTIONS", "DEGENERATE",
           "opencv_anchor", "trial_stream", "run_task", "run_trial", "summarise", "opencv_criterion",
           "paired_comparison"]

#: The paper's figures (100 trials): calibrations per trial of adaptive and Shi, Shi's trials without one.
PAPER = {"adaptive": 36.43, "shi": 3.12, "shi_trials_without": 29}
#: The methods of ``cv2.calibrateHandEye`` run as anchors.
OPENCV_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
#: Motion models of ``calib.synthetic`` that calibrate, and those that are degenerate (must yield nothing).
MOTIONS = ("paper", "random-walk", "bench-sweep", "jumpy")   # calib.synthetic.MOTIONS
DEGENERATE = ("pure-translation", "single-axis", "static")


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


# --------------------------------------------------------------------------- the whole run


@dataclass(frozen=True)
class SimulationRun:
    """What :func:`run_simulation` returns.

    Attributes
    ----------
    results : list of dict
        One per trial, in trial order (:func:`run_trial`'s, with the OpenCV anchors merged in).
    summary : dict
        :func:`summarise` of them (the JSON ``handeye simulate --json`` writes).
    seconds : float
        Wall time of the mapped tasks.
    """

    results: list
    summary: dict
    seconds: float


def simulation_tasks(*, trials: int, stations: int, seed: int, motion: str, rot_noise: float, trans_noise: float,
                     random_x: bool, rms: str, policies, anchor_trials: int) -> list[dict]:
    """The tasks of a run: one per trial (policies, fused X, batch optimum), then one per OpenCV anchor call.

    Every task draws its trial's stream from (seed, trial), so the results do not depend on the
    executor. The anchors (1-9 s each at 500 stations) run on the first ``anchor_trials`` trials.
    """
    base = {"seed": seed, "stations": stations, "motion": motion, "rot_noise": rot_noise,
            "trans_noise": trans_noise, "random_x": random_x}
    tasks = [{**base, "kind": "trial", "trial": k, "rms": rms, "policies": list(policies), "fig3_trial": 0}
             for k in range(trials)]
    tasks += [{**base, "kind": "anchor", "trial": k, "method": m} for k in range(anchor_trials)
              for m in OPENCV_METHODS]
    return tasks


def run_simulation(tasks: list[dict], *, executor: str = "local", jobs: int = 0, address=None,
                   on_result=None) -> SimulationRun:
    """Map :func:`simulation_tasks`' tasks (``handeye.executor.map_tasks``) and summarise them."""
    from irhandeye.executor import map_tasks

    trial_tasks = [t for t in tasks if t["kind"] == "trial"]
    weights = [1.0 if t["kind"] == "trial" else 20.0 for t in tasks]
    t0 = time.perf_counter()
    parts = map_tasks(run_task, tasks, executor=executor, jobs=jobs, address=address, weights=weights,
                      on_result=on_result)
    results = parts[:len(trial_tasks)]
    for part in parts[len(trial_tasks):]:
        results[part["trial"]]["anchors"].update(part["anchors"])
    results.sort(key=lambda r: r["trial"])
    seconds = time.perf_counter() - t0
    policies = trial_tasks[0]["policies"] if trial_tasks else []
    method_names = []
    for p in policies:
        method_names.append(p)
        if p == "adaptive":
            method_names.append("adaptive-fused")
    has_anchors = any(t["kind"] == "anchor" for t in tasks)
    anchor_names = ["batch-optimum"] + ([f"opencv-{m}" for m in OPENCV_METHODS] if has_anchors else [])
    return SimulationRun(results=results, summary=summarise(results, method_names, anchor_names, seconds),
                         seconds=seconds)
