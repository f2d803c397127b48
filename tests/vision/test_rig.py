"""Rig loading, validation and the rectification conventions."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.vision.rig import load_rig, make_rig, write_rig_yaml

K1 = np.array([[820.0, 0.0, 380.0], [0.0, 818.0, 287.0], [0.0, 0.0, 1.0]])
K2 = np.array([[826.0, 0.0, 372.0], [0.0, 824.0, 294.0], [0.0, 0.0, 1.0]])
D1 = np.array([-0.11, 0.05, 3e-4, -2e-4, 0.0])
D2 = np.array([-0.09, 0.04, -1e-4, 4e-4, 0.0])
R = Rotation.from_euler("YXZ", [-4.0, 0.3, -0.2], degrees=True).as_matrix().T
T = -R @ np.array([0.12, 0.002, -0.001])
SIZE = (752, 582)


def _write(path, **kw):
    args = dict(image_size=SIZE, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T)
    args.update(kw)
    return write_rig_yaml(path, **args)


def test_round_trip_and_rectification_is_opencvs(tmp_path):
    rig = load_rig(_write(tmp_path / "rig.yaml"))
    assert rig.image_size == SIZE
    np.testing.assert_allclose(rig.K1, K1)
    np.testing.assert_allclose(rig.D2, D2)
    np.testing.assert_allclose(rig.T, T)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, SIZE, R, T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    np.testing.assert_allclose(rig.R1, R1, atol=1e-12)
    np.testing.assert_allclose(rig.P2, P2, atol=1e-9)
    np.testing.assert_allclose(rig.Q, Q, atol=1e-9)
    assert not rig.rectified
    assert rig.baseline_px > 0  # right camera at +x: xl - xr > 0


def test_reads_opencv4_header_and_m1_m2(tmp_path):
    def mat(name, a):
        a = np.asarray(a, dtype=float)
        rows, cols = a.shape if a.ndim == 2 else (a.size, 1)
        data = ", ".join(repr(float(v)) for v in a.ravel())
        return f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {data} ]\n"

    text = "%YAML:1.0\n---\nimage_width: 752\nimage_height: 582\n" + mat("M1", K1) + mat("D1", D1.reshape(1, 5)) \
        + mat("M2", K2) + mat("D2", D2.reshape(1, 5)) + mat("R", R) + mat("T", T.reshape(3, 1))
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    rig = load_rig(p)
    np.testing.assert_allclose(rig.K1, K1)
    np.testing.assert_allclose(rig.K2, K2)
    np.testing.assert_allclose(rig.R, R, atol=1e-15)


def test_rectified_session_uses_the_files_rectification(tmp_path):
    # alpha=0 gives another P1/P2 than the default: the file's must win
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(K1, D1, K2, D2, SIZE, R, T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    rig = load_rig(_write(tmp_path / "rig.yaml", R1=R1, P1=P1, P2=P2), rectified=True)
    assert rig.rectified
    np.testing.assert_allclose(rig.P1, P1)
    np.testing.assert_allclose(rig.R1, R1)
    # R2 follows from R1 and R (both rectified frames share one orientation)
    np.testing.assert_allclose(rig.R2, R2, atol=1e-9)
    with pytest.raises(ValueError, match="R1"):
        load_rig(_write(tmp_path / "rig2.yaml"), rectified=True)


def test_rectify_points_convention():
    """x_rect = R1 x_cam: raw projections, rectified point-wise, equal the rectified projection."""
    rig = make_rig(image_size=SIZE, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T)
    rng = np.random.default_rng(3)
    X = rng.uniform([-0.2, -0.15, 0.5], [0.2, 0.15, 1.2], (20, 3))
    left_raw, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K1, D1)
    rvec, _ = cv2.Rodrigues(R)
    right_raw, _ = cv2.projectPoints(X, rvec, T, K2, D2)
    # independent reference: rectified image of the point rotated by R1 (left) / R2 R (right)
    def proj(P, Xr):
        h = np.hstack([Xr, np.ones((len(Xr), 1))]) @ P.T
        return h[:, :2] / h[:, 2:]

    ref_l = proj(rig.P1, X @ rig.R1.T)
    ref_r = proj(rig.P2, X @ rig.R1.T)
    got_l = rig.rectify_points(left_raw.reshape(-1, 2), "left")
    got_r = rig.rectify_points(right_raw.reshape(-1, 2), "right")
    np.testing.assert_allclose(got_l, ref_l, atol=1e-6)
    np.testing.assert_allclose(got_r, ref_r, atol=1e-6)
    # same row in both images
    np.testing.assert_allclose(got_l[:, 1], got_r[:, 1], atol=1e-6)
    # swapping the sides breaks it
    assert np.abs(rig.rectify_points(left_raw.reshape(-1, 2), "right") - ref_l).max() > 1.0
    # and R1 transposed would not give the rectified projection
    assert np.abs(proj(rig.P1, X @ rig.R1) - ref_l).max() > 1.0


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("K1:", "Kx:"), "missing K1"),
        (lambda t: t.replace("image_width: 752", "image_width: -5"), "image_width"),
        (lambda t: t.replace("T: !!opencv-matrix\n   rows: 3", "T: !!opencv-matrix\n   rows: 3"), None),
        (lambda t: "image_width: [1, 2\n", "not readable"),
    ],
)
def test_damaged_rig_names_file_and_key(tmp_path, edit, message):
    p = _write(tmp_path / "rig.yaml")
    p.write_text(edit(p.read_text()))
    if message is None:
        load_rig(p)  # untouched
        return
    with pytest.raises(ValueError) as e:
        load_rig(p)
    text = str(e.value)
    assert str(p) in text and message in text and "\n" not in text


def test_bad_shapes_and_values():
    base = dict(image_size=SIZE, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, source="rig.yaml")
    with pytest.raises(ValueError, match=r"rig.yaml: K1 must be a 3x3 matrix, got shape \(2, 3\)"):
        make_rig(**{**base, "K1": K1[:2]})
    with pytest.raises(ValueError, match="rig.yaml: D2 must have 4, 5, 8, 12 or 14"):
        make_rig(**{**base, "D2": np.zeros(3)})
    with pytest.raises(ValueError, match="rig.yaml: R must be a proper rotation"):
        make_rig(**{**base, "R": R * np.array([1, 1, -1])})
    with pytest.raises(ValueError, match="rig.yaml: T must be the baseline in metres"):
        make_rig(**{**base, "T": T * 1000})
    with pytest.raises(ValueError, match="file not found"):
        load_rig("/nonexistent/rig.yaml")
