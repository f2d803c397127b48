"""Cost per station of the online calibrator against re-running cv2.calibrateHandEye.

Usage::

    python benchmarks/bench_calib.py [--stations 10000] [--policy adaptive] [--seed 0]

What is measured, in one process on one synthetic random-walk stream
(``calib.synthetic``, Sec. 4.1 noise):

* the online calibrator (``calib.online.OnlineCalibrator``, fused estimate on,
  RMS signal ``residual`` as on real data): time per ``add`` (median of
  ``--repeats`` runs over the same stream) averaged over the
  window of stations (n/2, n] for n = 100, 1,000 and 10,000. Every window
  holds exactly one of the fused estimator's O(n) re-screens (at 64, 512 and
  8,192), so the figure is the amortised cost. Also the fused estimator alone,
  and one ``.fused`` query at the end.
* the obvious alternative, ``cv2.calibrateHandEye`` (method TSAI, the fastest
  of OpenCV's five) re-run on all stations so far at each new station: its
  cost per station at n is the time of one call on n stations. Measured at
  n = 100 (mean of 5 calls) and n = 1,000 (one call); at n = 10,000 a call
  would take minutes (OpenCV forms all n(n-1)/2 station pairs), so it is
  extrapolated from the two measured points with the fitted power law
  (printed), and marked as such.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from irhandeye.calib.fused import FusedEstimator  # noqa: E402
from irhandeye.calib.online import OnlineCalibrator  # noqa: E402
from irhandeye.calib.synthetic import simulate_stream  # noqa: E402
from irhandeye.calib.transforms import invert  # noqa: E402

CHECKPOINTS = (100, 1000, 10000)


def time_online(stream, policy: str, n_max: int) -> tuple[np.ndarray, float]:
    """Per-station wall time (n_max,) of OnlineCalibrator.add, and one .fused query at the end."""
    cal = OnlineCalibrator(policy, rms="residual", fuse=True)
    dt = np.empty(n_max)
    clock = time.perf_counter
    for k in range(n_max):
        t, P, Q = stream.t[k], stream.cam2marker[k], stream.gripper2base[k]
        t0 = clock()
        cal.add(t, P, Q)
        dt[k] = clock() - t0
    t0 = clock()
    f = cal.fused
    query = clock() - t0
    if f is None:
        print(f"warning: no fused estimate: {cal.why_not()}", file=sys.stderr)
    return dt, query


def time_fused(stream, n_max: int) -> np.ndarray:
    est = FusedEstimator()
    dt = np.empty(n_max)
    clock = time.perf_counter
    for k in range(n_max):
        P, Q = stream.cam2marker[k], stream.gripper2base[k]
        t0 = clock()
        est.add(P, Q)
        dt[k] = clock() - t0
    return dt


def time_estimate_every_station(stream, n_max: int) -> float:
    """Median microseconds of FusedEstimator.estimate() called after every add (stations n_max/2..n_max)."""
    est = FusedEstimator()
    dt = []
    for k in range(n_max):
        est.add(stream.cam2marker[k], stream.gripper2base[k])
        t0 = time.perf_counter()
        est.estimate()
        if k >= n_max // 2:
            dt.append(time.perf_counter() - t0)
    return float(np.median(dt) * 1e6)


def window_us(dt: np.ndarray, n: int) -> float:
    """Mean time per station (microseconds) over stations (n/2, n]."""
    return float(dt[n // 2:n].mean() * 1e6)


def time_opencv(stream, n: int, repeats: int) -> float:
    """Seconds of one cv2.calibrateHandEye (TSAI) call on the first n stations (best of ``repeats``)."""
    Q = stream.gripper2base[:n]
    T = invert(stream.cam2marker[:n])  # OpenCV wants target2cam
    args = (list(Q[:, :3, :3]), list(Q[:, :3, 3]), list(T[:, :3, :3]), list(T[:, :3, 3]))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        cv2.calibrateHandEye(*args, method=cv2.CALIB_HAND_EYE_TSAI)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stations", type=int, default=10000)
    ap.add_argument("--policy", default="adaptive")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of the online calibrator; each window reports the median over runs (default 3)")
    args = ap.parse_args(argv)
    n_max = args.stations
    checkpoints = [n for n in CHECKPOINTS if n <= n_max]
    print(f"stream: {n_max} stations, random-walk, seed {args.seed}; generating ...", file=sys.stderr)
    stream = simulate_stream(np.random.default_rng(args.seed), n_max)
    cv2.setNumThreads(1)

    runs = [time_online(stream, args.policy, n_max) for _ in range(max(1, args.repeats))]
    fused_runs = [time_fused(stream, n_max) for _ in range(max(1, args.repeats))]
    query = float(np.median([q for _, q in runs]))
    total = float(np.median([d.sum() for d, _ in runs]))
    print(f"online calibrator, policy {args.policy}, fused on, rms=residual "
          f"(median of {len(runs)} runs; the machine is shared, so single runs vary):")
    print(f"  {n_max} stations in {total:.3f} s = {n_max / total:,.0f} stations/s; "
          f"one .fused query at the end: {query * 1e3:.2f} ms")
    print(f"  {'n':>7} {'online us/station':>18} {'fused alone':>15} {'opencv-tsai us/station':>24} {'ratio':>9}")
    measured = {}
    for n, reps in ((100, 5), (1000, 1)):
        if n <= n_max:
            measured[n] = time_opencv(stream, n, reps)
    if len(measured) == 2:
        (n1, t1), (n2, t2) = sorted(measured.items())
        exponent = np.log(t2 / t1) / np.log(n2 / n1)
    else:
        exponent = None
    online = {}
    for n in checkpoints:
        online[n] = float(np.median([window_us(d, n) for d, _ in runs]))
        fused_us = float(np.median([window_us(d, n) for d in fused_runs]))
        if n in measured:
            cv_us, note = measured[n] * 1e6, ""
        elif exponent is not None:
            cv_us, note = measured[1000] * (n / 1000) ** exponent * 1e6, " (extrapolated)"
        else:
            cv_us, note = float("nan"), ""
        print(f"  {n:>7d} {online[n]:>18.1f} {fused_us:>15.1f} {cv_us:>24,.0f} "
              f"{cv_us / online[n]:>9,.0f}x{note}")
    if exponent is not None:
        print(f"  opencv-tsai time per call grows as n^{exponent:.2f} (fitted on n = 100 and 1,000)")
    if 100 in online and n_max in online:
        flat = online[n_max] / online[100]
        print(f"  flatness: per-station time at n = {n_max} / n = 100 = {flat:.2f} (target <= 1.3)")
    n_est = min(n_max, 2000)
    print(f"  a fresh fused estimate after every station (live display): "
          f"{time_estimate_every_station(stream, n_est):.0f} us per call (median, n = {n_est // 2}..{n_est})")
    worst = max(online.values())
    print(f"  target <= 100 us per station: {'met' if worst <= 100 else 'NOT met'} (worst window {worst:.1f} us)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
