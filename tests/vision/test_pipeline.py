"""Per-frame pipeline on analytic frames and on rendered sessions (fresh seeds)."""

import csv

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.transforms import invert, rotation_error_deg
from irhandeye.vision.marker import make_marker
from irhandeye.vision.pipeline import MarkerTracker
from irhandeye.vision.rig import make_rig

from .conftest import render_spots

M5 = make_marker([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0], [0.135, 0.105, 0], [0.025, 0.02, 0.03]])
M4 = make_marker(M5.points[:4])
SIZE = (1280, 1024)


def _rig(rectified=False):
    K1 = np.array([[1580.0, 0, 645.0], [0, 1640.0, 508.0], [0, 0, 1]])
    K2 = np.array([[1592.0, 0, 633.0], [0, 1650.0, 515.0], [0, 0, 1]])
    R = Rotation.from_euler("YXZ", [-6.0, 0.3, -0.2], degrees=True).as_matrix().T
    T = -R @ np.array([0.14, 0.002, -0.001])
    D1 = np.array([-0.12, 0.06, 4e-4, -3e-4, 0.0])
    D2 = np.array([-0.10, 0.04, -2e-4, 5e-4, 0.0])
    rig = make_rig(image_size=SIZE, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T)
    if rectified:
        rig = make_rig(image_size=SIZE, K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, R1=rig.R1, P1=rig.P1, P2=rig.P2,
                       rectified=True)
    return rig


def _cam2marker(rng, distance):
    """Camera in front of the marker (+z side), looking at it."""
    R = Rotation.from_euler("xyz", [180 + rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(0, 360)],
                            degrees=True).as_matrix()
    marker2cam = np.eye(4)
    marker2cam[:3, :3] = R
    # centred between the two cameras (baseline 0.14 m along +x)
    marker2cam[:3, 3] = [0.07 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), distance] - R @ M5.points.mean(0)
    return invert(marker2cam)


def _frame(rig, marker, cam2marker, rng, *, keep=None, strays=0, dtype=np.uint8):
    X = marker.points @ invert(cam2marker)[:3, :3].T + invert(cam2marker)[:3, 3]
    if keep is not None:
        X = X[keep]
    if strays:
        centre = invert(cam2marker)[:3, :3] @ marker.points.mean(0) + invert(cam2marker)[:3, 3]
        X = np.vstack([X, centre + rng.uniform(-0.12, 0.12, (strays, 3))])
    if rig.rectified:
        l, r = rig.project_rectified(X)
    else:
        l, r = rig.project_raw(X)
    top = 255.0 if dtype == np.uint8 else 65535.0
    imgs = [render_spots(SIZE[::-1], uv, 1.3, 0.9 * top, background=0.02 * top, noise=0.004 * top, dtype=dtype,
                         rng=rng) for uv in (l, r)]
    return imgs


@pytest.mark.parametrize("rectified, dtype, marker", [(False, np.uint8, M5), (True, np.uint16, M4)])
def test_pose_from_analytic_frames(rectified, dtype, marker):
    rig = _rig(rectified)
    tracker = MarkerTracker(rig, marker)
    rng = np.random.default_rng(11)
    for distance in (0.5, 0.8, 1.2):
        truth = _cam2marker(rng, distance)
        left, right = _frame(rig, marker, truth, rng, strays=2, dtype=dtype)
        res = tracker.process(left, right)
        assert res.ok, res.reason
        assert rotation_error_deg(res.cam2marker, truth) < 0.05
        assert np.linalg.norm(res.cam2marker[:3, 3] - truth[:3, 3]) < 0.5e-3
        assert res.residual_m < 1e-3 and res.n_leds == marker.n


def test_convention_swapped_images_or_rectification_fail():
    rig = _rig()
    rng = np.random.default_rng(12)
    truth = _cam2marker(rng, 0.8)
    left, right = _frame(rig, M5, truth, rng)
    assert MarkerTracker(rig, M5).process(left, right).ok
    # left and right swapped: negative disparities, no stereo pairs
    assert not MarkerTracker(rig, M5).process(right, left).ok
    # R1 transposed in the rig: the pose, if any, is not the truth
    bad = make_rig(image_size=SIZE, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2, R=rig.R, T=rig.T, R1=rig.R1.T,
                   P1=rig.P1, P2=rig.P2)
    res = MarkerTracker(bad, M5).process(left, right)
    assert not res.ok or rotation_error_deg(res.cam2marker, truth) > 1.0


