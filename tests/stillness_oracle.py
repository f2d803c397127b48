"""The stop-and-go loop's stillness streak walked back one sample at a time, independent of ``capture``.

``tests/irhandeye/test_record.py`` checks ``capture._still_for`` against it (with SciPy's
angles); ``benchmarks/bench_motion.py`` times it with ``capture._pose_delta``, the walk the
loop did before. Tests import it as ``stillness_oracle``, the benchmarks as ``tests.stillness_oracle``.
"""

import numpy as np
from scipy.spatial.transform import Rotation


def scipy_delta(a, b):
    """Translation (mm) and rotation (deg) between two (4, 4) poses, by SciPy's ``Rotation``."""
    dr = (Rotation.from_matrix(a[:3, :3]).inv() * Rotation.from_matrix(b[:3, :3])).magnitude()
    return 1000.0 * float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(dr))


def still_for_one_by_one(samples, cfg, now, delta=scipy_delta):
    """Seconds the robot has been still up to its newest sample: the streak back from the newest while
    the samples are ok, not moving and within ``cfg``'s tolerances of it (``delta(pose, newest)``),
    stopping at the first one ``cfg.still_time`` older; the larger of its robot-clock span and
    ``now`` minus its first sample's receipt."""
    newest = samples[-1]
    if not newest.ok or newest.moving:
        return 0.0
    first = newest
    for s in reversed(samples):
        if not s.ok or s.moving:
            break
        dt, dr = delta(s.gripper2base, newest.gripper2base)
        if dt > cfg.still_tol_mm or dr > cfg.still_tol_deg:
            break
        first = s
        if newest.t - first.t >= cfg.still_time:
            break
    return max(newest.t - first.t, now - first.received)
