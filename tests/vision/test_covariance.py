"""Per-frame pose covariance (vision.pose.pose_covariance) against a Monte Carlo of rendered noise."""

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.vision.pipeline import MarkerTracker
from irhandeye.vision.render import RenderConfig, default_marker, default_rig, render_views


def _station(rig, points, distance):
    """The rig ``distance`` m in front of the marker, a little off its axis, looking back at it."""
    R = Rotation.from_euler("xyz", [180.0 + 12.0, 8.0, 30.0], degrees=True).as_matrix()
    cam2marker = np.eye(4)
    cam2marker[:3, :3] = R
    cam2marker[:3, 3] = points.mean(0) - distance * R[:, 2] - 0.07 * R[:, 0]
    return cam2marker


def _pose(truth, d):
    """The pose ``d`` (rotation, translation; marker frame) away from ``truth``."""
    T = truth.copy()
    T[:3, :3] = Rotation.from_rotvec(-d[:3]).as_matrix() @ truth[:3, :3]
    T[:3, 3] = truth[:3, 3] - d[3:]
    return T


def test_covariance_matches_a_monte_carlo_of_rendered_noise():
    rig, marker = default_rig(), default_marker(5)
    pts = np.asarray(marker.points)
    truth = _station(rig, pts, 1.0)
    cfg = RenderConfig(read_noise=1.5, shot_gain=0.3)
    tracker = MarkerTracker(rig, marker, backend="numpy")
    d, units, var = [], [], []
    for k in range(80):
        left, right, _ = render_views(rig, pts, truth, np.random.default_rng([5, k]), config=cfg)
        r = tracker.process(left, right)
        assert r.ok, r.reason
        # the documented convention: R_true = exp(d_rot) R, t_true = t + d_t (marker frame)
        rot = Rotation.from_matrix(truth[:3, :3] @ r.cam2marker[:3, :3].T).as_rotvec()
        d.append(np.r_[rot, truth[:3, 3] - r.cam2marker[:3, 3]])
        units.append(r.covariance_px2)
        var.append(r.centre_variance_px2)
    d = np.array(d)
    d -= d.mean(0)  # the spot model's fixed bias is not noise
    mc = d.T @ d / (len(d) - 1)
    pred = np.mean(var) * np.mean(units, axis=0)
    # the std of every axis within 35 % (80 draws: the MC's own std spread is ~8 %)
    ratio = np.sqrt(np.diag(pred) / np.diag(mc))
    assert np.all((ratio > 0.65) & (ratio < 1.5)), ratio
    # anisotropic: the marker's position in the camera frame (the LEDs' centre, triangulated) is
    # off most along the viewing ray, the depth from disparity, in the draws and in the prediction
    R, t = truth[:3, :3], truth[:3, 3]
    c = pts.mean(0)
    m = np.array([T[:3, :3].T @ (c - T[:3, 3]) for T in (_pose(truth, x) for x in d)])  # per draw, camera frame
    ray = R.T @ (c - t)
    ray /= np.linalg.norm(ray)
    # first order: p = R^T (c - t) moves by R^T [c - t]x d_rot - R^T d_t
    skew = np.array([[0, -(c - t)[2], (c - t)[1]], [(c - t)[2], 0, -(c - t)[0]], [-(c - t)[1], (c - t)[0], 0]])
    H = np.hstack([R.T @ skew, -R.T])
    for C in (np.cov(m.T), H @ pred @ H.T):
        w, V = np.linalg.eigh(C)
        assert abs(V[:, -1] @ ray) > 0.95
        assert w[-1] > 9.0 * w[-2]  # 3x the std along the ray
    # and the correlations the fit predicts are those of the draws (rotation-translation coupling;
    # a correlation from 80 draws is good to ~0.1, and the LEDs' noise is not quite equal)
    corr = lambda C: C / np.sqrt(np.outer(np.diag(C), np.diag(C)))  # noqa: E731
    assert np.abs(corr(pred) - corr(mc)).max() < 0.4
    strong = np.abs(corr(pred)) > 0.9
    assert np.all(np.sign(corr(pred))[strong] == np.sign(corr(mc))[strong])