def test_no_pose_from_strays_half_marker_or_mirror():
    rig = _rig()
    tracker = MarkerTracker(rig, M5)
    rng = np.random.default_rng(13)
    for _ in range(5):
        truth = _cam2marker(rng, rng.uniform(0.5, 1.2))
        left, right = _frame(rig, M5, truth, rng, keep=[], strays=8)
        assert not tracker.process(left, right).ok
        left, right = _frame(rig, M5, truth, rng, keep=[0, 3], strays=2)
        assert not tracker.process(left, right).ok
        mirror = make_marker(M5.points * [-1, 1, 1])
        left, right = _frame(rig, mirror, truth, rng)
        assert not tracker.process(left, right).ok
    # one hidden LED of five still gives the pose
    left, right = _frame(rig, M5, truth, rng, keep=[0, 1, 2, 4])
    res = tracker.process(left, right)
    assert res.ok and res.n_leds == 4 and rotation_error_deg(res.cam2marker, truth) < 0.1


def test_wrong_images_raise():
    tracker = MarkerTracker(_rig(), M5)
    good = np.zeros(SIZE[::-1], np.uint8)
    with pytest.raises(ValueError, match="expected 1280x1024"):
        tracker.process(np.zeros((582, 752), np.uint8), good)
    with pytest.raises(ValueError, match="single-channel"):
        tracker.process(good, np.zeros((1024, 1280, 3), np.uint8))
    with pytest.raises(ValueError, match="8-bit or 16-bit"):
        tracker.process(good.astype(np.float32), good)


def _visible_counts(session_dir):
    seen = {}
    for r in csv.DictReader(open(session_dir / "truth_blobs.csv")):
        if r["stray"] == "0" and r["visible"] == "1":
            seen.setdefault(float(r["t"]), {0: set(), 1: set()})[int(r["cam"] == "right")].add(int(r["led"]))
    return {t: len(v[0] & v[1]) for t, v in seen.items()}


@pytest.mark.parametrize(
    "args",
    [
        ["--frames", "8", "--seed", "1001", "--distortion", "--strays", "2", "--hidden-prob", "0.3"],
        ["--frames", "8", "--seed", "1002", "--size", "1280x1024", "--distortion", "--toe-in", "6", "--marker", "5",
         "--strays", "3", "--hidden-prob", "0.3", "--bit-depth", "16"],
        ["--frames", "6", "--seed", "1003", "--mode", "continuous", "--rectified", "--marker", "5", "--strays", "1"],
    ],
)
def test_round_trip_render_then_track(tmp_path, args):
    from irhandeye.cli import main
    from irhandeye.formats.truth_csv import read_truth_frames_csv
    from irhandeye.vision.session import load_session
    from irhandeye.vision.track import read_frame_image

    out = tmp_path / "s"
    assert main(["render", str(out), "--force", *args]) == 0
    s = load_session(out)
    t_true, truth = read_truth_frames_csv(out / "truth_frames.csv")
    visible = _visible_counts(out)
    tracker = MarkerTracker(s.rig, s.marker)
    rot, pos, missed = [], [], 0
    for f in s.frames:
        res = tracker.process(read_frame_image(f.left), read_frame_image(f.right))
        T = truth[int(np.argmin(np.abs(t_true - f.t)))]
        if res.ok:
            rot.append(rotation_error_deg(res.cam2marker, T))
            pos.append(np.linalg.norm(res.cam2marker[:3, 3] - T[:3, 3]))
        elif visible.get(f.t, 0) >= max(4, s.marker.n - 1):
            missed += 1
    assert missed == 0
    assert len(rot) >= len(s.frames) // 2
    assert max(rot) < 0.1 and max(pos) < 1e-3  # never a wrong pose


def _fit_case(marker, rng, bad_led=None, bad_px=0.0):
    """Exact rectified observations of the marker, one LED moved by ``bad_px`` in the left image."""
    from irhandeye.vision.pose import project_rectified_frame

    rig = _rig(rectified=True)
    R = Rotation.from_euler("xyz", [185, 10, 40], degrees=True).as_matrix()
    t = np.array([0.05, -0.02, 0.9])
    Y = marker.points @ R.T + t
    O = project_rectified_frame(Y, rig.P1, rig.P2) + rng.normal(0, 0.02, (marker.n, 4))
    if bad_led is not None:
        O[bad_led, 0] += bad_px
    start = np.eye(4)
    start[:3, :3] = Rotation.from_rotvec([0.003, -0.002, 0.001]).as_matrix() @ R
    start[:3, 3] = t + [0.001, 0.0, -0.002]
    return rig, start, O, Y


