"""Per-frame vision pipeline: pairs per second and accuracy, against the naive OpenCV route.

Renders sessions with ``handeye render`` (752x582 and 1280x1024, raw views with
lens distortion, toe-in, strays), decodes every PNG once, then times on the
same in-memory frames, single thread (``cv2.setNumThreads(1)``, one BLAS thread),
frame by frame in turn through every route, best of ``--repeats`` per frame:

* ``pipeline``  : ``vision.pipeline.MarkerTracker.process`` (blobs on the raw
  image, centres rectified with ``cv2.undistortPoints``, stereo rows,
  closed-form triangulation, identification, Kabsch + 2-view Gauss-Newton;
  blobs, the identification search and the refinement are numba kernels,
  compiled or loaded from the cache by a first call before the timing);
* ``remap+ours``: ``cv2.remap`` both images, then the same blob detector and
  the rest of the pipeline on the rectified images (the alternative to
  rectifying the centres point-wise);
* ``naive``     : ``cv2.remap`` both images, ``cv2.SimpleBlobDetector``,
  stereo rows, ``cv2.triangulatePoints``, the same identification, Kabsch
  (``naive`` with thresholds tuned for speed, ``naive-default`` with OpenCV's
  default threshold ladder).

Accuracy is against the renderer's per-frame truth (``truth_frames.csv``):
rotation error (degrees) and error of the camera position in the marker frame
(mm), over frames where a route reports a pose; and the blob-centre error of
our detector against ``truth_blobs.csv`` (unoccluded LEDs).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vision.py [--frames 30] [--repeats 5]

``--sweep`` instead checks the acceptance figures on sessions the pipeline was
not tuned on (fresh seeds; other rigs, 1280x1024 with distortion and toe-in,
the 5-LED non-coplanar marker, strays, hidden LEDs, 8/16-bit, rectified):
the share of frames with >= 4 LEDs visible in both views where the marker is
found, the pose error p95 and max at 0.5-1.2 m, wrong poses (> 1 deg or > 10 mm:
a wrong identification, not noise), and
poses reported on frames of 10 strays only, of half the marker, and of its
mirror image (all must be zero).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vision.py --sweep [--frames 60]

The speed comparison also prints the end-to-end rate of ``track_session``
(read, decode, track) on the 1280x1024 session with 1 decoding thread and
with all cores (``--jobs``), and their ratio, in the same run; and the
pipeline's own rate on both backends (``numpy`` and ``compiled``).

``--accuracy`` compares the pipeline's cam2marker with a plain reference
(threshold, connected components, intensity centroid of the part above 25 %
of each blob's peak over its local background, correspondences from
``truth_blobs.csv``, the pose refined through the lens model with
``cv2.projectPoints`` in both images) on rendered 1280x1024 sessions.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vision.py --accuracy [--frames 40]

``--first-run`` times ``handeye replay fixtures/stopgo-raw`` as on a fresh
install (an empty numba cache in a temporary directory): the first run
tracks on numpy while the kernels compile in the background; then the time
until they are cached, a second run (still numpy: 50 frames) and one with
``--backend compiled`` (kernels loaded from the cache); the three summaries must agree.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vision.py --first-run
"""

from __future__ import annotations

import argparse
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import sys  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import csv  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from irhandeye.calib.transforms import invert, rotation_error_deg  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from irhandeye.vision.blobs import detect_blobs, frame_levels  # noqa: E402
from irhandeye.vision.identify import identify  # noqa: E402
from irhandeye.vision.pipeline import MarkerTracker  # noqa: E402
from irhandeye.vision.pose import kabsch  # noqa: E402
from irhandeye.vision.rig import make_rig  # noqa: E402
from irhandeye.vision.session import load_session  # noqa: E402
from irhandeye.vision.stereo import disparity_range, plausible_pairs  # noqa: E402
from irhandeye.vision.track import read_frame_image  # noqa: E402
from tests.centre_oracle import component_centroids  # noqa: E402


