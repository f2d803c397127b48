import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.truth_csv import read_truth_frames_csv
from irhandeye.vision import render, scene
from irhandeye.vision.session import load_session

QUIET = dict(read_noise=0.0, shot_gain=0.0, dark_level=0.0, bit_depth=16)


def centroid(img, u, v, r=25):
    """Intensity-weighted centroid of the window of half-size r around (u, v)."""
    x0, y0 = int(round(u)) - r, int(round(v)) - r
    win = np.asarray(img[y0:y0 + 2 * r + 1, x0:x0 + 2 * r + 1], dtype=float)
    ys, xs = np.mgrid[y0:y0 + 2 * r + 1, x0:x0 + 2 * r + 1]
    s = win.sum()
    return np.array([(win * xs).sum() / s, (win * ys).sum() / s])


def pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def facing_pose(distance, rng=None, jitter=0.0):
    """Left camera looking down the marker's -z axis from `distance` above its centre."""
    c = np.asarray(render.default_marker().points).mean(0)
    rv = np.array([np.pi, 0.0, 0.0])
    if rng is not None:
        rv = (Rotation.from_rotvec(rv) * Rotation.from_rotvec(rng.uniform(-jitter, jitter, 3))).as_rotvec()
    return pose(rv, c + [-0.07, 0.0, distance])


def test_spot_integrates_to_energy_and_centroid_is_centre():
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v = rng.uniform(80, 120, 2)
        sx, sy = rng.uniform(0.6, 2.5, 2)
        img = render.render_spots((200, 200), [(u, v, 5000.0, sx, sy)], halo_fraction=0.1, halo_scale=3.5)
        assert img.sum() == pytest.approx(5000.0, rel=1e-4)
        np.testing.assert_allclose(centroid(img, u, v, r=40), [u, v], atol=0.03)  # 8-bit rounding of the halos
        # The peak sits in the pixel whose area holds the centre.
        iy, ix = np.unravel_index(np.argmax(img), img.shape)
        assert (ix, iy) == (int(np.floor(u + 0.5)), int(np.floor(v + 0.5)))


def test_spot_pixel_values_match_analytic_gaussian_integral():
    # One pixel of a unit-sigma Gaussian centred on a pixel centre holds erf(1/(2 sqrt 2))^2 of the energy.
    from math import erf, sqrt

    img = render.render_spots((21, 21), [(10.0, 10.0, 1.0, 1.0, 1.0)])
    assert img[10, 10] == pytest.approx(erf(0.5 / sqrt(2)) ** 2, rel=1e-9)


@pytest.mark.parametrize("distortion", [False, True])
def test_rendered_centroids_match_opencv_projection(distortion):
    rig = render.default_rig(distortion=distortion)
    marker = render.default_marker()
    rng = np.random.default_rng(3)
    cam2marker = facing_pose(0.8, rng, 0.2)
    cfg = render.RenderConfig(**QUIET, led_flux=800.0)
    left, right, blobs = render.render_views(rig, marker.points, cam2marker, rng, config=cfg)
    assert left.dtype == np.uint16 and left.max() < 65535  # unsaturated
    # Independent projection: cv2.projectPoints of the marker points with marker2cam and K1/D1, K2/D2.
    marker2cam = np.linalg.inv(cam2marker)
    rv, _ = cv2.Rodrigues(marker2cam[:3, :3])
    uv_l, _ = cv2.projectPoints(marker.points, rv, marker2cam[:3, 3], rig.K1, rig.D1)
    right2marker = rig_right2left(rig)
    m2r = np.linalg.inv(cam2marker @ right2marker)
    rv2, _ = cv2.Rodrigues(m2r[:3, :3])
    uv_r, _ = cv2.projectPoints(marker.points, rv2, m2r[:3, 3], rig.K2, rig.D2)
    for i in range(marker.n):
        np.testing.assert_allclose(centroid(left, *uv_l[i, 0]), uv_l[i, 0], atol=0.01)
        np.testing.assert_allclose(centroid(right, *uv_r[i, 0]), uv_r[i, 0], atol=0.01)
    rows = {(c, led): (u, v) for c, led, stray, u, v, vis in blobs if not stray}
    np.testing.assert_allclose(rows[(0, 2)], uv_l[2, 0], atol=1e-6)
    np.testing.assert_allclose(rows[(1, 3)], uv_r[3, 0], atol=1e-6)