def _run_fit(marker, rig, start, O, Y, need, backend="compiled"):
    from irhandeye.vision.pose import fit_leds

    n = marker.n
    f = fit_leds(start, marker.points, np.arange(n), np.arange(n), O, Y, np.array(rig.R1, dtype=float), rig.P1,
                 rig.P2, need=need, max_reprojection_px=1.0, max_rms_px=0.5, fit_rms_m=1e-3, backend=backend)
    return f.code, f.cam2marker, f.residual_m, f.rms_px, f.n_leds, f.worst_led, f.worst_px


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_fit_is_refine_pose_and_drops_a_bad_led(backend):
    """The pipeline's fit step against vision.pose.refine_pose and kabsch, called here in
    the order the step documents: refine all LEDs; a bad one dropped, Kabsch, refine the rest."""
    from irhandeye.vision.pose import kabsch, refine_pose

    rng = np.random.default_rng(15)
    rig, start, O, Y = _fit_case(M5, rng)
    code, cam2marker, residual, rms, n_leds, _, _ = _run_fit(M5, rig, start, O, Y, 4, backend)
    ref = refine_pose(start, M5.points, O, rig.P1, rig.P2)
    marker2cam = ref.marker2rect.copy()
    marker2cam[:3] = rig.R1.T @ ref.marker2rect[:3]
    assert code == 0 and n_leds == 5
    np.testing.assert_allclose(cam2marker, invert(marker2cam), atol=1e-12)
    np.testing.assert_allclose(rms, ref.rms_px, rtol=1e-12)
    d = Y - (M5.points @ ref.marker2rect[:3, :3].T + ref.marker2rect[:3, 3])
    np.testing.assert_allclose(residual, np.sqrt((d * d).sum() / 5), rtol=1e-9)
    # LED 2 off by 3 px: dropped, and the pose refitted on the other four
    rig, start, O, Y = _fit_case(M5, rng, bad_led=2, bad_px=3.0)
    code, cam2marker, residual, rms, n_leds, _, _ = _run_fit(M5, rig, start, O, Y, 4, backend)
    keep = [0, 1, 3, 4]
    f = kabsch(M5.points[keep], Y[keep])
    ref = refine_pose(f.transform, M5.points[keep], O[keep], rig.P1, rig.P2)
    marker2cam[:3] = rig.R1.T @ ref.marker2rect[:3]
    assert code == 0 and n_leds == 4
    np.testing.assert_allclose(cam2marker, invert(marker2cam), atol=1e-12)


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_fit_refuses_what_it_cannot_drop(backend):
    from irhandeye.vision.pose import LED_OFF as _LED_OFF, RESIDUAL as _RESIDUAL

    rng = np.random.default_rng(16)
    # a 4-LED marker needs all four: the bad LED is reported, with its error
    rig, start, O, Y = _fit_case(M4, rng, bad_led=1, bad_px=4.0)
    code, _, _, _, _, worst_led, worst_px = _run_fit(M4, rig, start, O, Y, 4, backend)
    assert code == _LED_OFF and worst_led == 1 and 1.0 < worst_px < 4.0
    # triangulated points 5 mm off the model (the images agree): the 3-D residual check
    rig, start, O, Y = _fit_case(M5, rng)
    code, _, residual, _, _, _, _ = _run_fit(M5, rig, start, O, Y + [0.0, 0.0, 0.005], 4, backend)
    assert code == _RESIDUAL and abs(residual - 0.005) < 1e-4


@pytest.mark.parametrize("rectified, marker", [(False, M5), (True, M4)])
def test_warm_up_finds_the_marker_in_its_rendered_frames(rectified, marker):
    # Every kernel runs only on a frame that gives a pose: warm_up must render one the tracker finds,
    # for a toed-in, distorted raw rig and a rectified one, at both bit depths.
    tracker = MarkerTracker(_rig(rectified), marker)
    assert tracker.warm_up() is True


@pytest.mark.parametrize("rectified", [False, True])
def test_16_bit_copies_give_the_poses_of_the_8_bit_frames(rectified):
    """An 8-bit frame pair and its 16-bit copy (x 257): the same pose to 1e-6 (rotation matrix
    entries and metres), LED for LED."""
    rng = np.random.default_rng(31)
    rig = _rig(rectified)
    tracker = MarkerTracker(rig, M5)
    n = 0
    for _ in range(6):
        T = _cam2marker(rng, rng.uniform(0.6, 1.1))
        left, right = _frame(rig, M5, T, rng, strays=2)
        a = tracker.process(left, right)
        b = tracker.process(left.astype(np.uint16) * np.uint16(257), right.astype(np.uint16) * np.uint16(257))
        assert a.ok == b.ok and a.n_leds == b.n_leds
        if a.ok:
            n += 1
            np.testing.assert_allclose(b.cam2marker, a.cam2marker, atol=1e-6, rtol=0)
    assert n >= 5