def render(out: Path, size: str, frames: int, seed: int, extra=()) -> Path:
    from irhandeye.cli import main

    args = ["render", str(out), "--frames", str(frames), "--size", size, "--distortion", "--seed", str(seed),
            "--strays", "2", "--force", *extra]
    if main(args) != 0:
        raise SystemExit(f"render failed: {args}")
    return out


def match_stereo(L, R, baseline_px):
    """The naive route's stereo matching: the plausible pairs (``vision.stereo``), made one to
    one by ``scipy.optimize.linear_sum_assignment`` on the row difference where a blob has
    more than one partner. Returns (left indices, right indices)."""
    from scipy.optimize import linear_sum_assignment

    if len(L) == 0 or len(R) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    lo, hi = disparity_range(baseline_px)
    il, ir = plausible_pairs(L, R, lo, hi, 2.0, backend="numpy")
    if len(il) == 0 or (len(np.unique(il)) == len(il) and len(np.unique(ir)) == len(ir)):
        return il, ir
    cost = np.full((len(L), len(R)), 1e6)
    cost[il, ir] = np.abs(L[il, 1] - R[ir, 1])
    ra, ca = linear_sum_assignment(cost)
    sel = cost[ra, ca] < 1e6
    return ra[sel], ca[sel]


class Naive:
    """cv2.remap both images, cv2.SimpleBlobDetector, cv2.triangulatePoints, Kabsch.

    ``thresholds="tuned"``: 20..250 DN in steps of 20 (12 binarisations, fast);
    ``"default"``: OpenCV's default 50..220 in steps of 10 (17 binarisations).
    Both with the colour set to bright blobs and the shape filters off (the
    defaults would drop small far LEDs).
    """

    def __init__(self, rig, marker, thresholds: str = "tuned"):
        self.rig, self.marker = rig, marker
        w, h = rig.image_size
        self.maps = [cv2.initUndistortRectifyMap(K, D, R, P, (w, h), cv2.CV_16SC2)
                     for K, D, R, P in ((rig.K1, rig.D1, rig.R1, rig.P1), (rig.K2, rig.D2, rig.R2, rig.P2))]
        p = cv2.SimpleBlobDetector_Params()
        p.filterByColor, p.blobColor = True, 255
        if thresholds == "tuned":
            p.minThreshold, p.maxThreshold, p.thresholdStep = 20, 250, 20
        p.minRepeatability = 2
        p.filterByArea, p.minArea, p.maxArea = True, 3, 5000
        p.filterByCircularity = p.filterByConvexity = p.filterByInertia = False
        p.minDistBetweenBlobs = 3
        self.det = cv2.SimpleBlobDetector_create(p)
        self.baseline_px = float(rig.P1[0, 3] - rig.P2[0, 3])

    def rectify(self, left, right):
        return [cv2.remap(img, m1, m2, cv2.INTER_LINEAR) for img, (m1, m2) in zip((left, right), self.maps)]

    def process(self, left, right):
        rl, rr = self.rectify(left, right)
        pts = []
        for img in (rl, rr):
            if img.dtype != np.uint8:
                img = (img >> 8).astype(np.uint8)
            kp = self.det.detect(img)
            pts.append(np.array([k.pt for k in kp], dtype=np.float64).reshape(-1, 2))
        L, R = pts
        sl, sr = match_stereo(L, R, self.baseline_px)
        if len(sl) < 3:
            return None
        Xh = cv2.triangulatePoints(self.rig.P1, self.rig.P2, L[sl].T, R[sr].T)
        Xc = (Xh[:3] / Xh[3]).T @ self.rig.R1
        ident = identify(Xc, self.marker, left_index=sl, right_index=sr)
        if not ident.ok:
            return None
        f = kabsch(self.marker.points[ident.model_index], Xc[ident.point_index])
        return invert(f.transform)


