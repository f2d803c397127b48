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

from irhandeye.simulation import DEGENERATE, MOTIONS, OPENCV_METHODS, PAPER

HELP = "simulate the paper's Sec. 4.1 experiment: selection policies, the fused estimate and OpenCV anchors"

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


def _fmt(v, spec):
    if v is None:
        width = "".join(ch for ch in spec.split(".")[0] if ch.isdigit())
        return format("-", f">{width}" if width else "")
    return format(v, spec)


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
    from irhandeye.executor import default_jobs
    from irhandeye.simulation import paired_comparison, run_simulation, simulation_tasks

    if args.jobs < 0:
        raise HandeyeError(f"--jobs: expected an integer >= 0, got {args.jobs}")
    if args.address is not None and args.executor != "ray":
        raise HandeyeError("--address: only with --executor ray")
    n_anchor = min(args.anchor_trials, args.trials)
    tasks = simulation_tasks(trials=args.trials, stations=args.stations, seed=args.seed, motion=args.motion,
                             rot_noise=args.rot_noise, trans_noise=args.trans_noise, random_x=args.random_x,
                             rms=args.rms, policies=policies, anchor_trials=n_anchor)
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
    sim = run_simulation(tasks, executor=args.executor, jobs=args.jobs, address=args.address, on_result=progress)
    results, summary, seconds = sim.results, sim.summary, sim.seconds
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
