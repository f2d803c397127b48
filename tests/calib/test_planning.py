"""calib.planning: the predicted information of stations, the design, the path, the operator's words."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.fused import FusedConfig, FusedEstimator, _Sums
from irhandeye.calib.planning import (NoiseModel, describe_motion, order_stations, predicted_std,
                                      select_stations, station_information, within_reach)
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.calib.transforms import make_transform, rotation_error_deg, translation_error


def test_station_information_sums_to_the_fused_estimators_information():
    # the fused estimator's own Gauss-Newton information of its chordal cost, v = 1/(2 s_R^2), w = 1/s_t^2
    s = simulate_stream(3, 25, motion="jumpy")
    noise = NoiseModel(1e-3, 2e-3)
    H = station_information(s.gripper2base_true, s.cam2marker_true, s.cam2gripper, s.marker2base, noise).sum(0)
    sums = _Sums()
    sums.set_stack(s.gripper2base_true, s.cam2marker_true, np.ones(25))
    Hf, _ = sums.information(s.cam2gripper, s.marker2base, 1 / (2 * noise.rotation_rad**2), 1 / noise.translation_m**2)
    np.testing.assert_allclose(H, Hf, rtol=1e-9, atol=1e-9 * np.abs(Hf).max())


def _noisy(rng, P, M, noise):
    """cam2marker with rotation noise (per axis, camera frame) and translation noise (per axis, base frame)."""
    P = P.copy()
    P[:, :3, :3] = P[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, noise.rotation_rad, (len(P), 3))).as_matrix()
    P[:, :3, 3] += rng.normal(0, noise.translation_m, (len(P), 3)) @ M[:3, :3]  # R_M^T n: n in the base frame
    return P


def test_predicted_std_is_the_true_error_spread_over_repeated_sessions():
    # Monte Carlo over 60 sessions at the same stations: the RMS of X's true error is what was predicted
    s = simulate_stream(5, 20, motion="jumpy")
    noise = NoiseModel(np.radians(0.05), 0.5e-3)
    pred = predicted_std(station_information(s.gripper2base_true, s.cam2marker_true, s.cam2gripper,
                                             s.marker2base, noise).sum(0))
    rng = np.random.default_rng(0)
    err = []
    for _ in range(60):
        P = _noisy(rng, s.cam2marker_true, s.marker2base, noise)
        est = FusedEstimator(FusedConfig(translation_weighting="uniform", robust_uncertainty=False))
        for p, q in zip(P, s.gripper2base_true):
            est.add(p, q)
        e = est.batch_estimate()
        err.append((rotation_error_deg(e.cam2gripper, s.cam2gripper),
                    1e3 * translation_error(e.cam2gripper, s.cam2gripper)))
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    # 60 samples of a chi with 3 dof: the RMS is within about 15 % of the truth (2 sigma)
    assert 0.8 < rms[0] / pred[0] < 1.25 and 0.8 < rms[1] / pred[1] < 1.25, (rms, pred)


def test_noise_model_from_a_fits_residuals_is_the_noise_put_in():
    # 10 sessions of 10 stations with known per-axis noise: the residuals, corrected for the fit's
    # degrees of freedom, give the noise back
    s = simulate_stream(8, 10, motion="jumpy")
    noise = NoiseModel(np.radians(0.04), 0.4e-3)
    rng = np.random.default_rng(1)
    got = []
    for _ in range(10):
        est = FusedEstimator(FusedConfig(translation_weighting="uniform", robust_uncertainty=False))
        for p, q in zip(_noisy(rng, s.cam2marker_true, s.marker2base, noise), s.gripper2base_true):
            est.add(p, q)
        e = est.batch_estimate()
        nm = NoiseModel.from_residuals(e.residual_rotation_deg, e.residual_translation_mm, e.stations_used)
        got.append((nm.rotation_rad, nm.translation_m))
    rms = np.sqrt(np.mean(np.square(got), axis=0))
    np.testing.assert_allclose(rms, [noise.rotation_rad, noise.translation_m], rtol=0.1)


def test_predicted_std_of_too_few_rotations_is_infinite():
    Q = np.stack([make_transform(np.eye(3), [0.1 * k, 0, 0.5]) for k in range(5)])  # pure translations
    X = make_transform(np.eye(3), [0, 0, 0.1])
    info = station_information(Q, Q @ X, X, np.eye(4), NoiseModel(1e-3, 1e-3)).sum(0)
    assert predicted_std(info) == (np.inf, np.inf)


def test_design_picks_the_informative_candidates_and_beats_random_ones():
    # candidates: small and large rotations; the design takes large ones about different axes
    rng = np.random.default_rng(4)
    X = make_transform(Rotation.from_rotvec([0.2, -0.1, 1.2]).as_matrix(), [0.05, -0.03, 0.1])
    M = make_transform(np.eye(3), [0.6, 0.0, 0.0])
    rot = Rotation.random(400, random_state=rng).as_rotvec()
    rot = rot / np.linalg.norm(rot, axis=1, keepdims=True) * rng.uniform(0.02, 0.5, (400, 1))
    Q = np.tile(np.eye(4), (400, 1, 1))
    Q[:, :3, :3] = Rotation.from_rotvec(rot).as_matrix()
    Q[:, :3, 3] = [0.3, 0.0, 0.5] + rng.uniform(-0.1, 0.1, (400, 3))
    P = np.linalg.inv(M) @ Q @ X
    noise = NoiseModel(np.radians(0.03), 0.3e-3)
    info = station_information(Q, P, X, M, noise)
    d = select_stations(info, 10)
    assert len(set(d.indices.tolist())) == 10
    # the design's own figure is the predicted std of its stations
    np.testing.assert_allclose((d.std_rotation_deg, d.std_translation_mm), predicted_std(info[d.indices].sum(0)),
                               rtol=1e-6)
    angles = np.linalg.norm(rot[d.indices], axis=1)
    assert np.median(angles) > 0.4  # the large rotations
    random = [predicted_std(info[rng.choice(400, 10, replace=False)].sum(0)) for _ in range(50)]
    assert d.std_rotation_deg < 0.7 * np.median([r[0] for r in random])
    assert d.std_translation_mm < 0.7 * np.median([r[1] for r in random])
    assert d.std_rotation_deg < min(r[0] for r in random) and d.std_translation_mm < min(r[1] for r in random)


def test_greedy_and_swaps_reach_the_exhaustive_optimum_on_a_small_case():
    from itertools import combinations

    rng = np.random.default_rng(7)
    X = make_transform(Rotation.from_rotvec([0.1, 0.4, -0.2]).as_matrix(), [0.02, 0.06, 0.12])
    M = make_transform(Rotation.from_rotvec([0, 0, 0.5]).as_matrix(), [0.5, 0.1, 0.0])
    Q = np.tile(np.eye(4), (12, 1, 1))
    Q[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.3, (12, 3))).as_matrix()
    Q[:, :3, 3] = rng.uniform(-0.2, 0.2, (12, 3)) + [0.3, 0, 0.5]
    info = station_information(Q, np.linalg.inv(M) @ Q @ X, X, M, NoiseModel(1e-3, 1e-3))

    def crit(idx):
        r, t = predicted_std(info[list(idx)].sum(0))
        return (r / 0.05) ** 2 + (t / 0.5) ** 2

    best = min(crit(c) for c in combinations(range(12), 4))
    d = select_stations(info, 4)
    assert crit(d.indices) <= best * 1.05  # single swaps: a local optimum, near the global one


def test_order_is_the_shortest_path_on_a_line():
    # stations on a line, given shuffled: the path from the start visits them in order
    Q = np.stack([make_transform(np.eye(3), [x, 0, 0]) for x in (0.3, 0.1, 0.5, 0.2, 0.4)])
    order = order_stations(Q, make_transform(np.eye(3), [0, 0, 0]))
    np.testing.assert_allclose(Q[order][:, 0, 3], [0.1, 0.2, 0.3, 0.4, 0.5])


def test_within_reach_counts_from_the_start():
    Q0 = make_transform(np.eye(3), [0.5, 0, 0.5])
    near = make_transform(Rotation.from_rotvec([0, 0.3, 0]).as_matrix(), [0.6, 0, 0.5])
    far = make_transform(np.eye(3), [0.9, 0, 0.5])
    tilted = make_transform(Rotation.from_rotvec([0.8, 0, 0]).as_matrix(), [0.5, 0, 0.5])
    np.testing.assert_array_equal(within_reach(np.stack([near, far, tilted]), Q0, 0.3, 35.0), [True, False, False])


def test_describe_motion_in_the_grippers_frame():
    A = make_transform(Rotation.from_rotvec([0, 0, 1.0]).as_matrix(), [0.5, 0.0, 0.4])
    B = A @ make_transform(Rotation.from_rotvec([np.radians(25), 0, 0]).as_matrix(), [0, 0, 0])
    assert describe_motion(A, B) == "tilt 25 deg about the gripper's x axis, keep the marker in view"
    C = A @ make_transform(Rotation.from_rotvec([0, 0, -np.radians(40)]).as_matrix(), [0, 0, 0])
    C[:3, 3] += [0.0, -0.1, 0.0]
    assert describe_motion(A, C) == ("roll 40 deg about the gripper's -z axis and move the TCP 100 mm "
                                     "(base -y 100 mm), keep the marker in view")


def test_bad_noise_model_and_design_sizes():
    with pytest.raises(HandeyeError, match="positive fused residuals"):
        NoiseModel.from_residuals(0.0, 0.2)
    with pytest.raises(HandeyeError, match="as numbers"):
        NoiseModel.from_residuals(None, 0.2)
    with pytest.raises(HandeyeError, match="between 1 and the 3 candidates"):
        select_stations(np.tile(np.eye(12), (3, 1, 1)), 5)