class RemapOurs:
    """cv2.remap both images, then our detector and the rest of the pipeline on rectified images."""

    def __init__(self, rig, marker):
        self.naive = Naive(rig, marker)
        rect_rig = make_rig(image_size=rig.image_size, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2, R=rig.R,
                            T=rig.T, R1=rig.R1, P1=rig.P1, P2=rig.P2, rectified=True)
        self.tracker = MarkerTracker(rect_rig, marker)

    def process(self, left, right):
        rl, rr = self.naive.rectify(left, right)
        r = self.tracker.process(rl, rr)
        return r.cam2marker if r.ok else None


def load_frames(session):
    imgs = [(read_frame_image(f.left), read_frame_image(f.right)) for f in session.frames]
    data = np.loadtxt(session.path / "truth_frames.csv", delimiter=",", skiprows=1, ndmin=2)
    from irhandeye.calib.transforms import pose_vector_to_matrix

    truth = pose_vector_to_matrix(data[:, 1:7])
    return imgs, truth


def time_routes(routes, imgs, repeats):
    """Per-frame times of every route, interleaved frame by frame, best of ``repeats``.

    The machine is shared: timing one route after the other lets the load
    change in between. Here each frame is run through every route in turn, and
    each (route, frame) keeps its fastest run (``timeit``'s rule), so all
    routes see the same conditions. Returns {name: (seconds per pair, outputs)}.
    """
    best = {name: np.full(len(imgs), np.inf) for name in routes}
    outs = {name: [None] * len(imgs) for name in routes}
    for _ in range(repeats):
        for i, (left, right) in enumerate(imgs):
            for name, fn in routes.items():
                t0 = time.perf_counter()
                res = fn(left, right)
                dt = time.perf_counter() - t0
                if dt < best[name][i]:
                    best[name][i] = dt
                outs[name][i] = res
    return {name: (float(best[name].mean()), outs[name]) for name in routes}


def accuracy(poses, truth):
    ok = [i for i, p in enumerate(poses) if p is not None]
    if not ok:
        return len(ok), np.nan, np.nan, np.nan, np.nan
    rot = np.array([rotation_error_deg(poses[i], truth[i]) for i in ok])
    tra = np.array([np.linalg.norm(poses[i][:3, 3] - truth[i][:3, 3]) * 1e3 for i in ok])
    return len(ok), np.median(rot), np.percentile(rot, 95), np.median(tra), np.percentile(tra, 95)


def centre_errors(session, imgs):
    rows = list(csv.DictReader(open(session.path / "truth_blobs.csv")))
    by = {}
    for r in rows:
        if r["stray"] == "0" and r["visible"] == "1":
            by.setdefault((float(r["t"]), int(r["cam"] == "right")), []).append((float(r["u"]), float(r["v"])))
    errs = []
    for f, (left, right) in zip(session.frames, imgs):
        for cam, img in ((0, left), (1, right)):
            true = np.array(by.get((f.t, cam), []))
            b = detect_blobs(img)
            if len(true) and len(b):
                d = np.linalg.norm(true[:, None] - b.centers[None], axis=2).min(1)
                errs.extend(d[d < 1.0])
    return np.array(errs)


SWEEP = (
    ("752x582 raw 4-LED 8-bit", ["--size", "752x582", "--distortion", "--strays", "3", "--hidden-prob", "0.25"]),
    ("1280x1024 raw toe-in 6 5-LED 16-bit", ["--size", "1280x1024", "--distortion", "--toe-in", "6", "--marker", "5",
                                             "--strays", "3", "--hidden-prob", "0.25", "--bit-depth", "16"]),
    ("752x582 rectified continuous 5-LED", ["--mode", "continuous", "--rectified", "--marker", "5", "--strays", "2",
                                            "--hidden-prob", "0.25"]),
    ("1280x1024 rectified 4-LED b=0.10 noisy", ["--size", "1280x1024", "--rectified", "--baseline", "0.10",
                                                "--strays", "2", "--read-noise", "1.5", "--hidden-prob", "0.25"]),
    ("752x582 approach raw 5-LED 16-bit", ["--mode", "approach", "--distortion", "--marker", "5", "--strays", "2",
                                           "--bit-depth", "16"]),
)


