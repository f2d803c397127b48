"""Kabsch fit and the two-view reprojection refinement against SciPy's least_squares."""

import functools

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from irhandeye.vision import pose
from irhandeye.vision.pose import project_rectified_frame

P1 = np.array([[900.0, 0, 380, 0], [0, 900, 290, 0], [0, 0, 1, 0]])
P2 = P1.copy()
P2[0, 3] = -900 * 0.14
M5 = np.array([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0], [0.135, 0.105, 0], [0.025, 0.02, 0.03]])


@pytest.fixture(params=["compiled", "numpy"])
def backend(request):
    """Every test runs on both backends (the numba kernels and their numpy twins)."""
    return request.param


def _marker_in_view(rng):
    """A random pose of M5 facing the cameras 0.5-1.2 m away: (R (3, 3), t (3,) metres, the LEDs (5, 3))."""
    R = Rotation.from_euler("xyz", [180 + rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(0, 360)],
                            degrees=True).as_matrix()
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1.2)])
    return R, t, M5 @ R.T + t


def _fns(backend):
    return (functools.partial(pose.kabsch, backend=backend), functools.partial(pose.refine_pose, backend=backend))


def test_kabsch_recovers_the_transform_and_fixes_reflections(backend):
    kabsch, refine_pose = _fns(backend)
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


def _umeyama(A, B):
    """Independent oracle: the SVD of the cross-covariance with Umeyama's sign fix; the
    proper and the best reflecting fit's RMS residuals."""
    A0, B0 = A - A.mean(0), B - B.mean(0)
    U, _, Vt = np.linalg.svd(B0.T @ A0)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    fits = [U @ np.diag([1.0, 1.0, s]) @ Vt for s in (d, -d)]
    rms = [np.sqrt(((B0 - A0 @ R.T) ** 2).sum() / len(A)) for R in fits]
    return fits[0], B.mean(0) - fits[0] @ A.mean(0), rms[0], rms[1]


def test_kabsch_matches_the_umeyama_svd_on_random_layouts(backend):
    kabsch, _ = _fns(backend)
    rng = np.random.default_rng(11)
    for k in range(300):
        A = rng.normal(size=(int(rng.integers(3, 8)), 3)) * 0.1
        if k % 3 == 0:
            A[:, 2] = 0.0  # coplanar, as the 4-LED marker
        B = A @ Rotation.random(random_state=k).as_matrix().T + rng.normal(size=3)
        B += rng.normal(0, (1e-5, 1e-3, 0.05)[k % 3], B.shape)
        if k % 5 == 0:
            B = B * [1, 1, -1]  # a mirror image
        R, t, rms, rms_improper = _umeyama(A, B)
        f = kabsch(A, B)
        np.testing.assert_allclose(f.R, R, atol=1e-9)
        np.testing.assert_allclose(f.t, t, atol=1e-9)
        assert abs(f.rms - rms) < 1e-7 and abs(f.rms_improper - rms_improper) < 1e-7


def test_refinement_reaches_the_least_squares_optimum(backend):
    kabsch, refine_pose = _fns(backend)
    rng = np.random.default_rng(1)
    for seed in range(5):
        R, t, Y = _marker_in_view(rng)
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


def test_refinement_beats_the_3d_fit(backend):
    """Depth noise dominates the triangulated points; the 2-view refinement removes most of its effect."""
    kabsch, refine_pose = _fns(backend)
    rng = np.random.default_rng(3)
    err_k, err_r = [], []
    from irhandeye.vision.triangulation import triangulate_rectified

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


def test_one_compiled_step_is_the_gauss_newton_step(backend):
    """One iteration against a step built here from a central-difference Jacobian of the
    weighted residuals [u left, u right, sqrt(2) mean row], numpy's lstsq and SciPy's
    rotation exponential (left-multiplied update)."""
    kabsch, refine_pose = _fns(backend)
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


def test_refinement_stops_on_a_singular_system(backend):
    """Fewer than 2 LEDs cannot fix 6 parameters: the Cholesky pivot fails, the pose stays."""
    kabsch, refine_pose = _fns(backend)
    start = np.eye(4)
    start[:3, 3] = (0.0, 0.0, 1.0)
    obs = project_rectified_frame(M5[:1] + start[:3, 3], P1, P2)
    one = refine_pose(start, M5[:1], obs + 0.3, P1, P2)
    assert not one.converged
    np.testing.assert_array_equal(one.marker2rect, start)


def test_a_point_on_the_camera_plane_gives_a_non_finite_fit_not_an_error(backend):
    """Division by zero inside the compiled step follows numpy (inf/nan), so the pipeline's
    finiteness check refuses the pose instead of an exception escaping."""
    kabsch, refine_pose = _fns(backend)
    start = np.eye(4)
    model = M5 - M5[2]  # LED 2 at the origin of the rectified frame: depth 0
    obs = np.full((5, 4), 300.0)
    res = refine_pose(start, model, obs, P1, P2)
    assert not res.converged and not np.isfinite(res.rms_px)


def test_the_backends_give_the_same_fits():
    """Kabsch, the refinement and the pipeline's LED fit: numba kernels and numpy twins agree."""
    rng = np.random.default_rng(6)
    for _ in range(10):
        R, t, Y = _marker_in_view(rng)
        B = Y + rng.normal(0, 2e-4, Y.shape)
        a, b = pose.kabsch(M5, B, backend="compiled"), pose.kabsch(M5, B, backend="numpy")
        np.testing.assert_allclose(a.R, b.R, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, atol=1e-12)
        np.testing.assert_allclose([a.rms, a.rms_improper], [b.rms, b.rms_improper], rtol=1e-6, atol=1e-9)
        obs = project_rectified_frame(Y, P1, P2) + rng.normal(0, 0.05, (5, 4))
        obs[int(rng.integers(0, 5)), 0] += rng.choice([0.0, 3.0])  # sometimes an LED to drop
        ra, rb = (pose.refine_pose(a.transform, M5, obs, P1, P2, backend=be) for be in ("compiled", "numpy"))
        np.testing.assert_allclose(ra.marker2rect, rb.marker2rect, atol=1e-12)
        np.testing.assert_allclose(ra.residuals_px, rb.residuals_px, atol=1e-9)
        assert (ra.iterations, ra.converged) == (rb.iterations, rb.converged)
        fa, fb = (pose.fit_leds(a.transform, M5, np.arange(5), np.arange(5), obs, B, np.eye(3), P1, P2, need=4,
                                max_reprojection_px=1.0, max_rms_px=0.5, fit_rms_m=1e-3, backend=be)
                  for be in ("compiled", "numpy"))
        assert (fa.code, fa.n_leds, fa.worst_led) == (fb.code, fb.n_leds, fb.worst_led)
        np.testing.assert_allclose(fa.cam2marker, fb.cam2marker, atol=1e-12)
        np.testing.assert_allclose([fa.rms_px, fa.residual_m], [fb.rms_px, fb.residual_m], rtol=1e-9, atol=1e-12)
