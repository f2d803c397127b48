"""The station model Q_i X = M P_i (calib.model) against finite differences, closed forms and seeded truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import model
from irhandeye.calib.trajectory import Trajectory
from irhandeye.calib.transforms import invert, make_transform


def truth(seed):
    rng = np.random.default_rng(seed)
    X = make_transform(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-0.1, 0.1, 3))
    M = make_transform(Rotation.random(random_state=seed + 100).as_matrix(), [0.6, 0.1, 0.0])
    return rng, X, M


def stations(seed, n=40, rot_deg=0.0, trans_mm=0.0):
    """(Q, P, X, M): Q_i random, P_i = inv(M) Q_i X with Gaussian noise in P's own frame."""
    rng, X, M = truth(seed)
    Q = np.tile(np.eye(4), (n, 1, 1))
    Q[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.5, (n, 3))).as_matrix()
    Q[:, :3, 3] = rng.uniform(-0.5, 0.5, (n, 3)) + [0.5, 0.0, 0.5]
    P = invert(M) @ Q @ X
    P[:, :3, :3] = P[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, np.radians(rot_deg), (n, 3)) + 1e-300).as_matrix()
    P[:, :3, 3] += rng.normal(0, trans_mm * 1e-3, (n, 3))
    return Q, P, X, M


def blocks(Q, P):
    return Q[:, :3, :3], Q[:, :3, 3], P[:, :3, :3], P[:, :3, 3]


def test_residuals_vanish_at_the_truth_and_not_with_x_inverted():
    Q, P, X, M = stations(1)
    er, rt = model.station_residuals(*blocks(Q, P), X[:3, :3], X[:3, 3], M[:3, :3], M[:3, 3])
    assert np.abs(er).max() < 1e-12 and np.abs(rt).max() < 1e-12
    Xi = invert(X)
    er, rt = model.station_residuals(*blocks(Q, P), Xi[:3, :3], Xi[:3, 3], M[:3, :3], M[:3, 3])
    assert np.abs(er).max() > 0.1
    theta, rn = model.station_errors(Q, P, Xi, M)
    np.testing.assert_allclose(theta, np.linalg.norm(er, axis=1), atol=1e-9)   # chordal = geodesic angle
    np.testing.assert_allclose(rn, np.linalg.norm(rt, axis=1), atol=1e-15)