def _visible_both(session):
    seen = {}
    for r in csv.DictReader(open(session.path / "truth_blobs.csv")):
        if r["stray"] == "0" and r["visible"] == "1":
            seen.setdefault(float(r["t"]), [set(), set()])[int(r["cam"] == "right")].add(int(r["led"]))
    return {t: len(a & b) for t, (a, b) in seen.items()}


def sweep(root: Path, frames: int) -> int:
    from irhandeye.vision.marker import make_marker
    from irhandeye.vision.render import RenderConfig, render_views

    print(f"acceptance sweep: {len(SWEEP)} sessions x {frames} frames, fresh seeds")
    print(f"  {'session':40s} {'eligible':>8s} {'found':>13s}  at 0.5-1.2 m: rot p95 / max, pos p95 / max"
          f"   {'wrong':>5s} {'poses on strays/half/mirror':>28s}")
    tot_el = tot_found = tot_wrong = tot_adv = 0
    all_rot, all_pos = [], []
    for k, (name, extra) in enumerate(SWEEP):
        out = render(root / f"sweep{k}", extra[extra.index("--size") + 1] if "--size" in extra else "752x582",
                     frames, 7000 + k, [a for i, a in enumerate(extra)
                                        if not (a == "--size" or (i and extra[i - 1] == "--size"))])
        s = load_session(out)
        imgs, truth = load_frames(s)
        vis = _visible_both(s)
        tracker = MarkerTracker(s.rig, s.marker)
        el = found = wrong = 0
        rot, pos = [], []
        for f, (left, right), T in zip(s.frames, imgs, truth):
            r = tracker.process(left, right)
            eligible = vis.get(f.t, 0) >= 4
            el += eligible
            if r.ok:
                found += eligible
                er = rotation_error_deg(r.cam2marker, T)
                ep = np.linalg.norm(r.cam2marker[:3, 3] - T[:3, 3]) * 1e3
                wrong += er > 1.0 or ep > 10.0
                if 0.5 <= np.linalg.norm(T[:3, 3]) <= 1.2:
                    rot.append(er)
                    pos.append(ep)
        # adversarial frames at the session's true poses: strays only, half the marker, its mirror
        rng = np.random.default_rng(100 + k)
        cfg = RenderConfig(bit_depth=16 if imgs[0][0].dtype == np.uint16 else 8)
        adv = 0
        pts = s.marker.points
        for T in truth[: min(len(truth), 20)]:
            centre = pts.mean(0)
            strays = centre + rng.uniform(-0.12, 0.12, (10, 3)) * [1, 1, 0.3]
            half = pts[rng.choice(len(pts), len(pts) // 2, replace=False)]
            mirror = make_marker(pts * [-1, 1, 1]).points
            for layout in (strays, half, mirror):
                left, right, _ = render_views(s.rig, layout, T, rng, config=cfg, rectified=s.rectified)
                adv += tracker.process(left, right).ok
        rot_p = np.percentile(rot, 95) if rot else np.nan
        pos_p = np.percentile(pos, 95) if pos else np.nan
        print(f"  {name:40s} {el:8d} {found:4d} ({100.0 * found / max(el, 1):5.1f}%)  {rot_p:7.4f} / "
              f"{max(rot, default=np.nan):6.4f} deg, {pos_p:5.3f} / {max(pos, default=np.nan):5.3f} mm "
              f"{wrong:5d} {adv:14d} of {3 * min(len(truth), 20)}")
        tot_el += el
        tot_found += found
        tot_wrong += wrong
        tot_adv += adv
        all_rot += rot
        all_pos += pos
    print(f"  {'all':40s} {tot_el:8d} {tot_found:4d} ({100.0 * tot_found / max(tot_el, 1):5.1f}%)  "
          f"{np.percentile(all_rot, 95):7.4f} / {max(all_rot):6.4f} deg, {np.percentile(all_pos, 95):5.3f} / "
          f"{max(all_pos):5.3f} mm {tot_wrong:5d} {tot_adv:14d}")
    return 0


def end_to_end(session, tracker, jobs_list, repeats):
    """Frames per second of ``track_session`` (read, decode, track) per number of decoding
    threads, interleaved, best of ``repeats``."""
    from irhandeye.vision.track import track_session

    best = {j: np.inf for j in jobs_list}
    for _ in range(repeats):
        for j in jobs_list:
            t0 = time.perf_counter()
            track_session(session, tracker=tracker, jobs=j, warn=lambda _: None)
            best[j] = min(best[j], time.perf_counter() - t0)
    return {j: len(session.frames) / best[j] for j in jobs_list}


def first_run(root: Path) -> int:
    """``handeye replay fixtures/stopgo-raw`` on an empty numba cache, then after the background
    compilation, as on a fresh install."""
    import fcntl
    import subprocess
    import sys

    here = Path(__file__).resolve().parent.parent
    cache = root / "numba-cache"
    cache.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "irhandeye", "replay", str(here / "fixtures" / "stopgo-raw"), "--out",
           str(root / "r.json")]
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; empty NUMBA_CACHE_DIR")
    t0 = time.perf_counter()
    one = subprocess.run(cmd, env=env, capture_output=True, text=True)
    t_first = time.perf_counter() - t0
    print(f"  first run : {t_first:5.2f} s wall (exit {one.returncode}; numpy backend while the kernels compile)")
    # the background compilation holds a lock in the cache directory until it has finished
    t1 = time.perf_counter()
    locks = []
    while time.perf_counter() - t1 < 600:
        locks = list(cache.rglob("handeye-warm.lock"))
        if locks:
            fd = os.open(locks[0], os.O_WRONLY)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                pass
            finally:
                os.close(fd)
        time.sleep(0.5)
    print(f"  kernels compiled in the background {time.perf_counter() - t0:5.1f} s after the first run started")
    t2 = time.perf_counter()
    two = subprocess.run(cmd, env=env, capture_output=True, text=True)
    print(f"  next run  : {time.perf_counter() - t2:5.2f} s wall (exit {two.returncode}; kernels cached, but a replay "
          f"of <= 200 frames stays on numpy)")
    t3 = time.perf_counter()
    three = subprocess.run(cmd + ["--backend", "compiled"], env=env, capture_output=True, text=True)
    print(f"  --backend compiled: {time.perf_counter() - t3:5.2f} s wall (exit {three.returncode}; kernels loaded "
          f"from the cache)")
    runs = [r.stdout.splitlines()[:-1] for r in (one, two, three)]
    same = runs[0] == runs[1] == runs[2]
    print(f"  same summary from the three runs: {'yes' if same else 'NO'}")
    if not same:
        print(one.stdout, three.stdout)
    return 0 if one.returncode == two.returncode == three.returncode == 0 and same else 1


def plain_centroids(img, fraction=0.25):
    """The plain reference's blob centres: a threshold (6 noise sigmas or 6 intensity quanta),
    connected components (``cv2.connectedComponentsWithStats``), and per component the
    intensity centroid (weights ``I - b``) of the pixels more than ``fraction`` of the peak
    above the local background ``b`` (median of the ring 3 px outside its box). Returns (n, 2)."""
    bg, noise, q = frame_levels(img)
    return component_centroids(img, bg + max(6.0 * noise, 6.0 * q), fraction)


def _truth_blob_table(session):
    by = {}
    for r in csv.DictReader(open(session.path / "truth_blobs.csv")):
        if r["stray"] == "0" and r["visible"] == "1":
            by.setdefault((float(r["t"]), r["cam"]), {})[int(r["led"])] = (float(r["u"]), float(r["v"]))
    return by


def label(centres, true_uv, tol=1.5):  # correspondences from truth_blobs.csv
    """{led: centre} for the LEDs whose true projection has a centre within tol px."""
    out = {}
    for led, uv in true_uv.items():
        if len(centres) == 0:
            continue
        d = np.hypot(*(centres - uv).T)
        i = int(np.argmin(d))
        if d[i] < tol:
            out[led] = centres[i]
    return out


def fit_pose(session, left, right, cam2marker0):
    """The plain reference's pose: least squares (``scipy.optimize.least_squares``) of the
    reprojection through the lens model (``cv2.projectPoints`` with the distortion, or the
    rectified projections of a rectified session) in both images, over the LEDs labelled in
    both ({led: (u, v)}), from ``cam2marker0``. Returns cam2marker, or None below 4 LEDs."""
    rig = session.rig
    X = session.marker.points
    common = sorted(set(left) & set(right))
    if len(common) < 4:
        return None
    Ll = np.array([left[i] for i in common])
    Rr = np.array([right[i] for i in common])
    Xc = X[common]
    if rig.rectified:
        K1, D1, K2, D2 = rig.P1[:, :3], None, rig.P2[:, :3], None
        toR = np.eye(3), np.array([rig.P2[0, 3] / rig.P2[0, 0], 0.0, 0.0])
        rect = np.asarray(rig.R1)
    else:
        K1, D1, K2, D2 = rig.K1, rig.D1, rig.K2, rig.D2
        toR = np.asarray(rig.R), np.asarray(rig.T).reshape(3)
        rect = np.eye(3)
    m2c = invert(cam2marker0)
    R0 = rect @ m2c[:3, :3]
    t0 = rect @ m2c[:3, 3]

    def res(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix()
        t = p[3:]
        ul, _ = cv2.projectPoints(Xc, cv2.Rodrigues(R)[0], t, K1, D1)
        Rr_ = toR[0] @ R
        tr = toR[0] @ t + toR[1]
        ur, _ = cv2.projectPoints(Xc, cv2.Rodrigues(Rr_)[0], tr, K2, D2)
        return np.concatenate([(ul.reshape(-1, 2) - Ll).ravel(), (ur.reshape(-1, 2) - Rr).ravel()])

    p0 = np.r_[Rotation.from_matrix(R0).as_rotvec(), t0]
    sol = least_squares(res, p0, method="lm", xtol=1e-12, ftol=1e-12)
    R = rect.T @ Rotation.from_rotvec(sol.x[:3]).as_matrix()
    t = rect.T @ sol.x[3:]
    m2c = np.eye(4)
    m2c[:3, :3], m2c[:3, 3] = R, t
    return invert(m2c)


def _errors(T, truth):
    return rotation_error_deg(T, truth), np.linalg.norm(T[:3, 3] - truth[:3, 3]) * 1e3

ACCURACY = (
    ("stop-and-go A 8-bit", 9101, ["--mode", "stopgo", "--distortion"]),
    ("stop-and-go B 16-bit", 9102, ["--mode", "stopgo", "--distortion", "--bit-depth", "16"]),
    ("stop-and-go C noisy", 9103, ["--mode", "stopgo", "--distortion", "--read-noise", "1.5"]),
    ("rectified", 9104, ["--mode", "stopgo", "--rectified"]),
    ("continuous A", 9105, ["--mode", "continuous", "--distortion"]),
    ("continuous B 16-bit", 9106, ["--mode", "continuous", "--distortion", "--bit-depth", "16"]),
)


def accuracy_against_plain(root: Path, frames: int) -> int:
    """cam2marker p95 of the pipeline against the plain reference (issue 13), on rendered
    1280x1024 sessions with toe-in 6 deg, the 5-LED non-coplanar marker, 2 strays and hidden
    LEDs; over the frames where the reference sees all 5 LEDs in both views and the pipeline
    reports a pose. Also the pipeline's blob centres through the reference's fit, which
    separates the centre estimator from the fit."""
    from irhandeye.calib.transforms import pose_vector_to_matrix

    print(f"pipeline vs the plain reference (threshold, connected components, centroid above 25 % of the "
          f"peak over the local background, known correspondences, cv2.projectPoints fit in both images)")
    print(f"  {'session':24s} {'frames':>6s}  {'pipeline p95':>19s}  {'reference p95':>19s}  "
          f"{'our centres + ref fit':>21s}  centre error median (ours / ref)")
    worse = 0
    for name, seed, extra in ACCURACY:
        out = render(root / f"acc{seed}", "1280x1024", frames, seed,
                     ["--toe-in", "6", "--marker", "5", "--hidden-prob", "0.1", *extra])
        s = load_session(out)
        data = np.loadtxt(s.path / "truth_frames.csv", delimiter=",", skiprows=1, ndmin=2)
        truth = pose_vector_to_matrix(data[:, 1:7])
        tb = _truth_blob_table(s)
        tracker = MarkerTracker(s.rig, s.marker)
        E = {"pipeline": [], "reference": [], "hybrid": []}
        ce_ours, ce_ref = [], []
        for f, T in zip(s.frames, truth):
            left, right = read_frame_image(f.left), read_frame_image(f.right)
            res = tracker.process(left, right)
            tl, tr = tb.get((f.t, "left"), {}), tb.get((f.t, "right"), {})
            pl, pr = label(plain_centroids(left), tl), label(plain_centroids(right), tr)
            if len(set(pl) & set(pr)) < 5 or not res.ok:
                continue
            ol, orr = label(detect_blobs(left).centers, tl), label(detect_blobs(right).centers, tr)
            ce_ref += [float(np.hypot(*(np.asarray(uv) - tl[k]))) for k, uv in pl.items()]
            ce_ours += [float(np.hypot(*(np.asarray(uv) - tl[k]))) for k, uv in ol.items()]
            E["pipeline"].append(_errors(res.cam2marker, T))
            E["reference"].append(_errors(fit_pose(s, pl, pr, T), T))
            hyb = fit_pose(s, ol, orr, T)
            if hyb is not None:
                E["hybrid"].append(_errors(hyb, T))
        p95 = {k: np.percentile(np.array(v), 95, axis=0) if v else (np.nan, np.nan) for k, v in E.items()}
        worse += bool(p95["pipeline"][0] > p95["reference"][0] or p95["pipeline"][1] > p95["reference"][1])
        print(f"  {name:24s} {len(E['pipeline']):6d}  " + "  ".join(
            f"{p95[k][0]:.4f} deg {p95[k][1]:5.3f} mm" + ("  " if k == "hybrid" else "")
            for k in ("pipeline", "reference", "hybrid")) +
            f"  {np.median(ce_ours):.4f} / {np.median(ce_ref):.4f} px")
    print(f"  sessions where the pipeline's p95 is worse than the reference's: {worse} of {len(ACCURACY)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keep", metavar="DIR", help="render into DIR (kept) instead of a temporary directory")
    ap.add_argument("--sweep", action="store_true", help="acceptance sweep instead of the speed comparison")
    ap.add_argument("--first-run", action="store_true", help="time replay on an empty compile cache")
    ap.add_argument("--accuracy", action="store_true",
                    help="cam2marker p95 against the plain reference on rendered 1280x1024 sessions")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    tmp = tempfile.TemporaryDirectory() if not args.keep else None
    root = Path(args.keep or tmp.name)
    if args.sweep or args.first_run or args.accuracy:
        try:
            if args.accuracy:
                return accuracy_against_plain(root, args.frames)
            return sweep(root, args.frames) if args.sweep else first_run(root)
        finally:
            if tmp is not None:
                tmp.cleanup()
    cases = [("752x582", 21, ()), ("1280x1024", 22, ("--toe-in", "6", "--marker", "5", "--bit-depth", "16"))]
    import numba

    print(f"OpenCV {cv2.__version__}, numpy {np.__version__}, numba {numba.__version__}, "
          f"cv2 threads {cv2.getNumThreads()}, "
          f"{args.frames} frames per size, best of {args.repeats} per frame, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for size, seed, extra in cases:
        s = load_session(render(root / size, size, args.frames, seed, extra))
        imgs, truth = load_frames(s)
        ours = MarkerTracker(s.rig, s.marker)
        naive = Naive(s.rig, s.marker)
        naive_default = Naive(s.rig, s.marker, thresholds="default")
        remap = RemapOurs(s.rig, s.marker)

        def run_ours(left, right):
            r = ours.process(left, right)
            return r.cam2marker if r.ok else None

        numpy_tracker = MarkerTracker(s.rig, s.marker, backend="numpy")

        def run_numpy(left, right):
            r = numpy_tracker.process(left, right)
            return r.cam2marker if r.ok else None

        routes = {"pipeline": run_ours, "numpy": run_numpy, "remap+ours": remap.process, "naive": naive.process,
                  "naive-default": naive_default.process}
        t0 = time.perf_counter()
        run_ours(*imgs[0])  # first call: compiles the kernels, or loads them from numba's cache
        first_call = time.perf_counter() - t0
        for fn in routes.values():
            fn(*imgs[0])  # warm up (imports, caches)
        results = time_routes(routes, imgs, args.repeats)
        ce = centre_errors(s, imgs)
        depth = np.array([np.linalg.norm(T[:3, 3]) for T in truth])
        print(f"\n{size} ({s.description.split(': ')[-1]}), camera-marker distance "
              f"{depth.min():.2f}-{depth.max():.2f} m")
        print(f"  {'route':12s} {'pairs/s':>9s} {'found':>7s} {'rot p50':>9s} {'rot p95':>9s} "
              f"{'pos p50':>9s} {'pos p95':>9s}")
        for name, (dt, poses) in results.items():
            n, r50, r95, t50, t95 = accuracy(poses, truth)
            print(f"  {name:12s} {1.0 / dt:9.0f} {n:3d}/{len(imgs):<3d} {r50:8.4f}d {r95:8.4f}d "
                  f"{t50:7.3f}mm {t95:7.3f}mm")
        ratio = results["naive"][0] / results["pipeline"][0]
        print(f"  speed-up pipeline / naive OpenCV route: {ratio:.1f}x (tuned thresholds), "
              f"{results['naive-default'][0] / results['pipeline'][0]:.1f}x (OpenCV's default thresholds);  "
              f"pipeline / remap+ours: {results['remap+ours'][0] / results['pipeline'][0]:.1f}x")
        print(f"  pipeline's first call (kernels compiled or loaded from numba's cache, not timed above): "
              f"{first_call:.2f} s")
        print(f"  blob centre error vs true projection: median {np.median(ce):.4f} px, "
              f"p95 {np.percentile(ce, 95):.4f} px ({len(ce)} unoccluded LED images)")
        if size == "1280x1024":
            from irhandeye.vision.track import default_jobs

            n = max(default_jobs(), 2)
            rate = end_to_end(s, ours, (1, n), max(2, args.repeats // 2))
            print(f"  end to end (read, decode, track; compiled): {rate[1]:.0f} frames/s with 1 decoding thread, "
                  f"{rate[n]:.0f} with {n} (--jobs {n}): {rate[n] / rate[1]:.2f}x")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
