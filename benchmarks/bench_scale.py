"""Trials per second of ``handeye simulate`` on the local process pool and on Ray, with 1, 2 and all workers.

Usage::

    python benchmarks/bench_scale.py [--trials 16] [--stations 500] [--repeats 1]

Each configuration maps ``irhandeye.simulation.run_task`` over the same
``--trials`` seeded trials (default motion model, the three policies, the
fused X and the batch optimum; no OpenCV anchors) through
``irhandeye.executor.map_tasks`` and times it (best of ``--repeats``). Ray runs
on a local instance started once with every CPU here (its start-up time is
printed apart, not counted); ``jobs`` bounds its tasks in flight. The results
of every configuration are checked to be identical to the 1-worker local
run's. Printed: seconds, trials per second, the speed-up over 1 local worker,
and Ray's rate over the local pool's at the same number of workers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from irhandeye.executor import default_jobs, map_tasks  # noqa: E402
from irhandeye.simulation import run_task  # noqa: E402


def tasks_for(n: int, stations: int) -> list[dict]:
    return [{"kind": "trial", "trial": k, "seed": 1, "stations": stations, "motion": "paper", "rot_noise": 0.001,
             "trans_noise": 0.01, "random_x": False, "rms": "truth", "policies": ["shi", "adaptive", "adaptive+"],
             "fig3_trial": -1} for k in range(n)]


def timed(executor: str, jobs: int, tasks, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = map_tasks(run_task, tasks, executor=executor, jobs=jobs)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--stations", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    n_all = default_jobs()
    workers = sorted({1, 2, n_all})
    tasks = tasks_for(args.trials, args.stations)
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"bench_scale: {args.trials} trials x {args.stations} stations, {n_all} CPU(s) here, "
          f"load {load:.1f} at start")
    run_task(tasks[0])            # imports and first-call costs outside the timing (the pool forks this process)
    rows = {}
    ref = None
    for w in workers:
        sec, out = timed("local", w, tasks, args.repeats)
        ref = ref or out
        assert out == ref, "local results differ with the number of workers"
        rows[("local", w)] = sec
    try:
        import ray
    except ImportError:
        ray = None
        print("ray: not installed (pip install 'handeye[ray]'): local pool only")
    if ray is not None:
        t0 = time.perf_counter()
        ray.init(num_cpus=n_all, include_dashboard=False, log_to_driver=False, configure_logging=False)
        start = time.perf_counter() - t0
        try:
            map_tasks(run_task, tasks[:n_all], executor="ray", jobs=n_all)     # warm the workers' imports
            for w in workers:
                sec, out = timed("ray", w, tasks, args.repeats)
                assert out == ref, "Ray's results differ from the local pool's"
                rows[("ray", w)] = sec
        finally:
            ray.shutdown()
        print(f"ray: local instance of {n_all} CPU(s) started in {start:.1f} s (not counted); results "
              f"identical to the local pool's")
    base = rows[("local", 1)]
    print(f"{'executor':<9}{'workers':>8}{'seconds':>9}{'trials/s':>10}{'vs 1 local':>12}{'ray/local':>11}")
    for (ex, w), sec in rows.items():
        ratio = ""
        if ex == "ray" and ("local", w) in rows:
            ratio = f"{rows[('local', w)] / sec:.2f}"
        print(f"{ex:<9}{w:>8}{sec:>9.2f}{args.trials / sec:>10.2f}{base / sec:>12.2f}{ratio:>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
