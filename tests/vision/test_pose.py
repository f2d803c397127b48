"""Kabsch fit and the two-view reprojection refinement against SciPy's least_squares."""

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vision.pose import kabsch, project_rectified_frame, refine_pose

P1 = np.array([[900.0, 0, 380, 0], [0, 900, 290, 0], [0, 0, 1, 0]])
P2 = P1.copy()
P2[0, 3] = -900 * 0.14
M5 = np.array([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0], [0.135, 0.105, 0], [0.025, 0.02, 0.03]])


def test_kabsch_recovers_the_transform_and_fixes_reflections():
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.1, -0.2, 0.9])
    B = M5 @ R.T + t
    f = kabsch(M5, B)
    np.testing.assert_allclose(f.R, R, atol=1e-12)
    np.testing.assert_allclose(f.t, t, atol=1e-12)
    assert f.rms < 1e-7 and f.rms_improper > 1e-3  # rms from the SVD: sqrt of a rounding-level difference
    # a mirrored copy: the best rotation is proper (det +1) with a large residual
    g = kabsch(M5 * [1, 1, -1], B + rng.normal(0, 1e-5, B.shape))
    assert np.linalg.det(g.R) > 0.999
    assert g.rms > 1e-3 and g.rms_improper < 1e-4
    # against SciPy's own alignment
    r, _ = Rotation.align_vectors(B - B.mean(0), M5 - M5.mean(0))
    np.testing.assert_allclose(f.R, r.as_matrix(), atol=1e-9)


def test_refinement_reaches_the_least_squares_optimum():
    rng = np.random.default_rng(1)
    for seed in range(5):
        R = Rotation.from_euler("xyz", [180 + rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(0, 360)],
                                degrees=True).as_matrix()
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1.2)])
        Y = M5 @ R.T + t
        obs = project_rectified_frame(Y, P1, P2) + rng.normal(0, 0.05, (5, 4))
        start = np.eye(4)
        start[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix() @ R
        start[:3, 3] = t + rng.normal(0, 0.003, 3)
        ref = refine_pose(start, M5, obs, P1, P2, iterations=8, tol=1e-13)

        def fun(p):
            Yp = M5 @ Rotation.from_rotvec(p[:3]).as_matrix().T + p[3:]
            return (project_rectified_frame(Yp, P1, P2) - obs).ravel()

        ls = least_squares(fun, np.r_[Rotation.from_matrix(start[:3, :3]).as_rotvec(), start[:3, 3]],
                           xtol=1e-15, ftol=1e-15, gtol=1e-15)
        np.testing.assert_allclose(ref.marker2rect[:3, :3], Rotation.from_rotvec(ls.x[:3]).as_matrix(), atol=1e-8)
        np.testing.assert_allclose(ref.marker2rect[:3, 3], ls.x[3:], atol=1e-9)
        np.testing.assert_allclose(ref.rms_px, np.sqrt(np.mean(ls.fun ** 2)), rtol=1e-6)
        # the default stopping rule is as good for any practical purpose
        two = refine_pose(start, M5, obs, P1, P2)
        assert np.abs(two.marker2rect[:3, 3] - ls.x[3:]).max() < 1e-6


def test_refinement_beats_the_3d_fit():
    """Depth noise dominates the triangulated points; the 2-view refinement removes most of its effect."""
    rng = np.random.default_rng(3)
    err_k, err_r = [], []
    from vision.triangulation import triangulate_rectified

    for _ in range(30):
        R = Rotation.from_euler("xyz", [180 + rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(0, 360)],
                                degrees=True).as_matrix()
        t = np.array([0.0, 0.0, 1.2])
        obs = project_rectified_frame(M5 @ R.T + t, P1, P2) + rng.normal(0, 0.05, (5, 4))
        X = triangulate_rectified(obs[:, :2], obs[:, 2:], P1, P2)
        f = kabsch(M5, X)
        ref = refine_pose(f.transform, M5, obs, P1, P2)
        # camera position in the marker frame
        true_c = -R.T @ t
        err_k.append(np.linalg.norm(-f.R.T @ f.t - true_c))
        err_r.append(np.linalg.norm(-ref.marker2rect[:3, :3].T @ ref.marker2rect[:3, 3] - true_c))
    assert np.median(err_r) < 0.7 * np.median(err_k)


def test_one_compiled_step_is_the_gauss_newton_step():
    """One iteration against a step built here from a central-difference Jacobian of the
    weighted residuals [u left, u right, sqrt(2) mean row], numpy's lstsq and SciPy's
    rotation exponential (left-multiplied update)."""
    rng = np.random.default_rng(4)
    R = Rotation.from_euler("xyz", [190, 15, 70], degrees=True).as_matrix()
    t = np.array([0.03, -0.05, 0.8])
    obs = project_rectified_frame(M5 @ R.T + t, P1, P2) + rng.normal(0, 0.1, (5, 4))
    start = np.eye(4)
    start[:3, :3] = Rotation.from_rotvec([0.02, -0.01, 0.015]).as_matrix() @ R
    start[:3, 3] = t + [0.004, -0.003, 0.01]

    def residuals(p):
        Rp = Rotation.from_rotvec(p[:3]).as_matrix() @ start[:3, :3]
        tp = Rotation.from_rotvec(p[:3]).as_matrix() @ start[:3, 3] + p[3:]
        q = project_rectified_frame(M5 @ Rp.T + tp, P1, P2) - obs
        return np.concatenate([q[:, 0], q[:, 2], np.sqrt(2.0) * 0.5 * (q[:, 1] + q[:, 3])])

    h = 1e-7
    J = np.stack([(residuals(h * e) - residuals(-h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    step = -np.linalg.lstsq(J, residuals(np.zeros(6)), rcond=None)[0]
    dR = Rotation.from_rotvec(step[:3]).as_matrix()
    one = refine_pose(start, M5, obs, P1, P2, iterations=1, tol=0.0)
    assert one.iterations == 1 and not one.converged
    np.testing.assert_allclose(one.marker2rect[:3, :3], dR @ start[:3, :3], atol=1e-9)
    np.testing.assert_allclose(one.marker2rect[:3, 3], dR @ start[:3, 3] + step[3:], atol=1e-9)
    # the residuals reported are those of the final pose, [ul, vl, ur, vr] - obs
    Y = M5 @ one.marker2rect[:3, :3].T + one.marker2rect[:3, 3]
    np.testing.assert_allclose(one.residuals_px, project_rectified_frame(Y, P1, P2) - obs, atol=1e-9)


def test_refinement_stops_on_a_singular_system():
    """Fewer than 2 LEDs cannot fix 6 parameters: the Cholesky pivot fails, the pose stays."""
    start = np.eye(4)
    start[:3, 3] = (0.0, 0.0, 1.0)
    obs = project_rectified_frame(M5[:1] + start[:3, 3], P1, P2)
    one = refine_pose(start, M5[:1], obs + 0.3, P1, P2)
    assert not one.converged
    np.testing.assert_array_equal(one.marker2rect, start)


def test_a_point_on_the_camera_plane_gives_a_non_finite_fit_not_an_error():
    """Division by zero inside the compiled step follows numpy (inf/nan), so the pipeline's
    finiteness check refuses the pose instead of an exception escaping."""
    start = np.eye(4)
    model = M5 - M5[2]  # LED 2 at the origin of the rectified frame: depth 0
    obs = np.full((5, 4), 300.0)
    res = refine_pose(start, model, obs, P1, P2)
    assert not res.converged and not np.isfinite(res.rms_px)