@pytest.mark.parametrize("rectified", [False, True])
def test_the_numpy_backend_gives_the_poses_of_the_compiled_one(rectified):
    """Blobs, pairs, triangulation, identification and fit in numpy: the same outcome and the
    same pose as the kernels, frame for frame (strays, a hidden LED, 8 and 16 bit)."""
    rng = np.random.default_rng(32)
    rig = _rig(rectified)
    fast = MarkerTracker(rig, M5, backend="compiled")
    slow = MarkerTracker(rig, M5, backend="numpy")
    assert (fast.backend, slow.backend) == ("compiled", "numpy")
    n = 0
    for k in range(8):
        T = _cam2marker(rng, rng.uniform(0.6, 1.1))
        keep = None if k % 3 else [0, 1, 2, 4]
        left, right = _frame(rig, M5, T, rng, keep=keep, strays=k % 4, dtype=np.uint16 if k % 2 else np.uint8)
        a, b = fast.process(left, right), slow.process(left, right)
        assert (a.ok, a.reason, a.n_left, a.n_right, a.n_leds) == (b.ok, b.reason, b.n_left, b.n_right, b.n_leds)
        if a.ok:
            n += 1
            np.testing.assert_allclose(b.cam2marker, a.cam2marker, atol=1e-9, rtol=0)
            assert rotation_error_deg(a.cam2marker, T) < 0.2
    assert n >= 6


class _Warmer:
    def __init__(self):
        self.polls = 0

    def poll(self):
        self.polls += 1
        return 0


def test_auto_runs_numpy_while_the_kernels_compile_then_switches(monkeypatch):
    import irhandeye.vision.pipeline as pipeline

    state = {"cache": "cold", "started": 0}

    def start():
        state["started"] += 1
        return _Warmer()

    monkeypatch.setattr(pipeline, "kernels_cached", lambda: state["cache"])
    monkeypatch.setattr(pipeline, "start_kernel_compilation", start)
    rng = np.random.default_rng(33)
    rig = _rig()
    left, right = _frame(rig, M5, _cam2marker(rng, 0.8), rng)
    tracker = MarkerTracker(rig, M5, backend="auto")
    assert tracker.compiling and state["started"] == 1
    assert tracker.process(left, right).ok and tracker.backend == "numpy"
    state["cache"] = "cached"  # the background process has finished
    for _ in range(16):  # looked at every 16 frames: the kernels are loaded in a thread meanwhile
        tracker.process(left, right)
    assert tracker._choice._loader is not None
    tracker._choice._loader.join(120)
    for _ in range(16):
        assert tracker.process(left, right).ok
    assert tracker.backend == "compiled" and not tracker.compiling
    # cached from the start: compiled, nothing started
    assert MarkerTracker(rig, M5, backend="auto").backend == "compiled" and state["started"] == 1
    # no on-disk cache at all: numpy, nothing started (it could not be kept)
    state["cache"] = "none"
    t = MarkerTracker(rig, M5, backend="auto")
    assert t.backend == "numpy" and not t.compiling and state["started"] == 1
    with pytest.raises(ValueError, match="backend"):
        MarkerTracker(rig, M5, backend="fast")


def test_the_kernels_of_this_install_are_cached_after_a_compiled_frame():
    """kernels_cached reads numba's real index files: a compiled tracker's warm-up fills them."""
    from irhandeye.vision.pipeline import kernels_cached

    MarkerTracker(_rig(), M5, backend="compiled").warm_up()
    assert kernels_cached() == "cached"


def test_a_short_replay_runs_numpy_and_still_warms_the_cache(monkeypatch):
    import irhandeye.vision.pipeline as pipeline
    from irhandeye.vision.pipeline import SHORT_REPLAY_FRAMES, prepare_pipeline

    started = []
    monkeypatch.setattr(pipeline, "start_kernel_compilation", lambda: started.append(1) or _Warmer())
    for cache, want_start in (("cached", 0), ("cold", 1)):
        monkeypatch.setattr(pipeline, "kernels_cached", lambda: cache)
        started.clear()
        t = prepare_pipeline(_rig(), M5, frames=SHORT_REPLAY_FRAMES)
        assert t.backend == "numpy" and len(started) == want_start
    monkeypatch.setattr(pipeline, "kernels_cached", lambda: "cached")
    assert prepare_pipeline(_rig(), M5, frames=SHORT_REPLAY_FRAMES + 1).backend == "compiled"
    assert prepare_pipeline(_rig(), M5).backend == "compiled"  # a live session: length unknown
