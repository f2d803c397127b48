"""The marker's LED layout learned from tracked frames (a tool-definition step).

A marker measured with calipers is off by a few tenths of a millimetre per
LED, and that error goes into every pose. Seen from many directions, the
marker's frames tell its true layout:

1. every frame's blobs are found, paired and triangulated (the pipeline's
   steps 1-3, ``MarkerTracker.candidates``);
2. the LEDs are identified against the *initial* layout by their pairwise
   distances with a loose tolerance (the pipeline's interpretation tree,
   ``vision.identify``, with :attr:`LearnConfig.tolerance_m` per LED and a
   relative part for roughly measured distances), so that a start off by a
   millimetre or more still finds the marker;
3. the frames are registered to one marker frame (generalised Procrustes:
   Kabsch of every frame onto the mean layout, a few rounds), and each
   frame's candidates are assigned again to the posed mean layout by the
   Hungarian method (``scipy.optimize.linear_sum_assignment``), which picks up
   LEDs the loose tree left out;
4. bundle adjustment: the layout and every frame's pose refined together on
   the reprojection errors in both rectified images
   (``scipy.optimize.least_squares``, sparse finite-difference Jacobian via
   ``jac_sparsity``), robust first, then without the observations that stay
   off;
5. the gauge: the learned layout is rigidly re-aligned (Kabsch) to the
   initial points, so the marker frame keeps the initial one's origin and
   axes and results stay comparable.

The views must constrain the layout: at least :attr:`LearnConfig.min_frames`
frames, every LED in :attr:`LearnConfig.min_led_frames` of them, and viewing
directions spread over :attr:`LearnConfig.min_view_spread_deg` (stereo
measures depth ~10x worse than across the view; from one side only, the
layout's extent along that side is the depth of one view repeated).

:func:`layout_mismatch` is the diagnosis the tracking commands give where
frames lose the marker because the layout does not fit the images.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.calib.model import MAD_TO_STD
from irhandeye.vision.identify import IdentifyConfig, identify
from irhandeye.vision.marker import MarkerModel, make_marker
from irhandeye.vision.pose import kabsch_arrays, project_rectified_frame

__all__ = ["LearnConfig", "FrameLeds", "LearnedLayout", "observe_frames", "identify_loose", "learn_layout",
           "view_spread_deg", "layout_mismatch", "diagnose_layout", "DIAGNOSE_FRAMES"]


@dataclass(frozen=True)
class LearnConfig:
    """Settings of :func:`learn_layout`.

    Attributes
    ----------
    tolerance_m : float
        How far each LED of the initial layout may be from its true position,
        metres: pairwise distances are matched within twice this plus 0.5 mm
        (triangulation noise at a metre) plus :attr:`tol_rel` of the distance.
    tol_rel : float
        Relative part of the distance tolerance (roughly measured distances).
    min_frames : int
        Fewest frames with the marker identified (each brings 6 pose unknowns
        and 3-4 LEDs x 4 measurements; 10 keep the layout's 3n unknowns
        several times over-determined at the default noise).
    min_led_frames : int
        Fewest frames each LED must be identified in.
    min_view_spread_deg : float
        Smallest spread of the viewing directions (largest angle between two
        frames' directions from the marker's centre to the camera), degrees.
    gate_m : float
        Hungarian re-assignment: a candidate farther than this from its posed LED is not it, metres.
    max_residual_px : float
        After the robust pass, observations reprojecting farther than this
        (largest of the four coordinates) are dropped and the adjustment run again.
    backend : {"numpy", "compiled"}
        Backend of the per-frame steps (numpy: no compilation wait).
    """

    tolerance_m: float = 0.002
    tol_rel: float = 0.01
    min_frames: int = 10
    min_led_frames: int = 5
    min_view_spread_deg: float = 20.0
    gate_m: float = 0.0015
    max_residual_px: float = 1.0
    backend: str = "numpy"

    def identify_config(self) -> IdentifyConfig:
        """The loose identification of step 2."""
        return IdentifyConfig(tol_abs_m=2.0 * self.tolerance_m + 0.0005, tol_rel=self.tol_rel,
                              fit_rms_m=self.tolerance_m + 0.0005, same_pose_m=max(0.002, 2 * self.tolerance_m))


@dataclass(frozen=True, eq=False)
class FrameLeds:
    """The candidate LEDs of one frame and, once identified, which LED each is.

    Attributes
    ----------
    t : float, seconds.
    observations : (k, 4) float, pixels, rectified ``[ul, vl, ur, vr]``.
    points : (k, 3) float, metres, rectified left frame.
    left_index, right_index : (k,) int, blobs of each candidate.
    reason : str, why no candidates ("" when there are).
    """

    t: float
    observations: np.ndarray
    points: np.ndarray
    left_index: np.ndarray
    right_index: np.ndarray
    reason: str = ""


@dataclass(frozen=True, eq=False)
class LearnedLayout:
    """Result of :func:`learn_layout`.

    Attributes
    ----------
    marker : MarkerModel, the learned layout (marker frame of the initial one).
    initial : (n, 3) float, metres, the initial layout.
    correction_m : (n, 3) float, metres, learned minus initial.
    residual_px : (n,) float, RMS reprojection residual of each LED over its observations, pixels.
    residual_m : (n,) float, RMS distance of each LED's triangulated points from the learned one, metres.
    led_frames : (n,) int, frames each LED is used in.
    frames_used : int, frames in the adjustment.
    frames_total : int, frames read.
    frames_identified : int, frames the loose identification found the marker in.
    observations_dropped : int, LED observations left out after the robust pass.
    view_spread_deg : float
    rms_px : float, RMS reprojection residual of all observations used.
    initial_rms_px : float, the same before the adjustment (the registered mean layout).
    frame_t : (f,) float, the frames used.
    cam2marker : (f, 4, 4) float, their camera poses in the learned marker frame.
    """

    marker: MarkerModel
    initial: np.ndarray
    correction_m: np.ndarray
    residual_px: np.ndarray
    residual_m: np.ndarray
    led_frames: np.ndarray
    frames_used: int
    frames_total: int
    frames_identified: int
    observations_dropped: int
    view_spread_deg: float
    rms_px: float
    initial_rms_px: float
    frame_t: np.ndarray
    cam2marker: np.ndarray


def observe_frames(pairs, rig, marker: MarkerModel, *, backend: str = "numpy", progress=None,
                   total: int | None = None) -> list:
    """Steps 1-3 on decoded frame pairs: a :class:`FrameLeds` per pair that could be read.

    Parameters
    ----------
    pairs : iterable of (frame, left, right, error)
        As ``vision.track.read_frame_pairs`` yields them; pairs with an error
        (or of two bit depths) are left out.
    rig : vision.rig.StereoRig
    marker : MarkerModel
        The layout the frames are matched to later (steps 1-3 do not use it).
    backend : {"numpy", "compiled"}
    progress : callable(done, total), optional
    total : int, optional
        The number of pairs, for ``progress``.

    Returns
    -------
    list of FrameLeds
    """
    from irhandeye.vision.pipeline import MarkerTracker

    tracker = MarkerTracker(rig, marker, backend="numpy")
    out = []
    with np.errstate(all="ignore"):
        for i, (f, left, right, error) in enumerate(pairs):
            if error is None and left.dtype == right.dtype:
                c = tracker.candidates(left, right, backend)
                out.append(FrameLeds(float(f.t), c.observations, c.points, c.left_index, c.right_index, c.reason))
            if progress is not None:
                progress(i + 1, total)
    return out


def identify_loose(frame: FrameLeds, marker: MarkerModel, config: LearnConfig = LearnConfig()):
    """Step 2: the frame's LEDs against a layout that may be off by ``config.tolerance_m`` per LED.

    Returns
    -------
    (model_index, point_index, marker2rect) : (k,) int, (k,) int, (4, 4), or None where not found.
    """
    if frame.reason or len(frame.points) < 3:
        return None
    ident = identify(frame.points, marker, left_index=frame.left_index, right_index=frame.right_index,
                     config=config.identify_config(), backend="numpy")
    if not ident.ok:
        return None
    return ident.model_index, ident.point_index, ident.marker2cam


def _kabsch(A, B):
    """R, t with B ~ R A + t (proper rotation)."""
    R, t, _, _ = kabsch_arrays(np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float), "numpy")
    return np.asarray(R), np.asarray(t)


def _register(X0, frames_mi, frames_pts, rounds: int = 4):
    """Generalised Procrustes: the mean layout in the gauge of ``X0``, and every frame's (R, t)."""
    X = np.array(X0, dtype=float)
    n = len(X)
    for _ in range(rounds):
        acc = np.zeros((n, 3))
        cnt = np.zeros(n)
        poses = []
        for mi, P in zip(frames_mi, frames_pts):
            R, t = _kabsch(X[mi], P)
            poses.append((R, t))
            np.add.at(acc, mi, (P - t) @ R)  # R^T (p - t): the points in the marker frame
            np.add.at(cnt, mi, 1.0)
        seen = cnt > 0
        Xn = X.copy()
        Xn[seen] = acc[seen] / cnt[seen, None]
        Ra, ta = _kabsch(Xn, X0)  # keep the gauge of the initial layout
        X = Xn @ Ra.T + ta
    poses = [_kabsch(X[mi], P) for mi, P in zip(frames_mi, frames_pts)]
    return X, poses