def rig_right2left(rig):
    T = np.eye(4)
    T[:3, :3] = rig.R.T
    T[:3, 3] = -rig.R.T @ rig.T
    return T


def test_swapping_left_and_right_does_not_match():
    # Convention: the left image is the view through K1/D1 of the camera frame itself.
    rig = render.default_rig(distortion=True)
    marker = render.default_marker()
    cam2marker = facing_pose(0.7)
    cfg = render.RenderConfig(**QUIET, led_flux=800.0)
    left, right, _ = render.render_views(rig, marker.points, cam2marker, np.random.default_rng(0), config=cfg)
    marker2cam = np.linalg.inv(cam2marker)
    rv, _ = cv2.Rodrigues(marker2cam[:3, :3])
    uv_l, _ = cv2.projectPoints(marker.points, rv, marker2cam[:3, 3], rig.K1, rig.D1)
    c_left = np.array([centroid(left, *p) for p in uv_l[:, 0]])
    np.testing.assert_allclose(c_left, uv_l[:, 0], atol=0.01)
    # The right image has no spot where the left camera's projection falls (the baseline is 14 cm).
    win = [np.asarray(right, float)[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].max() for u, v in uv_l[:, 0]]
    assert max(win) < 0.01 * left.max()
    # Rendering with the cameras swapped (R, T inverted, K/D exchanged) puts the spots elsewhere.
    from irhandeye.vision.rig import make_rig

    swapped = make_rig(image_size=rig.image_size, K1=rig.K2, D1=rig.D2, K2=rig.K1, D2=rig.D1, R=rig.R.T,
                       T=-rig.R.T @ rig.T)
    left_s, _, _ = render.render_views(swapped, marker.points, cam2marker, np.random.default_rng(0), config=cfg)
    c_swapped = np.array([centroid(left_s, *p, r=6) if left_s[int(p[1]), int(p[0])] > 0 else [np.inf] * 2
                          for p in uv_l[:, 0]])
    assert not np.allclose(c_swapped, uv_l[:, 0], atol=1.0)


