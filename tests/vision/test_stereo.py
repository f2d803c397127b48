"""Stereo correspondence on rectified rows."""

import numpy as np

from vision.stereo import StereoConfig, match_stereo

B = 0.12 * 800.0  # f * baseline, px * m


def test_pairs_on_rows_with_positive_disparity():
    L = np.array([[400.0, 100.0], [300.0, 250.0], [350.0, 400.0]])
    z = np.array([0.8, 1.0, 1.2])
    R = L - np.column_stack([B / z, np.zeros(3)])
    R = R[[2, 0, 1]] + [[0, 0.3], [0, -0.2], [0, 0.1]]
    m = match_stereo(L, R, baseline_px=B)
    pairs = sorted(zip(m.left.tolist(), m.right.tolist()))
    assert pairs == [(0, 1), (1, 2), (2, 0)]
    assert m.assigned.all() and not m.any_ambiguous


def test_negative_disparity_and_far_rows_are_not_pairs():
    L = np.array([[400.0, 100.0]])
    assert len(match_stereo(L, L + [[30.0, 0.0]], baseline_px=B)) == 0  # xr > xl: behind the rig
    assert len(match_stereo(L, L - [[60.0, 5.0]], baseline_px=B)) == 0  # 5 rows apart
    assert len(match_stereo(L, L - [[60.0, 1.0]], baseline_px=B)) == 1
    # swapped cameras (baseline of the other sign) accept the mirrored disparity
    assert len(match_stereo(L, L + [[60.0, 0.0]], baseline_px=-B)) == 1
    # depth range: 960 px disparity is 0.1 m away
    assert len(match_stereo(L, L - [[B / 0.05, 0.0]], baseline_px=B)) == 0


def test_ambiguity_keeps_all_candidates_and_one_to_one_assignment():
    # two left blobs on one row, two right blobs on that row: four plausible pairs
    L = np.array([[400.0, 200.0], [300.0, 200.4]])
    R = np.array([[280.0, 200.2], [240.0, 200.3]])
    m = match_stereo(L, R, baseline_px=B)
    assert len(m) == 4 and m.ambiguous.all()
    chosen = {(a, b) for a, b, s in zip(m.left, m.right, m.assigned) if s}
    assert len(chosen) == 2
    assert len({a for a, _ in chosen}) == 2 and len({b for _, b in chosen}) == 2
    assert chosen == {(0, 0), (1, 1)}  # the smaller row differences


def test_row_tolerance_is_configurable():
    L = np.array([[400.0, 100.0]])
    R = L - [[60.0, 2.5]]
    assert len(match_stereo(L, R, baseline_px=B)) == 0
    assert len(match_stereo(L, R, baseline_px=B, config=StereoConfig(row_tol_px=3.0))) == 1
