"""Generalised least squares in the fused estimate (``translation_weighting="camera"``)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.fused import FusedConfig, FusedEstimator, batch_optimum
from irhandeye.calib.model import camera_frame_covariance, camera_weights
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.calib.transforms import rotation_error_deg, translation_error

CAM_ROT_DEG = np.array([0.2, 0.2, 0.03])
CAM_TRANS_M = np.array([0.3e-3, 0.3e-3, 3e-3])


def _stereo(seed, n, motion="bench-sweep"):
    """Poses with the anisotropic camera noise of a stereo rig (depth 10x lateral), in the camera frame."""
    rng = np.random.default_rng(seed)
    s = simulate_stream(rng, n, motion=motion, rot_noise=0.0, trans_noise=0.0)
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * CAM_ROT_DEG)).as_matrix()
    D[:, :3, 3] = rng.normal(size=(n, 3)) * CAM_TRANS_M
    E = np.tile(np.eye(4), (n, 1, 1))
    E[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * 0.01)).as_matrix()
    E[:, :3, 3] = rng.normal(size=(n, 3)) * 0.1e-3
    return s.cam2marker_true @ D, s.gripper2base_true @ E, s.cam2gripper


def _fit(P, Q, weighting):
    est = FusedEstimator(FusedConfig(translation_weighting=weighting))
    for p, q in zip(P, Q):
        est.add(p, q)
    return est.batch_estimate()


def test_camera_frame_covariance_recovers_the_depth_axis():
    rng = np.random.default_rng(3)
    n = 4000
    RQ = Rotation.random(n, random_state=rng).as_matrix()
    RX = Rotation.random(random_state=rng).as_matrix()
    rc = rng.normal(size=(n, 3)) * [1.0, 1.0, 10.0]  # camera frame
    rt = np.einsum("nij,nj->ni", RQ @ RX, rc)  # seen in the base frame
    S = camera_frame_covariance(RQ, RX, rt)
    truth = np.diag([1.0, 1.0, 100.0]) * 3.0 / 102.0
    assert np.trace(S) == pytest.approx(3.0)
    np.testing.assert_allclose(S, truth, atol=0.05 * truth.max())
    W = camera_weights(RQ[:2], RX, S)
    # the weight of the depth direction of station 0, seen in the base frame, is about 1 / its variance
    z = (RQ[0] @ RX)[:, 2]
    assert z @ W[0] @ z == pytest.approx(1.0 / truth[2, 2], rel=0.05)


def test_camera_weighting_is_closer_to_the_truth_on_stereo_noise():
    errs = {"fitted": [], "camera": []}
    for seed in range(6):
        P, Q, X = _stereo(seed, 60)
        for w in errs:
            e = _fit(P, Q, w)
            errs[w].append(1e3 * translation_error(e.cam2gripper, X))
    rms = {w: float(np.sqrt(np.mean(np.square(v)))) for w, v in errs.items()}
    assert rms["camera"] < 0.75 * rms["fitted"], rms


def test_camera_weighting_sums_reach_the_batch_optimum():
    P, Q, _ = _stereo(11, 50)
    cfg = FusedConfig(translation_weighting="camera")
    e = _fit(P, Q, "camera")
    b = batch_optimum(P, Q, cfg)  # scipy least_squares over the same weighted residuals
    assert rotation_error_deg(e.cam2gripper, b.cam2gripper) < 0.05 * e.std_rotation_deg
    assert 1e3 * translation_error(e.cam2gripper, b.cam2gripper) < 0.05 * e.std_translation_mm
    assert e.std_translation_mm == pytest.approx(b.std_translation_mm, rel=0.1)


def test_camera_weighting_std_matches_the_scatter_over_noise_draws():
    rng = np.random.default_rng(5)
    s = simulate_stream(rng, 60, motion="bench-sweep", rot_noise=0.0, trans_noise=0.0)
    dr, dt, sr, st = [], [], [], []
    for _ in range(40):
        n = len(s.t)
        D = np.tile(np.eye(4), (n, 1, 1))
        D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * CAM_ROT_DEG)).as_matrix()
        D[:, :3, 3] = rng.normal(size=(n, 3)) * CAM_TRANS_M
        e = _fit(s.cam2marker_true @ D, s.gripper2base_true, "camera")
        dr.append(rotation_error_deg(e.cam2gripper, s.cam2gripper))
        dt.append(1e3 * translation_error(e.cam2gripper, s.cam2gripper))
        sr.append(e.std_rotation_deg)
        st.append(e.std_translation_mm)
    assert 0.75 < np.mean(sr) / np.sqrt(np.mean(np.square(dr))) < 1.33
    assert 0.75 < np.mean(st) / np.sqrt(np.mean(np.square(dt))) < 1.33


def test_inlier_weights_stay_scalars_for_the_validation():
    P, Q, _ = _stereo(2, 40)
    est = FusedEstimator(FusedConfig(translation_weighting="camera"))
    for p, q in zip(P, Q):
        est.add(p, q)
    est.batch_estimate()
    _, _, b = est.inlier_stations()
    assert b.shape == (len(est.inlier_indices()),) and np.all(b > 0)


def test_unknown_weighting_is_refused():
    with pytest.raises(HandeyeError, match="translation_weighting"):
        FusedConfig(translation_weighting="gls")


def test_solve_weighting_camera_is_closer_to_the_truth(tmp_path):
    import json

    from irhandeye.calib import transforms as tf
    from irhandeye.cli import main

    P, Q, X = _stereo(4, 80, motion="random-walk")
    t = np.arange(len(P), dtype=float)
    with open(tmp_path / "poses.csv", "w") as f:
        f.write("t,ok,x,y,z,rx,ry,rz,residual_m\n")
        for ti, v in zip(t, tf.matrix_to_pose_vector(P)):
            f.write(",".join(repr(float(x)) for x in (ti, 1, *v, 0.0002)) + "\n")
    with open(tmp_path / "robot.csv", "w") as f:
        f.write("t,x,y,z,rx,ry,rz\n")
        for ti, v in zip(t, tf.matrix_to_pose_vector(Q)):
            f.write(",".join(repr(float(x)) for x in (ti, *v)) + "\n")
    err = {}
    for w in ("fitted", "camera"):
        out = str(tmp_path / f"{w}.json")
        assert main(["solve", str(tmp_path / "poses.csv"), str(tmp_path / "robot.csv"), "--weighting", w,
                     "--out", out]) == 0
        err[w] = 1e3 * tf.translation_error(np.array(json.loads(open(out).read())["cam2gripper"]), X)
    assert err["camera"] < 0.8 * err["fitted"], err
