"""What the robot sources' motion test costs per sample, against the SciPy-based test it replaced.

    python benchmarks/bench_motion.py [--samples 3000]

Every live robot source (``ur://``, ``serial://``, ``sim://``) asks
``robot.base.MotionDetector`` whether the arm moves, at each sample it hands
out: 125 a second from a CB3, 500 from an e-Series. Runs it on an arm at rest
(the stop-and-go stations: no early exit, the costly case) and on a moving
arm, at 125 and 500 Hz, and in the same process the alternative it replaced:
the same window, every sample of it compared with the newest through
``calib.transforms.rotation_angle`` (SciPy's ``Rotation``). Prints
microseconds per sample, the ratio, and the share of one controller period.

Then the stop-and-go loop's stillness streak (``capture._still_for``), which
the loop asks at every new sample while it waits for a station: the samples of
the last ``still_time`` (0.5 s) compared with the newest at once, against the
same walk one sample at a time with ``capture._pose_delta`` (what it did
before; ``tests/stillness_oracle.py``). Prints milliseconds per call and the share of a period.

Last, the continuous loop's lookups per frame in a full feed (20,000 samples):
the samples around the frame's arrival, the robot rows since the last frame and
the poses within 1 s, by bisection as ``capture._continuous`` does, against a
pass over all the samples for each (what it did before).
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from irhandeye.calib.transforms import rotation_angle  # noqa: E402
from irhandeye.capture import LoopConfig, _pose_delta, _still_for  # noqa: E402
from irhandeye.robot.base import MotionDetector  # noqa: E402
from irhandeye.robot_feed import _Stamped  # noqa: E402
from tests.stillness_oracle import still_for_one_by_one  # noqa: E402


class ScipyWindowTest:
    """The alternative: every sample at least half a window old against the newest, with SciPy."""

    def __init__(self, window=0.1, speed=0.002, angular_speed=math.radians(0.2), max_age=1.0):
        self.window, self.speed, self.angular_speed, self.max_age = window, speed, angular_speed, max_age
        self._hist = deque()

    def update(self, t, T):
        h = self._hist
        h.append((t, T))
        while len(h) >= 2 and t - h[1][0] >= self.window:
            h.popleft()
        olds = [(t0, p0) for t0, p0 in h if 0.5 * self.window <= t - t0 <= max(self.max_age, self.window)]
        if not olds:
            return None
        for t0, p0 in olds:
            dt = t - t0
            if (float(np.linalg.norm(T[:3, 3] - p0[:3, 3])) / dt > self.speed
                    or float(rotation_angle(p0[:3, :3].T @ T[:3, :3])) / dt > self.angular_speed):
                return True
        return False


def _path(n: int, moving: bool) -> list[np.ndarray]:
    out = []
    for k in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.1, 2.9, -0.2 + (1e-3 * k if moving else 0.0)]).as_matrix()
        T[:3, 3] = [0.4 + (1e-4 * k if moving else 0.0), -0.1, 0.3]
        out.append(T)
    return out


def _per_sample_us(make, poses, rate) -> tuple[float, object]:
    det = make()
    t0 = time.perf_counter()
    for k, T in enumerate(poses):
        last = det.update(k / rate, T)
    return 1e6 * (time.perf_counter() - t0) / len(poses), last


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="samples per case (default 3000)")
    args = ap.parse_args(argv)
    print(f"{'case':<16} {'MotionDetector':>15} {'SciPy window':>13} {'ratio':>7} {'of a period':>12}")
    for rate in (125.0, 500.0):
        for moving in (False, True):
            poses = _path(args.samples, moving)
            ours, a = _per_sample_us(MotionDetector, poses, rate)
            theirs, b = _per_sample_us(ScipyWindowTest, poses, rate)
            assert a == b == moving, (a, b, moving)  # the same answer
            case = f"{rate:g} Hz {'moving' if moving else 'at rest'}"
            print(f"{case:<16} {ours:>12.1f} us {theirs:>10.1f} us {theirs / ours:>6.1f}x "
                  f"{ours * rate / 1e4:>6.2f} % / {theirs * rate / 1e4:.0f} %")
    print()
    cfg = LoopConfig(still_time=0.5)
    print(f"stillness streak over {cfg.still_time:g} s at rest: {'at once':>10} {'one by one':>11} {'ratio':>7} {'of a period':>12}")
    for rate in (125.0, 500.0):
        samples = [_Stamped(k / rate, k / rate, T, False, True) for k, T in enumerate(_path(int(40 * rate), False))]
        times = []
        for fn in (_still_for, lambda *a: still_for_one_by_one(*a, delta=_pose_delta)):
            reps = 200
            t0 = time.perf_counter()
            for _ in range(reps):
                got = fn(samples, cfg, samples[-1].received)
            times.append(1e3 * (time.perf_counter() - t0) / reps)
            assert got >= cfg.still_time
        print(f"{rate:g} Hz{'':<31} {times[0]:>7.2f} ms {times[1]:>8.2f} ms {times[1] / times[0]:>6.1f}x "
              f"{times[0] * rate / 10:>6.1f} % / {times[1] * rate / 10:.0f} %")
    print()
    rate = 500.0
    samples = [_Stamped(k / rate, k / rate, T, False, True) for k, T in enumerate(_path(20_000, True))]
    received, logged_t = samples[-5].received, samples[-20].t

    def by_bisection():
        k = bisect.bisect_right(samples, received, key=lambda s: s.received)
        s0, s1 = samples[k - 1], samples[k]
        rows = [s for s in samples[bisect.bisect_right(samples, logged_t, key=lambda s: s.t):] if s.ok]
        near = samples[bisect.bisect_left(samples, s0.t - 1.0, key=lambda s: s.t):
                       bisect.bisect_right(samples, s1.t + 1.0, key=lambda s: s.t)]
        return rows, [s for s in near if s.ok]

    def by_passes():
        k = bisect.bisect_right([s.received for s in samples], received)
        s0, s1 = samples[k - 1], samples[k]
        rows = [s for s in samples if s.t > logged_t and s.ok]
        return rows, [s for s in samples if s.ok and s0.t - 1.0 <= s.t <= s1.t + 1.0]

    assert by_bisection() == by_passes()
    times = []
    for fn in (by_bisection, by_passes):
        t0 = time.perf_counter()
        for _ in range(100):
            fn()
        times.append(1e3 * (time.perf_counter() - t0) / 100)
    print(f"continuous loop, lookups per frame in 20,000 samples: {times[0]:.2f} ms by bisection, "
          f"{times[1]:.2f} ms by passes ({times[1] / times[0]:.1f}x; at 30 frames/s "
          f"{3 * times[0]:.1f} / {3 * times[1]:.1f} % of a core)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