def test_jacobian_with_the_time_offset_column_matches_finite_differences():
    rng, X, M = truth(2)
    t = np.arange(0.0, 4.0, 0.008)
    w = rng.uniform(0.5, 1.5, 3)
    Qt = np.tile(np.eye(4), (len(t), 1, 1))
    Qt[:, :3, :3] = Rotation.from_rotvec(0.3 * np.sin(np.outer(t, w))).as_matrix()
    Qt[:, :3, 3] = [0.5, 0.0, 0.5] + 0.1 * np.cos(np.outer(t, w))
    traj = Trajectory(t, Qt)
    ft = np.linspace(0.5, 3.5, 12) + 0.0031
    tau = 0.013
    R0, p0, *_ = traj.at(ft - tau)
    P = np.tile(np.eye(4), (len(ft), 1, 1))
    P[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.02, (len(ft), 3))).as_matrix() @ (invert(M)[:3, :3] @ R0 @ X[:3, :3])
    P[:, :3, 3] = rng.uniform(0.3, 0.6, (len(ft), 3))   # off the model: the Jacobian holds anywhere

    def residual(d):
        RX = X[:3, :3] @ Rotation.from_rotvec(d[0:3]).as_matrix()
        RM = Rotation.from_rotvec(d[6:9]).as_matrix() @ M[:3, :3]
        RQ, tQ, *_ = traj.at(ft - tau - d[12])
        er, rt = model.station_residuals(RQ, tQ, P[:, :3, :3], P[:, :3, 3], RX, X[:3, 3] + d[3:6], RM, M[:3, 3] + d[9:12])
        return np.concatenate([er, rt], axis=1)

    RQ, _, omega, v, ok = traj.at(ft - tau)
    assert ok.all()
    J = model.station_jacobian(RQ, X[:3, :3], M[:3, :3], P[:, :3, 3], tX=X[:3, 3], omega=omega, v=v)
    assert J.shape == (12, 6, 13)
    h = 1e-7
    num = np.stack([(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(13)], axis=-1)
    # the small-residual form: exact in translation, to O(residual) (here ~0.02 rad) in rotation
    np.testing.assert_allclose(J[:, 3:], num[:, 3:], atol=1e-6)
    np.testing.assert_allclose(J[:, :3], num[:, :3], atol=0.05)
    assert np.abs(J[:, :3, 12]).max() > 0.1   # the offset's column is not empty
    assert model.station_jacobian(RQ, X[:3, :3], M[:3, :3], P[:, :3, 3]).shape == (12, 6, 12)


def test_closed_form_start_recovers_the_rotations_and_the_cost_identity_holds():
    Q, P, X, M = stations(3)
    RQ, _, RP, _ = blocks(Q, P)
    C = model.rotation_sums(RQ, RP)
    RX, RM = model.closed_form_rotations(C)
    np.testing.assert_allclose(RX, X[:3, :3], atol=1e-10)
    np.testing.assert_allclose(RM, M[:3, :3], atol=1e-10)
    R1 = Rotation.random(random_state=7).as_matrix()
    R2 = Rotation.random(random_state=8).as_matrix()
    direct = np.sum((RQ @ R1 - R2 @ RP) ** 2)
    x, m = R1.reshape(-1, order="F"), R2.reshape(-1, order="F")
    assert 6 * len(RQ) - 2 * x @ C @ m == pytest.approx(direct, rel=1e-12)


def test_rotation_spread_is_small_about_the_only_axis_left_out():
    rng = np.random.default_rng(4)
    var = np.radians([0.5, 2.0, 5.0]) ** 2
    R = Rotation.from_rotvec(rng.normal(0, 1, (20000, 3)) * np.sqrt(var)).as_matrix()
    lam = model.rotation_spread(R.mean(axis=0))
    # for small spreads I - S^T S = tr(D) I - D, D the angle covariance: each eigenvalue the other two's sum
    np.testing.assert_allclose(lam, np.sort(var.sum() - var), rtol=0.05)
    one_axis = Rotation.from_rotvec(np.outer(rng.normal(0, 0.1, 500), [0, 0, 1])).as_matrix()
    lam = model.rotation_spread(one_axis.mean(axis=0))
    assert lam[0] < 1e-12 < 1e-3 < lam[1]


def test_noise_model_fit_recovers_the_variance_law():
    rng = np.random.default_rng(5)
    n = 4000
    tQ = rng.uniform(-1, 1, (n, 3))
    tP = rng.uniform(-0.6, 0.6, (n, 3))
    a, c = 2e-7, 4e-7
    u = np.sum(tQ**2, axis=1) + np.sum(tP**2, axis=1)
    rt = rng.normal(size=(n, 3)) * np.sqrt((a + c * u) / 3)[:, None]
    fa, fc = model.fit_noise_model(tQ, tP, np.sum(rt**2, axis=1))
    assert fa == pytest.approx(a, rel=0.3) and fc == pytest.approx(c, rel=0.1)
    b = model.translation_weights(tQ, tP, (fa, fc))
    np.testing.assert_allclose(b, (fa + fc) / (fa + fc * u))
    assert model.fit_noise_model(tQ, tP, np.full(n, 1e-6)) == model.UNIFORM_NOISE   # no growth: equal weights
    assert np.array_equal(model.translation_weights(tQ, tP, model.UNIFORM_NOISE), np.ones(n))


@pytest.mark.parametrize("about_the_marker", [False, True])
def test_sandwich_matches_the_model_when_it_holds_and_exceeds_it_when_not(about_the_marker):
    if about_the_marker:   # every camera pose turned about the marker's origin: rotation and translation
        Q, P, X, M = stations(6, n=400, trans_mm=0.02)      # errors of a station correlate, the model says not
        D = np.tile(np.eye(4), (len(P), 1, 1))
        D[:, :3, :3] = Rotation.from_rotvec(np.random.default_rng(9).normal(0, np.radians(0.05), (len(P), 3))).as_matrix()
        P = D @ P
    else:
        Q, P, X, M = stations(6, n=400, rot_deg=0.05, trans_mm=0.3)
    RQ, tQ, RP, tP = blocks(Q, P)
    er, rt = model.station_residuals(RQ, tQ, RP, tP, X[:3, :3], X[:3, 3], M[:3, :3], M[:3, 3])
    b = np.ones(len(Q))
    s_r2, s_t2 = model.noise_levels(er, rt, b, 12)
    H, g = model.information(model.station_jacobian(RQ, X[:3, :3], M[:3, :3], tP), er, rt, 1 / s_r2, b / s_t2)
    Hi, C = model.robust_covariance(H, g)
    ratios = [model.variance_ratio(Hi, C, slice(3 * k, 3 * k + 3)) for k in range(4)]
    if about_the_marker:
        assert ratios[2] > 1.3   # M's rotation: its lever arm carries the camera's rotation error
    else:
        assert max(ratios) < 1.15
    Hi2, C2 = model.robust_covariance(H, g[:model.MIN_CLUSTERS - 1])
    assert C2 is Hi2   # too few clusters: the model alone