def test_rectified_views_share_rows_and_match_undistort_points():
    rig = render.default_rig(distortion=True, toe_in_deg=6.0)
    marker = render.default_marker()
    cam2marker = facing_pose(0.9, np.random.default_rng(5), 0.15)
    cfg = render.RenderConfig(**QUIET, led_flux=800.0)
    left, right, _ = render.render_views(rig, marker.points, cam2marker, np.random.default_rng(1), config=cfg,
                                         rectified=True)
    marker2cam = np.linalg.inv(cam2marker)
    rv, _ = cv2.Rodrigues(marker2cam[:3, :3])
    raw_l, _ = cv2.projectPoints(marker.points, rv, marker2cam[:3, 3], rig.K1, rig.D1)
    m2r = np.linalg.inv(cam2marker @ rig_right2left(rig))
    rv2, _ = cv2.Rodrigues(m2r[:3, :3])
    raw_r, _ = cv2.projectPoints(marker.points, rv2, m2r[:3, 3], rig.K2, rig.D2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rect_l = cv2.undistortPoints(raw_l, rig.K1, rig.D1, R=rig.R1, P=rig.P1, criteria=crit)[:, 0]
    rect_r = cv2.undistortPoints(raw_r, rig.K2, rig.D2, R=rig.R2, P=rig.P2, criteria=crit)[:, 0]
    cl = np.array([centroid(left, *p) for p in rect_l])
    cr = np.array([centroid(right, *p) for p in rect_r])
    np.testing.assert_allclose(cl, rect_l, atol=0.01)
    np.testing.assert_allclose(cr, rect_r, atol=0.01)
    np.testing.assert_allclose(cl[:, 1], cr[:, 1], atol=0.02)  # same rows
    assert np.all(cl[:, 0] - cr[:, 0] > 20)  # positive disparity


def test_brightness_and_size_follow_distance_and_near_spots_saturate():
    rig = render.default_rig()
    marker = render.default_marker()
    near, _, _ = render.render_views(rig, marker.points, facing_pose(0.5), np.random.default_rng(0))
    far, _, _ = render.render_views(rig, marker.points, facing_pose(1.2), np.random.default_rng(0))
    assert near.dtype == np.uint8
    assert (near == 255).sum() > 0 and far.max() < 255
    assert np.median(far) == 2  # the dark level
    # Energy above background falls about as 1/z^2 (0.5 m -> 1.2 m: x 5.76) and the spot shrinks.
    cfg = render.RenderConfig(**QUIET, halo_fraction=0.0)
    n16, _, _ = render.render_views(rig, marker.points, facing_pose(0.5), np.random.default_rng(0), config=cfg)
    f16, _, _ = render.render_views(rig, marker.points, facing_pose(1.2), np.random.default_rng(0), config=cfg)
    ratio = n16.astype(float).sum() / f16.astype(float).sum()
    assert 5.0 < ratio < 6.8
    assert (n16 > 0.1 * n16.max()).sum() > 3 * (f16 > 0.1 * f16.max()).sum()


def small_session(tmp_path, seed=7, n=4, **kw):
    rig = render.default_rig(320, 240, distortion=True)
    marker = render.default_marker()
    X, M = scene.default_cam2gripper(), scene.default_marker2base()
    path = scene.stopgo_path(np.random.default_rng(seed), rig, marker.points, X, M, n)
    cfg = render.RenderConfig(strays=2, hidden_prob=0.5)
    return render.render_session(tmp_path, rig=rig, marker=marker, cam2gripper=X, marker2base=M,
                                 gripper2base_path=path.gripper2base, t=path.t, seed=seed, config=cfg, **kw), X, M


def digest(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_images(tmp_path):
    a, _, _ = small_session(tmp_path / "a")
    b, _, _ = small_session(tmp_path / "b")
    c, _, _ = small_session(tmp_path / "c", seed=8)
    da, db, dc = digest(a), digest(b), digest(c)
    assert len(da) > 8 and da == db
    assert da["frames/000000_left.png"] != dc["frames/000000_left.png"]


def test_session_loads_and_truth_is_consistent(tmp_path):
    out, X, M = small_session(tmp_path / "s", n=5)
    s = load_session(out)
    assert len(s.frames) == 5 and not s.rectified
    np.testing.assert_allclose(s.truth["cam2gripper"], X, atol=1e-15)
    img = cv2.imread(str(s.frames[0].left), cv2.IMREAD_UNCHANGED)
    assert img.shape == (240, 320) and img.dtype == np.uint8
    # Independent chain from the written files: cam2marker = inv(marker2base) @ gripper2base @ cam2gripper.
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    Xf, Mf = np.array(truth["cam2gripper"]), np.array(truth["marker2base"])
    robot = np.loadtxt(out / "robot.csv", delimiter=",", skiprows=1)
    frames = np.loadtxt(out / "truth_frames.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(robot[:, 0], frames[:, 0])
    for r, f in zip(robot, frames):
        Q = pose(r[4:7], r[1:4])
        P = pose(f[4:7], f[1:4])
        np.testing.assert_allclose(np.linalg.inv(Mf) @ Q @ Xf, P, atol=1e-9)
        wrong = np.linalg.inv(Mf) @ Q @ np.linalg.inv(Xf)  # the swapped convention
        assert not np.allclose(wrong, P, atol=1e-3)


def test_hidden_leds_and_strays_are_recorded(tmp_path):
    out, _, _ = small_session(tmp_path / "s", n=6)
    rows = list(np.genfromtxt(out / "truth_blobs.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"))
    leds = [r for r in rows if r["stray"] == 0]
    strays = [r for r in rows if r["stray"] == 1]
    assert strays and any(r["visible"] == 1 for r in strays)
    hidden = [r for r in leds if r["visible"] == 0]
    assert hidden  # hidden_prob 0.5 over 6 frames
    # A hidden LED leaves no spot at its true centre.
    r = hidden[0]
    k = int(np.flatnonzero(np.unique([x["t"] for x in rows]) == r["t"])[0])
    img = cv2.imread(str(out / f"frames/{k:06d}_{r['cam']}.png"), cv2.IMREAD_UNCHANGED)
    u, v = int(round(r["u"])), int(round(r["v"]))
    assert img[v - 1:v + 2, u - 1:u + 2].max() < 20
    vis = next(x for x in leds if x["visible"] == 1 and x["t"] == r["t"] and x["cam"] == r["cam"])
    u, v = int(round(vis["u"])), int(round(vis["v"]))
    assert img[v - 1:v + 2, u - 1:u + 2].max() > 50


def test_rectified_session_writes_rectification(tmp_path):
    rig = render.default_rig(320, 240, distortion=True)
    marker = render.default_marker(5)
    X, M = scene.default_cam2gripper(), scene.default_marker2base()
    path = scene.stopgo_path(np.random.default_rng(1), rig, marker.points, X, M, 3, rectified=True)
    out = render.render_session(tmp_path / "r", rig=rig, marker=marker, cam2gripper=X, marker2base=M,
                                gripper2base_path=path.gripper2base, t=path.t, rectified=True, seed=1)
    s = load_session(out)
    assert s.rectified and s.marker.n == 5
    np.testing.assert_allclose(s.rig.P2, rig.P2, rtol=1e-12)
    np.testing.assert_allclose(s.rig.R1, rig.R1, atol=1e-14)


def test_robot_noise_only_touches_robot_csv(tmp_path):
    a, _, _ = small_session(tmp_path / "a")
    b, _, _ = small_session(tmp_path / "b", robot_noise_mm=0.5, robot_noise_deg=0.05)
    ra = np.loadtxt(a / "robot.csv", delimiter=",", skiprows=1)
    rb = np.loadtxt(b / "robot.csv", delimiter=",", skiprows=1)
    d = np.linalg.norm(ra[:, 1:4] - rb[:, 1:4], axis=1)
    assert 1e-5 < d.mean() < 3e-3
    assert (a / "truth_frames.csv").read_bytes() == (b / "truth_frames.csv").read_bytes()
    assert (a / "frames/000001_left.png").read_bytes() == (b / "frames/000001_left.png").read_bytes()


FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"


@pytest.mark.parametrize("name", ["stopgo-raw", "continuous-rectified", "approach-35"])
def test_committed_fixtures_load_and_match_their_checksums(name):
    root = FIXTURES / name
    sums = {}
    for line in (FIXTURES / "SHA256SUMS").read_text().splitlines():
        digest_hex, rel = line.split(maxsplit=1)
        sums[rel] = digest_hex
    files = [p for p in sorted(root.rglob("*")) if p.is_file()]
    assert files and all(hashlib.sha256(p.read_bytes()).hexdigest() == sums[p.relative_to(FIXTURES).as_posix()]
                         for p in files)
    assert sum(1 for rel in sums if rel.startswith(name + "/")) == len(files)
    s = load_session(root)
    assert s.rectified == (name == "continuous-rectified")
    t, P = read_truth_frames_csv(root / "truth_frames.csv")
    assert len(t) == len(s.frames)
    d = np.linalg.norm(P[:, :3, 3] - s.marker.points.mean(0), axis=1)
    assert d.min() > 0.49 and d.max() < 1.21
    if name == "approach-35":     # the middle of the stereo pair comes closer at every station
        middle = P[:, :3, :3] @ (0.5 * -s.rig.R.T @ np.ravel(s.rig.T)) + P[:, :3, 3]
        assert len(t) == 35 and np.all(np.diff(np.linalg.norm(middle - s.marker.points.mean(0), axis=1)) < 0)


def test_written_images_agree_with_truth_blobs(tmp_path):
    # The centroid of each visible, isolated LED spot in the 8-bit PNGs (noise, halo and all)
    # lands on the centre that truth_blobs.csv gives for it.
    rig = render.default_rig(distortion=True)
    marker = render.default_marker()
    X, M = scene.default_cam2gripper(), scene.default_marker2base()
    path = scene.stopgo_path(np.random.default_rng(4), rig, marker.points, X, M, 4)
    out = render.render_session(tmp_path / "s", rig=rig, marker=marker, cam2gripper=X, marker2base=M,
                                gripper2base_path=path.gripper2base, t=path.t, seed=4)
    rows = np.genfromtxt(out / "truth_blobs.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    times = np.unique(rows["t"])
    errors = []
    for r in rows:
        k = int(np.flatnonzero(times == r["t"])[0])
        img = cv2.imread(str(out / f"frames/{k:06d}_{r['cam']}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        u, v = r["u"], r["v"]
        win = img[int(round(v)) - 12:int(round(v)) + 13, int(round(u)) - 12:int(round(u)) + 13]
        assert r["visible"] == 1 and win.max() > 30
        if win.max() < 255:
            errors.append(np.linalg.norm(centroid(img - 2.0, u, v, r=12) - [u, v]))
    assert len(errors) >= 12
    assert np.median(errors) < 0.05


def test_disk_spot_is_an_ellipse_centred_on_its_centre():
    """A disk spot (render --spot): its energy, its centroid at the given centre, and the second
    moments of a uniform ellipse ``c + S q, |q| <= 1`` (``S S^T / 4``) plus the edge blur."""
    from scipy.spatial.transform import Rotation

    c = np.array([40.3, 37.8])
    rot = Rotation.from_euler("z", 30.0, degrees=True).as_matrix()[:2, :2]
    S = rot @ np.diag([6.0, 3.0])
    img = np.zeros((80, 80))
    render._render_disks(img, [(c[0], c[1], 5000.0, S)], 0.3, supersample=9)
    assert img.sum() == pytest.approx(5000.0, rel=1e-12)
    ys, xs = np.mgrid[:80, :80]
    m = np.array([(img * xs).sum(), (img * ys).sum()]) / img.sum()
    np.testing.assert_allclose(m, c, atol=2e-3)  # point-symmetric: the centroid is the centre (to the supersampling)
    d = np.stack([xs - m[0], ys - m[1]])
    cov = np.einsum("iyx,jyx,yx->ij", d, d, img) / img.sum()
    # a uniform ellipse S S^T / 4, the blurred edge and the pixel (1/12) widen it a little
    np.testing.assert_allclose(cov, S @ S.T / 4 + np.eye(2) * (0.3 ** 2 + 1 / 12), rtol=0.03, atol=0.05)


def test_oblique_disk_is_shortened_along_the_led_axis():
    model = render.SPOT_MODELS["oblique"]
    S = render._disk_shape(model, (900.0, 900.0), 1.0, 0.5, (0.0, 3.0))  # axis seen along image y
    np.testing.assert_allclose(np.abs(S), np.diag([900 * model.radius_m, 450 * model.radius_m]), atol=1e-12)
    round_ = render._disk_shape(render.SPOT_MODELS["disk-halo"], (900.0, 960.0), 2.0, 0.5, (0.0, 3.0))
    np.testing.assert_allclose(round_, np.diag([450 * 0.0025, 480 * 0.0025]))


def test_spot_models_saturate_and_keep_the_truth(tmp_path):
    """Every spot model renders the LEDs where truth_blobs.csv says (the centroid of each
    noise-free spot is its true centre), and the disk models' near spots saturate."""
    rig = render.default_rig()
    cam2marker = np.eye(4)
    cam2marker[:3, :3] = Rotation.from_euler("xyz", [200.0, 15.0, 0.0], degrees=True).as_matrix()
    cam2marker[:3, 3] = -0.7 * cam2marker[:3, 2]
    for name in render.SPOT_MODELS:
        cfg = render.RenderConfig(spot=name, read_noise=0.0, shot_gain=0.0, dark_level=0.0)
        # one LED at a time (the neighbours' halos overlap: that is the point of some models)
        left, _, blobs = render.render_views(rig, np.zeros((1, 3)), cam2marker, np.random.default_rng(0), config=cfg)
        if name in ("disk-halo", "oblique", "crowded", "glare"):
            assert left.max() == 255, name
        (u, v), = [(u, v) for cam, _, _, u, v, vis in blobs if cam == 0 and vis]
        x0, y0 = int(round(u)) - 70, int(round(v)) - 70
        win = left[y0:y0 + 141, x0:x0 + 141].astype(float)
        yy, xx = np.mgrid[y0:y0 + 141, x0:x0 + 141]
        np.testing.assert_allclose([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()], [u, v], atol=0.03)  # 8-bit rounding of the halos
    with pytest.raises(HandeyeError, match="spot"):
        render.RenderConfig(spot="star")