def _reassign(X, R, t, frame: FrameLeds, gate_m: float):
    """Hungarian assignment of a frame's candidates to the posed layout; (model_index, point_index)."""
    from scipy.optimize import linear_sum_assignment

    pred = X @ R.T + t
    P = frame.points
    d = np.linalg.norm(pred[:, None, :] - P[None, :, :], axis=2)
    d = np.where(np.isfinite(d), d, 1e3)
    rows, cols = linear_sum_assignment(d)
    keep = d[rows, cols] <= gate_m
    rows, cols = rows[keep], cols[keep]
    # one blob is one LED: of two candidates sharing a blob, the closer one
    order = np.argsort(d[rows, cols])
    used_l, used_r, mi, pi = set(), set(), [], []
    for k in order:
        li, ri = int(frame.left_index[cols[k]]), int(frame.right_index[cols[k]])
        if li in used_l or ri in used_r:
            continue
        used_l.add(li)
        used_r.add(ri)
        mi.append(int(rows[k]))
        pi.append(int(cols[k]))
    s = np.argsort(mi)
    return np.asarray(mi, dtype=np.int64)[s], np.asarray(pi, dtype=np.int64)[s]


def view_spread_deg(directions) -> float:
    """Largest angle between two of the unit ``directions`` ((f, 3)), degrees."""
    u = np.asarray(directions, dtype=float).reshape(-1, 3)
    if len(u) < 2:
        return 0.0
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    c = np.clip(u @ u.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


class _Adjustment:
    """The bundle adjustment's residuals: layout (n, 3) and the poses of every frame but ``fixed``."""

    def __init__(self, P1, P2, n, R0, t0, fixed, obs_frame, obs_led, obs_px):
        self.P1, self.P2, self.n = P1, P2, n
        self.R0 = R0  # (f, 3, 3) initial rotations marker -> rectified
        self.t0 = t0
        self.fixed = fixed
        self.f = len(R0)
        self.free = np.array([k for k in range(self.f) if k != fixed], dtype=np.int64)
        self.slot = np.full(self.f, -1, dtype=np.int64)
        self.slot[self.free] = np.arange(len(self.free))
        self.of, self.ol, self.px = obs_frame, obs_led, obs_px

    def pack(self, X):
        return np.concatenate([np.asarray(X, float).reshape(-1), np.zeros(6 * len(self.free))])

    def unpack(self, x):
        from scipy.spatial.transform import Rotation

        X = x[:3 * self.n].reshape(self.n, 3)
        p = x[3 * self.n:].reshape(-1, 6)
        R = self.R0.copy()
        t = self.t0.copy()
        if len(self.free):
            R[self.free] = Rotation.from_rotvec(p[:, :3]).as_matrix() @ self.R0[self.free]
            t[self.free] = self.t0[self.free] + p[:, 3:]
        return X, R, t

    def residuals(self, x):
        X, R, t = self.unpack(x)
        Y = np.einsum("kij,kj->ki", R[self.of], X[self.ol]) + t[self.of]
        return (project_rectified_frame(Y, self.P1, self.P2) - self.px).reshape(-1)

    def sparsity(self):
        from scipy.sparse import lil_matrix

        k = len(self.of)
        S = lil_matrix((4 * k, 3 * self.n + 6 * len(self.free)), dtype=np.int8)
        for o in range(k):
            r = slice(4 * o, 4 * o + 4)
            j = 3 * self.ol[o]
            S[r, j:j + 3] = 1
            s = self.slot[self.of[o]]
            if s >= 0:
                c = 3 * self.n + 6 * s
                S[r, c:c + 6] = 1
        return S.tocsr()

    def solve(self, x0, loss):
        from scipy.optimize import least_squares

        return least_squares(self.residuals, x0, jac_sparsity=self.sparsity(), method="trf", loss=loss,
                             f_scale=0.5, x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=100)


def learn_layout(frames, initial: MarkerModel, rig, *, config: LearnConfig = LearnConfig(),
                 name: str | None = None) -> LearnedLayout:
    """Learn the LED layout from a session's frames (steps 2-5 of the module).

    Parameters
    ----------
    frames : sequence of FrameLeds
        :func:`observe_frames`' output.
    initial : MarkerModel
        The start: the LED count and their roughly measured positions
        (within ``config.tolerance_m`` per LED), whose marker frame the result keeps.
    rig : vision.rig.StereoRig
        The rig the frames were taken with (its rectified projections P1, P2).
    config : LearnConfig
    name : str, optional
        Name of the learned marker (default: the initial one's).

    Returns
    -------
    LearnedLayout

    Raises
    ------
    HandeyeError
        The views do not constrain the layout: too few frames with the
        marker, an LED seen too rarely, all frames from one side; or the
        learned layout is not a valid marker.
    """
    X0 = np.asarray(initial.points, dtype=float)
    n = len(X0)
    P1 = np.asarray(rig.P1, dtype=float)
    P2 = np.asarray(rig.P2, dtype=float)
    found = []
    for fr in frames:
        hit = identify_loose(fr, initial, config)
        if hit is not None:
            found.append((fr, hit[0], hit[1]))
    n_ident = len(found)
    if n_ident < config.min_frames:
        raise HandeyeError(
            f"the marker was identified in {n_ident} of {len(frames)} frames, at least {config.min_frames} needed "
            f"(move the marker through more views, or give a start closer to the layout than "
            f"{config.tolerance_m * 1e3:g} mm per LED: --tolerance-mm)")
    X, poses = _register(X0, [h[1] for h in found], [h[0].points[h[2]] for h in found])
    # every frame's candidates assigned again to the posed mean layout (LEDs the loose tree left out)
    rows = []
    for (fr, _, _), (R, t) in zip(found, poses):
        mi, pi = _reassign(X, R, t, fr, config.gate_m)
        if len(mi) >= 4:
            rows.append((fr, mi, pi))
    if len(rows) < config.min_frames:
        raise HandeyeError(f"{len(rows)} frames with 4 or more LEDs that fit one layout, at least "
                           f"{config.min_frames} needed")
    X, poses = _register(X, [r[1] for r in rows], [r[0].points[r[2]] for r in rows])
    led_frames = np.zeros(n, dtype=int)
    for r in rows:
        led_frames[r[1]] += 1
    if led_frames.min() < config.min_led_frames:
        k = int(np.argmin(led_frames))
        raise HandeyeError(f"LED {k} is identified in {led_frames[k]} frames, at least {config.min_led_frames} "
                           f"needed (every LED must be seen from several directions)")
    centre = X.mean(axis=0)
    dirs = np.array([R.T @ (-t) - centre for R, t in poses])  # camera centre in the marker frame
    spread = view_spread_deg(dirs)
    if spread < config.min_view_spread_deg:
        raise HandeyeError(
            f"all {len(rows)} frames see the marker from one side (viewing directions spread over {spread:.1f} deg, "
            f"at least {config.min_view_spread_deg:g} deg needed): tilt and turn the marker through "
            f"+-{config.min_view_spread_deg:g} deg or more")
    of = np.concatenate([np.full(len(r[1]), k, dtype=np.int64) for k, r in enumerate(rows)])
    ol = np.concatenate([r[1] for r in rows]).astype(np.int64)
    px = np.concatenate([r[0].observations[r[2]] for r in rows])
    pts = np.concatenate([r[0].points[r[2]] for r in rows])
    R0 = np.array([p[0] for p in poses])
    t0 = np.array([p[1] for p in poses])
    fixed = int(np.argmax([len(r[1]) for r in rows]))
    adj = _Adjustment(P1, P2, n, R0, t0, fixed, of, ol, px)
    x0 = adj.pack(X)
    initial_rms = float(np.sqrt(np.mean(adj.residuals(x0) ** 2)))
    sol = adj.solve(x0, "soft_l1")
    res = np.abs(sol.fun.reshape(-1, 4)).max(axis=1)
    keep = res <= config.max_residual_px
    dropped = int((~keep).sum())
    if dropped:
        X1, R1_, t1_ = adj.unpack(sol.x)
        adj = _Adjustment(P1, P2, n, R1_, t1_, fixed, of[keep], ol[keep], px[keep])
        sol = adj.solve(adj.pack(X1), "linear")
        of, ol, pts = of[keep], ol[keep], pts[keep]
    Xb, Rb, tb = adj.unpack(sol.x)
    r4 = sol.fun.reshape(-1, 4)
    # the gauge: rigidly onto the initial points
    Ra, ta = _kabsch(Xb, X0)
    learned = Xb @ Ra.T + ta
    # poses in the aligned marker frame: marker2rect' = marker2rect @ inv(A), A = [Ra, ta]
    Rm = Rb @ Ra.T
    tm = tb - np.einsum("kij,j->ki", Rm, ta)
    R1 = np.asarray(rig.R1, dtype=float)
    cam2marker = np.zeros((len(Rm), 4, 4))
    cam2marker[:, 3, 3] = 1.0
    # marker2cam = R1^T marker2rect; cam2marker = inv(marker2cam)
    Rc = np.einsum("ji,kjl->kil", R1, Rm)  # R1^T Rm
    cam2marker[:, :3, :3] = np.transpose(Rc, (0, 2, 1))
    cam2marker[:, :3, 3] = -np.einsum("kji,kj->ki", Rc, np.einsum("ji,kj->ki", R1, tm))
    # per-LED figures
    led_n = np.bincount(ol, minlength=n).astype(int)
    with np.errstate(invalid="ignore", divide="ignore"):
        res_px = np.sqrt(np.bincount(ol, (r4 ** 2).mean(axis=1), minlength=n) / led_n)
        local = np.einsum("kji,kj->ki", Rm[of], pts - tm[of])  # R^T (p - t), aligned marker frame
        e2 = ((local - learned[ol]) ** 2).sum(axis=1)
        res_m = np.sqrt(np.bincount(ol, e2, minlength=n) / led_n)
    try:
        model = make_marker(learned, name=initial.name if name is None else name, source="learned layout")
    except HandeyeError as exc:
        raise HandeyeError(f"the learned layout is not a valid marker: {exc}") from None
    return LearnedLayout(
        marker=model, initial=X0.copy(), correction_m=learned - X0, residual_px=res_px, residual_m=res_m,
        led_frames=led_n, frames_used=len(rows), frames_total=len(frames), frames_identified=n_ident,
        observations_dropped=dropped, view_spread_deg=spread, rms_px=float(np.sqrt(np.mean(r4 ** 2))),
        initial_rms_px=initial_rms, frame_t=np.array([r[0].t for r in rows]), cam2marker=cam2marker)


def layout_mismatch(frames, marker: MarkerModel, *, config: LearnConfig = LearnConfig(),
                    min_offset_m: float = 0.0003) -> tuple[str, int, int]:
    """Whether the frames' LEDs triangulate to distances that disagree with ``marker`` the same way.

    Each frame is identified loosely (:func:`identify_loose`); for every pair of
    LEDs the triangulated distance minus the layout's is collected over the
    frames. The layout does not fit when some pair is off by more than
    ``min_offset_m`` in the median and by more than twice its spread over the
    frames (the same way in every frame, not noise).

    Parameters
    ----------
    frames : sequence of FrameLeds
    marker : MarkerModel
    config : LearnConfig
    min_offset_m : float
        Smallest median distance error that counts, metres.

    Returns
    -------
    (summary, frames_found, frames_examined) : summary is "" where the layout
    fits (or the frames tell nothing), else e.g. "4-5 blobs triangulate, but
    their distances differ from the layout's by 0.8-1.1 mm (the same way in
    every frame)".
    """
    n = marker.n
    Dm = marker.distances
    iu = np.triu_indices(n, 1)
    diffs = []
    counts = []
    for fr in frames:
        hit = identify_loose(fr, marker, config)
        if hit is None:
            continue
        mi, pi, _ = hit
        D = np.full((n, n), np.nan)
        P = fr.points[pi]
        D[np.ix_(mi, mi)] = np.linalg.norm(P[:, None] - P[None], axis=2)
        diffs.append((D - Dm)[iu])
        counts.append(len(mi))
    if len(diffs) < 3:
        return "", len(diffs), len(frames)
    d = np.array(diffs)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns: pairs never seen together
        med = np.nanmedian(d, axis=0)
        spread = np.nanmedian(np.abs(d - med), axis=0) * MAD_TO_STD
    seen = np.sum(np.isfinite(d), axis=0) >= 3
    off = seen & (np.abs(med) > min_offset_m) & (np.abs(med) > 2.0 * spread)
    if not off.any():
        return "", len(diffs), len(frames)
    lo, hi = np.abs(med[off]).min() * 1e3, np.abs(med[off]).max() * 1e3
    k = f"{min(counts)}-{max(counts)}" if min(counts) != max(counts) else f"{counts[0]}"
    what = (f"{k} blobs triangulate, but their distances differ from the layout's by {lo:.1f}-{hi:.1f} mm "
            f"(the same way in every frame)")
    # One scale for every distance is not a caliper's error (each LED off its own way) but the rig's
    # (a baseline or focal length off scales every triangulated length) or the layout's unit.
    dm = Dm[iu][seen]
    scale = float(np.dot(med[seen], dm) / np.dot(dm, dm))
    left = med[seen] - scale * dm
    if np.sqrt(np.mean(left ** 2)) <= 0.25 * np.sqrt(np.mean(med[seen] ** 2)):
        what += (f"; all of them {abs(scale) * 100:.2g} % {'longer' if scale > 0 else 'shorter'} than the "
                 f"layout's: one scale points to the rig's calibration (baseline, focal length) or the "
                 f"layout's unit rather than the LED positions, so check rig.yaml before learning the layout")
    return what, len(diffs), len(frames)


#: :func:`diagnose_layout` looks at most at this many frames without the marker.
DIAGNOSE_FRAMES = 50


def diagnose_layout(pairs, rig, marker: MarkerModel, *, session_path, marker_file: str = "marker.yaml",
                    which: str = "without the marker", initial: str | None = None,
                    rig_file: str | None = None) -> str:
    """One line for frames that lost the marker because its layout does not fit the images, or "".

    Parameters
    ----------
    pairs : iterable of (frame, left, right, error)
        Decoded frames without the marker (or with it, but fitting it badly),
        as ``vision.track.read_frame_pairs`` yields them (``vision.track``
        hands at most :data:`DIAGNOSE_FRAMES`, evenly spread).
    rig : vision.rig.StereoRig
    marker : MarkerModel
        What the frames were tracked with.
    session_path : path-like
        The session, as the message's command names it.
    marker_file : str
        The layout's file, as the message names it.
    which : str
        What the frames are, as the message says it.
    initial, rig_file : str, optional
        The layout and rig given in place of the session's own (``--marker``,
        ``--rig``): the commands the message suggests start from them and use them.
    """
    obs = observe_frames(pairs, rig, marker)
    what, found, examined = layout_mismatch(obs, marker)
    if not what:
        return ""
    out = "learned.yaml" if initial is not None and Path(initial).name == "marker.yaml" else "marker.yaml"
    start = "" if initial is None else f" --initial {initial}"
    rig_opt = "" if rig_file is None else f" --rig {rig_file}"
    return (f"{marker_file} does not fit the images: in {found} of {examined} frames {which} {what}; "
            f"learn the layout with: handeye marker {session_path}{start}{rig_opt} --out {out}, "
            f"then replay{rig_opt} --marker {out}")
