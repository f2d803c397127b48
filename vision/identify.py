"""Identify the marker's LEDs among triangulated points by pairwise distances.

An interpretation-tree search: every model LED gets one candidate point or
none (at most ``max_missing`` hidden LEDs), so that every pair of assigned
points is as far apart as the two LEDs, within a tolerance. Two candidates
made from the same left or right blob exclude each other (a blob is one LED).
Among the assignments with the most LEDs, those with a good rigid fit are
kept; more than one that disagree about the pose is an *ambiguous* frame and
is refused, and so is a layout that fits only as a mirror image.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass

import numpy as np

from irhandeye.vision.jit import check_backend, njit
from irhandeye.vision.marker import MarkerModel
from irhandeye.vision.pose import kabsch_arrays

__all__ = ["IdentifyConfig", "Identification", "identify"]


@dataclass(frozen=True)
class IdentifyConfig:
    """Identification tolerances.

    Attributes
    ----------
    tol_abs_m : float
        Distance tolerance, metres. Measured on rendered sessions at 0.5-1.2 m:
        the triangulated LED distances are within 0.25 mm of the model with the
        default rig (b = 0.14 m), within 0.9 mm with b = 0.10 m and a noisy
        sensor. A looser tolerance lets random strays pass for the marker
        (1 in 300 frames of 8 strays at 3 mm + 1 %, none of 20 at 1.5 mm + 0.5 %).
    tol_rel : float
        ... plus this fraction of the distance (calibration scale error).
    min_points : int
        Fewest identified LEDs for a pose (4: a triangle alone cannot tell a
        stray from a hidden LED, nor a mirrored layout).
    max_missing : int
        Hidden LEDs tolerated.
    fit_rms_m : float
        Largest RMS residual of the rigid fit.
    same_pose_m : float
        Two fits whose model points differ by less than this (RMS) are the same pose.
    max_candidates : int
        More candidate points than this: the frame is refused (too cluttered).
    led_axis : {"+z", "-z", None}
        Direction the LEDs emit in the marker frame (the renderer's and the
        usual convention: +z). A coplanar set of LEDs fits its own mirror image
        as well as itself, seen from behind; the fit whose camera lies behind
        the LEDs is refused. None switches the check off.
    """

    tol_abs_m: float = 0.0015
    tol_rel: float = 0.005
    min_points: int = 4
    max_missing: int = 1
    fit_rms_m: float = 0.001
    same_pose_m: float = 0.002
    max_candidates: int = 30
    led_axis: str | None = "+z"


@dataclass(frozen=True, eq=False)
class Identification:
    """Result of :func:`identify`.

    Attributes
    ----------
    ok : bool
    model_index : (k,) int, LED indices into ``marker.points``.
    point_index : (k,) int, indices into the candidate points.
    reason : str, why not when ``ok`` is False.
    rms_m : float, RMS residual of the rigid fit, metres.
    marker2cam : (4, 4) or None, the rigid fit.
    """

    ok: bool
    model_index: np.ndarray
    point_index: np.ndarray
    reason: str = ""
    rms_m: float = float("nan")
    marker2cam: np.ndarray | None = None


def _fail(reason: str) -> Identification:
    e = np.zeros(0, int)
    return Identification(False, e, e, reason)


def identify(points, marker: MarkerModel, *, left_index=None, right_index=None,
             config: IdentifyConfig | None = None, backend: str = "compiled") -> Identification:
    """Match candidate 3-D points to the marker's LEDs.

    Parameters
    ----------
    points : (m, 3) float, metres, camera frame.
    marker : MarkerModel
    left_index, right_index : (m,) int, optional
        The blob each candidate was triangulated from; candidates sharing a
        blob are never both used.
    config : IdentifyConfig, optional
    backend : {"compiled", "numpy"}
        The search (and the rigid fits) by numba kernels, or in plain Python and
        numpy (the same assignments in the same order, tested against each other).

    Returns
    -------
    Identification
    """
    cfg = config or IdentifyConfig()
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    m = len(P)
    n = marker.n
    need = max(cfg.min_points, n - cfg.max_missing, 3)
    if m < need:
        return _fail(f"{m} points, {need} LEDs needed")
    if m > cfg.max_candidates:
        return _fail(f"{m} candidate points, too cluttered (max {cfg.max_candidates})")
    Dm, tol, Dml, tl, off_diag = _marker_tables(marker, cfg)
    li = np.arange(m) if left_index is None else np.asarray(left_index, dtype=np.int64).reshape(-1)
    ri = np.arange(m) if right_index is None else np.asarray(right_index, dtype=np.int64).reshape(-1)
    if len(li) != m or len(ri) != m:
        raise HandeyeError(f"left_index, right_index: expected {m} entries each, got {len(li)} and {len(ri)}")
    if check_backend(backend) == "compiled":
        code, found = _search(P, li, ri, Dm, tol, need, int(cfg.max_missing), _MAX_SOLUTIONS)
    else:
        found = _search_numpy(P, marker, cfg, need, li, ri)
        code = 1 if found is None else 0
    if code != 0:
        return _fail(f"no {need} points match the marker's distances")
    return _choose(P, marker, cfg, found, backend)


#: The search stops past this many equally large assignments.
_MAX_SOLUTIONS = 256


def _search_numpy(P, marker, cfg, need, left_index=None, right_index=None):
    """The interpretation tree in plain Python and numpy (the numpy backend; :func:`_search`
    is tested against it): the list of assignments (one point index or -1 per LED), or None."""
    m, n = len(P), marker.n
    Dm, tol, Dml, tl, off_diag = _marker_tables(marker, cfg)
    diff = P[:, None, :] - P[None, :, :]
    D = np.sqrt((diff * diff).sum(-1))
    # candidates that cannot both be LEDs: the same blob (or point), or not finite
    if left_index is not None:
        li = np.asarray(left_index)
        conflict = li[:, None] == li[None, :]
    else:
        conflict = np.eye(m, dtype=bool)
    if right_index is not None:
        ri = np.asarray(right_index)
        conflict |= ri[:, None] == ri[None, :]
    if not np.isfinite(D.sum()):
        finite = np.all(np.isfinite(P), axis=1)
        conflict |= ~(finite[:, None] & finite[None, :])
    # C[a, b, p, q]: LED a at point p and LED b at point q agree (a != b: Dm > 0 > tol test fails on
    # the diagonal only if D is 0 there, which the conflict mask removes)
    C = np.abs(D - Dm[:, :, None, None]) <= tol[:, :, None, None]
    C &= off_diag
    C &= ~conflict
    support = C.any(axis=3).sum(axis=1)  # (n, m): LEDs b that some q supports for (a, p)
    options = [[p_ for p_, v in enumerate(row) if v >= need - 1] for row in support.tolist()]
    if sum(1 for o in options if o) < need:
        return None
    order = sorted(range(n), key=lambda a: len(options[a]))
    Dl = D.tolist()
    cf = conflict.tolist()

    best = [need - 1]
    sols: list[tuple] = []
    assign = [-1] * n

    def dfs(i, count, missing):
        if count + (n - i) < best[0]:
            return
        if i == n:
            if count > best[0]:
                best[0] = count
                sols.clear()
            if count == best[0]:
                sols.append(tuple(assign))
            return
        a = order[i]
        done = [(b, assign[b]) for b in order[:i] if assign[b] >= 0]
        Dma, ta, Dp = Dml[a], tl[a], None
        for p in options[a]:
            if p in assign:
                continue
            ok = True
            Dp, cp = Dl[p], cf[p]
            for b, q in done:
                if cp[q] or abs(Dp[q] - Dma[b]) > ta[b]:
                    ok = False
                    break
            if ok:
                assign[a] = p
                dfs(i + 1, count + 1, missing)
                assign[a] = -1
                if len(sols) > _MAX_SOLUTIONS:
                    return
        if missing < cfg.max_missing:
            dfs(i + 1, count, missing + 1)

    dfs(0, 0, 0)
    return sols or None


def _choose(P, marker, cfg, sols, backend="compiled") -> Identification:
    """The rigid fits of the assignments ``sols`` ((k, n) int, a point per LED or -1): the best
    one, unless it is ambiguous or mirrored."""
    fits = []
    for sol in np.asarray(sols):
        mi = np.flatnonzero(sol >= 0)
        pi = sol[mi]
        R, t, rms, rms_improper = kabsch_arrays(marker.points[mi], P[pi], backend)
        fits.append((_Fit(R, t, rms, rms_improper), mi, pi))
    good = [x for x in fits if x[0].rms <= cfg.fit_rms_m]
    if not good:
        f0 = min(fits, key=lambda x: x[0].rms)[0]
        if f0.rms_improper <= cfg.fit_rms_m and not marker.coplanar:
            return _fail(f"mirrored layout (fits only as a reflection, rms {f0.rms * 1e3:.1f} mm)")
        return _fail(f"no rigid fit (rms {f0.rms * 1e3:.1f} mm)")
    good.sort(key=lambda x: x[0].rms)
    f, mi, pi = good[0]
    for g, _, _ in good[1:]:
        d = (marker.points @ g.R.T + g.t) - (marker.points @ f.R.T + f.t)
        if np.sqrt((d * d).sum(1).mean()) > cfg.same_pose_m:
            return _fail(f"ambiguous: {len(good)} different fits of {len(mi)} LEDs")
    if cfg.led_axis is not None and _coplanar_subset(marker, mi):
        cam_z = -(f.R[:, 2] @ f.t)  # z of the camera centre in the marker frame
        if (cam_z <= 0) if cfg.led_axis == "+z" else (cam_z >= 0):
            return _fail(f"camera behind the LEDs (a mirrored layout?): LEDs emit along {cfg.led_axis}")
    T = _I4.copy()
    T[:3, :3] = f.R
    T[:3, 3] = f.t
    return Identification(True, mi, pi, "", f.rms, T)


_I4 = np.eye(4)


@njit
def _search(P, li, ri, Dm, tol, need, max_missing, max_solutions):
    """The interpretation tree, compiled: the rules of :func:`_search_numpy`.

    Parameters
    ----------
    P : (m, 3) float64, candidate points, metres.
    li, ri : (m,) int64, the blob of each candidate in the left and right image.
    Dm, tol : (n, n) float64, the marker's LED distances and their tolerances, metres.
    need : int, fewest LEDs of an assignment (the search also keeps ``need - 1``, as
        the reference does; the options need ``need - 1`` supporting LEDs).
    max_missing : int
    max_solutions : int, the search stops past this many assignments.

    Returns
    -------
    code : int, 0 when assignments were found, 1 when not.
    sols : (k, n) int64, per assignment the point of each LED or -1 (hidden), in the
        order the depth-first search meets them.
    """
    m = P.shape[0]
    n = Dm.shape[0]
    D = np.empty((m, m))
    conflict = np.empty((m, m), np.bool_)
    for p in range(m):
        for q in range(m):
            d0 = P[p, 0] - P[q, 0]
            d1 = P[p, 1] - P[q, 1]
            d2 = P[p, 2] - P[q, 2]
            d = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            D[p, q] = d
            # the same blob (or point), or not finite: never both LEDs
            conflict[p, q] = li[p] == li[q] or ri[p] == ri[q] or not np.isfinite(d)
    # options of LED a: the points p for which at least need - 1 other LEDs b have some
    # point q at their distance (support)
    opts = np.empty((n, m), np.int64)
    nopt = np.zeros(n, np.int64)
    with_options = 0
    for a in range(n):
        for p in range(m):
            support = 0
            for b in range(n):
                if b == a:
                    continue
                for q in range(m):
                    if not conflict[p, q] and abs(D[p, q] - Dm[a, b]) <= tol[a, b]:
                        support += 1
                        break
            if support >= need - 1:
                opts[a, nopt[a]] = p
                nopt[a] += 1
        if nopt[a] > 0:
            with_options += 1
    if with_options < need:
        return 1, np.empty((0, n), np.int64)
    # LEDs with the fewest options first (stable)
    order = np.empty(n, np.int64)
    for a in range(n):
        order[a] = a
    for i in range(1, n):
        j = i
        while j > 0 and nopt[order[j - 1]] > nopt[order[j]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1
    # depth-first search, iterative: per level the next option to try, and its state
    # (0 entered, 1 trying options, 2 in the hidden-LED branch)
    assign = np.full(n, -1, np.int64)
    used = np.zeros(m, np.bool_)
    nxt = np.zeros(n + 1, np.int64)
    state = np.zeros(n + 1, np.int64)
    sols = np.empty((max_solutions + 1, n), np.int64)
    nsol = 0
    best = need - 1
    count = 0
    missing = 0
    i = 0
    back = False  # just returned into level i from level i + 1
    while i >= 0:
        if back:
            back = False
            if state[i] == 2:
                missing -= 1
                i -= 1
                back = True
                continue
            a = order[i]
            used[assign[a]] = False
            assign[a] = -1
            count -= 1
        elif state[i] == 0:
            if count + (n - i) < best:
                i -= 1
                back = True
                continue
            if i == n:
                if count > best:
                    best = count
                    nsol = 0
                if count == best:
                    sols[nsol] = assign
                    nsol += 1
                    if nsol > max_solutions:
                        break
                i -= 1
                back = True
                continue
            state[i] = 1
            nxt[i] = 0
        # state 1: the next consistent option of LED a
        a = order[i]
        taken = False
        while nxt[i] < nopt[a]:
            p = opts[a, nxt[i]]
            nxt[i] += 1
            if used[p]:
                continue
            ok = True
            for jb in range(i):
                b = order[jb]
                q = assign[b]
                if q >= 0 and (conflict[p, q] or abs(D[p, q] - Dm[a, b]) > tol[a, b]):
                    ok = False
                    break
            if ok:
                assign[a] = p
                used[p] = True
                count += 1
                taken = True
                break
        if taken:
            i += 1
            state[i] = 0
            continue
        if missing < max_missing:
            state[i] = 2
            missing += 1
            i += 1
            state[i] = 0
            continue
        i -= 1
        back = True
    if nsol == 0:
        return 1, np.empty((0, n), np.int64)
    return 0, sols[:nsol].copy()


class _Fit:
    __slots__ = ("R", "t", "rms", "rms_improper")

    def __init__(self, R, t, rms, rms_improper):
        self.R, self.t, self.rms, self.rms_improper = R, t, rms, rms_improper


_TABLES: dict = {}


def _marker_tables(marker: MarkerModel, cfg: IdentifyConfig):
    """Per marker and configuration: distances, tolerances (arrays and lists) and the
    (n, n, 1, 1) mask of distinct LED pairs (cached)."""
    key = (id(marker), cfg)
    hit = _TABLES.get(key)
    if hit is None or hit[0] is not marker:
        Dm = marker.distances
        tol = cfg.tol_abs_m + cfg.tol_rel * Dm
        off_diag = ~np.eye(marker.n, dtype=bool)[:, :, None, None]
        if len(_TABLES) > 256:
            _TABLES.clear()
        hit = (marker, (Dm, tol, Dm.tolist(), tol.tolist(), off_diag))
        _TABLES[key] = hit
    return hit[1]


_COPLANAR: dict = {}


def _coplanar_subset(marker: MarkerModel, mi, tol_m: float = 1e-3) -> bool:
    """Whether the LEDs ``mi`` of ``marker`` lie in one plane (cached per marker and subset)."""
    key = (id(marker), tuple(mi.tolist()))
    hit = _COPLANAR.get(key)
    if hit is None or hit[0] is not marker:
        p = marker.points[mi]
        c = p - p.mean(0)
        flat = bool(np.linalg.svd(c, compute_uv=False)[-1] < tol_m * np.sqrt(len(p)))
        if len(_COPLANAR) > 4096:
            _COPLANAR.clear()
        hit = (marker, flat)
        _COPLANAR[key] = hit
    return hit[1]
