"""The stop-and-go loop's stillness streak (``capture._still_for``) against the sample-by-sample walk.

Not bound to the clock: it runs with the computing tests (the loop's real-time tests are in test_record).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.capture import LoopConfig


def _base_pose(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 0.2
    return T


@pytest.mark.parametrize("seed", range(2))  # 125 and 500 Hz
def test_the_stillness_streak_is_the_one_walked_back_sample_by_sample(seed):
    from stillness_oracle import still_for_one_by_one

    from irhandeye.capture import _still_for
    from irhandeye.robot_feed import _Stamped

    rng = np.random.default_rng(seed)
    cfg = LoopConfig(still_time=0.5, still_tol_mm=0.2, still_tol_deg=0.05)
    rate = [125.0, 500.0][seed % 2]
    base = _base_pose(seed)
    samples, t = [], 100.0
    # still spells of 0.1-0.8 s (noise well inside the tolerances), each ended by one of: a step past
    # the translation tolerance, past the rotation one, a sample flagged moving, a sample not ok
    for spell in range(12):
        for k in range(int(rng.uniform(0.1, 0.8) * rate)):
            T = base.copy()
            T[:3, 3] += rng.normal(size=3) * 1e-5
            T[:3, :3] = base[:3, :3] @ Rotation.from_rotvec(rng.normal(size=3) * np.radians(0.003)).as_matrix()
            event = spell % 4 if k == 0 and spell else None
            if event == 0:
                base = base.copy()
                base[:3, 3] += [3e-4, 0, 0]
                T = base.copy()
            elif event == 1:
                base = base.copy()
                base[:3, :3] = base[:3, :3] @ Rotation.from_rotvec([0, np.radians(0.08), 0]).as_matrix()
                T = base.copy()
            t += 1.0 / rate
            samples.append(_Stamped(t + 0.01 * rng.random(), t, T, event == 2, event != 3))
    got = []
    for end in range(1, len(samples) + 1, max(1, len(samples) // 30)):
        part = samples[:end]
        now = part[-1].received + 0.02
        got.append(_still_for(part, cfg, now))
        assert got[-1] == pytest.approx(still_for_one_by_one(part, cfg, now), abs=1e-12)
    got = np.array(got)
    assert np.any(got < 0.1) and np.any(got >= 0.5)  # broken streaks and whole ones
