"""Motion selection for online hand-eye calibration: Shi's rules, the adaptive Main Algorithm, and ``adaptive+``.

A selector sees the stations one by one (``push``) and proposes motion pairs
to calibrate from (a :class:`Candidate`); the calibrator solves, checks and
reports back (``feedback``) with the RMS signal, which the adaptive policy
uses to set its next thresholds. Every threshold change goes to ``events``
(drained by the calibrator into its history). Each ``push`` costs O(1): the
selectors keep a bounded state, never the whole stream.

Station numbering: the calibrator's station labels (0-based) are reported;
the algorithms count in their own 0-based sequence of stations they were
given. Motions are ``A = inv(Q_i) Q_j`` (gripper, Q = ``gripper2base``) and
``B = inv(P_i) P_j`` (camera, P = ``cam2marker``).

Readings of the paper (Zhang, Shi, Liu, "An adaptive selection of motion for
online hand-eye calibration"), where its text is ambiguous or mistyped
----------------------------------------------------------------------------
* Eq. 1 averages over "the first N motions": stations 0..N give the motions
  ``m_n = inv(Q_{n-1}) Q_n``, n = 1..N; beta_n and d_n are their rotation
  angles and translation lengths, sin(alpha_n) the sines of the angles between
  the axes of consecutive motions (N - 1 values, as N motions have N - 1
  consecutive pairs).
* Step 3's ``Q_5`` is ``Q_N``: the base of A' is the last station of the
  initialisation (station N, which is 5 for N = 5 with 0-based stations, so
  the text is literally right for its N); step 2 starts i at N + 1. The base
  stays fixed while i grows, as in Shi's description (Sec. 2: "(P_1, Q_1) and
  (P_3, Q_3) ...").
* Step 5 tests ``theta`` which is theta' (the angle of A'), computed in step 4.
* Step 9 assigns ``A'`` but means A'' = inv(Q_i) Q_j (step 10 computes from
  "A' and A''").
* Step 11 tests theta' >= beta0, but theta' already passed in step 5 and A''
  is the motion being sought: it is read as theta'' >= beta0 (Rule 2 applied
  to the new motion). Likewise step 13's ``theta' <= beta0`` is theta''.
* Step 13 relaxes with ``<=`` / ``>=``: read as the strict negations of step
  11's tests (``sin < sin_alpha0``, ``theta'' < beta0``, ``||t''|| > d0``), so
  that exactly the failed tests are relaxed, as step 7 writes them (strict).
* Step 17 does not reset ``start``; without it the first failure after a
  calibration would count the whole previous search against ``interval``.
  Read as ``start <- j`` (as step 8 does).
* Step 15's factor 1.2 may push sin_alpha0 above 1; it is left so (faithful):
  the next failures relax it by 0.8 again (step 13).
* Shi's Rule 1 (Sec. 2) reads ``angle(k'_a, k''_a) <= alpha0``; a *minimal*
  threshold on an angle to make *large* means ``>=``. The angle is the one
  between the *lines* of the two axes, in [0, pi/2]: rotations about k and
  about -k turn about the same line (the degenerate case of one axis), and
  Observation 1 ties the rotation error to the sine of that angle, which is
  the same for k and -k. So the ``shi`` policy tests
  ``atan2(|k' x k''|, |k' . k''|) >= alpha0`` (equivalently the sine), with
  alpha0 the mean line angle of the first N motions' consecutive axes;
  ``sin_alpha0`` in its history is sin(alpha0). (The directed angle, pi for
  antiparallel axes, would pass exactly the degenerate pairs.) The adaptive
  policy uses sin(alpha) throughout (Sec. 3.1).
* Shi's A' search starts from the first station (Sec. 2: "(A', B') is first
  recovered from (P_1, Q_1) and (P_2, Q_2)"), not after the stations that set
  the thresholds: online, those N + 1 stations are still at hand when the
  thresholds are set, so they are searched then (a candidate they complete
  is proposed on the push that ended the initialisation, or on the next ones).
  The adaptive policy starts at Q_N, as its step 3 writes.
* Shi's search never relaxes: with fixed thresholds it can wait forever
  (the paper reports no calibration in 29 of 100 trials).

Why no calibration came: :func:`diagnose_selection` reads a selector's state
(Eq. 1's inputs, the current search and how its candidates failed) and says
it in terms of the data.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from irhandeye.calib.thresholds import ThresholdConfig, Thresholds, initial_thresholds, predict_thresholds
from irhandeye.calib.transforms import angle_axis_unchecked, axes_sin_cos_unchecked

__all__ = [
    "Candidate",
    "MotionFeatures",
    "motion_features",
    "features_between",
    "PaperSelector",
    "AdaptivePlusConfig",
    "AdaptivePlusSelector",
    "make_selector",
    "diagnose_selection",
]


@dataclass(frozen=True)
class MotionFeatures:
    """Rotation angle theta (radians, [0, pi]), unit axis k as a 3-tuple (zeros if theta ~ 0), translation length d (metres)."""

    theta: float
    axis: tuple
    d: float


def _inv_mul(Ti, Tj) -> np.ndarray:
    """inv(Ti) @ Tj for rigid (4, 4) transforms (no general inverse)."""
    R = Ti[:3, :3].T
    out = np.empty((4, 4))
    out[:3, :3] = R @ Tj[:3, :3]
    out[:3, 3] = R @ (Tj[:3, 3] - Ti[:3, 3])
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def motion_features(T) -> MotionFeatures:
    """Angle, axis and translation length of a motion (4, 4): the quantities of Rules 1-3."""
    rows = T[:3].tolist()
    theta, axis = angle_axis_unchecked(rows)
    tx, ty, tz = rows[0][3], rows[1][3], rows[2][3]
    return MotionFeatures(theta, axis, math.sqrt(tx * tx + ty * ty + tz * tz))


def features_between(Ti, Tj) -> MotionFeatures:
    """``motion_features(inv(Ti) @ Tj)`` without the 4x4 products (pure Python; O(1), a few microseconds)."""
    (a00, a01, a02, ax), (a10, a11, a12, ay), (a20, a21, a22, az) = Ti[:3].tolist()
    (b00, b01, b02, bx), (b10, b11, b12, by), (b20, b21, b22, bz) = Tj[:3].tolist()
    # R = Ri^T Rj: R[r][c] = sum_m Ri[m][r] Rj[m][c]
    R = ((a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21, a00 * b02 + a10 * b12 + a20 * b22),
         (a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21, a01 * b02 + a11 * b12 + a21 * b22),
         (a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21, a02 * b02 + a12 * b12 + a22 * b22))
    theta, axis = angle_axis_unchecked(R)
    dx, dy, dz = bx - ax, by - ay, bz - az          # ||Ri^T (tj - ti)|| = ||tj - ti||
    return MotionFeatures(theta, axis, math.sqrt(dx * dx + dy * dy + dz * dz))


def _sin_between(k1, k2) -> float:
    """Sine of the angle between two unit axes (0 if either is zero): ``||k1 x k2||``."""
    return axes_sin_cos_unchecked(k1, k2)[0]


def _line_angle(k1, k2) -> float:
    """Angle in [0, pi/2] between the *lines* of two rotation axes (0 if either is zero).

    Rotations about k and about -k turn about the same line: that is Rule 1's
    degenerate case, so the directed angle (pi for antiparallel axes) is not
    the quantity of Rule 1; the line angle is ``atan2(|k1 x k2|, |k1 . k2|)``,
    monotone in the sine that Observation 1 ties the error to.
    """
    s, c = axes_sin_cos_unchecked(k1, k2)
    return math.atan2(s, abs(c))


@dataclass(frozen=True)
class Candidate:
    """Motion pairs proposed for one calibration.

    Attributes
    ----------
    stations : tuple of int
        Station labels of the motions' end points: (i, j, k) for A' = i->j,
        A'' = j->k (the paper's two pairs); more for policies using more pairs.
    motions : tuple of (int, int)
        (start, end) station labels of each motion used.
    gripper_motions, cam_motions : (m, 4, 4) ndarray
        A and B of each motion.
    thresholds : Thresholds
        The thresholds in force (saved at step 14).
    sin_alpha : float
        Sine of the angle between the rotation axes of the last two motions.
    thetas : tuple of float
        Rotation angles of the motions, radians.
    axes : tuple of 3-tuples
        Unit rotation axes of the motions (zeros for no rotation).
    """

    stations: tuple
    motions: tuple
    gripper_motions: np.ndarray
    cam_motions: np.ndarray
    thresholds: Thresholds
    sin_alpha: float
    thetas: tuple
    axes: tuple = ()


def _th_event(kind: str, why: str, th: Thresholds, label: int, **extra) -> dict:
    e = {"event": kind, "why": why, "station": label, "sin_alpha0": th.sin_alpha0,
         "beta0": th.beta0, "d0": th.d0}
    e.update(extra)
    return e


class PaperSelector:
    """Shi's motion selection (``adaptive=False``) or the paper's Main Algorithm (``adaptive=True``).

    See the module docstring for every reading of the text. Steps refer to the
    Main Algorithm of Sec. 3.1.

    Parameters
    ----------
    adaptive : bool
        True: Main Algorithm steps 1-17 with Algorithms I-III. False: Shi's
        fixed thresholds from the first N motions, Rules 1-3, no relaxation,
        the A' search starting from the first station (P_1, Q_1).
    config : ThresholdConfig
    """

    def __init__(self, adaptive: bool = True, config: ThresholdConfig | None = None):
        self.adaptive = bool(adaptive)
        self.config = config or ThresholdConfig()
        self.name = "adaptive" if self.adaptive else "shi"
        self.events: list[dict] = []
        self.thresholds: Thresholds | None = None
        self.alpha0: float | None = None          # Shi's line-angle threshold (radians, [0, pi/2])
        self._n = -1                              # algorithm's station counter
        self._init: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._backlog: deque = deque()            # stations seen but not yet searched (Shi's start at P_1)
        self._phase = "init"
        self._base = None                         # (label, Q, P) of the start station of the motion sought
        self._first = None                        # (label, A', B', features) of the accepted A'
        self._start = 0
        self._pending = None
        self._saved: deque = deque(maxlen=self.config.n_regression)   # (Thresholds, rmsR, rmsT)
        self.calib_no = 0
        self.n_seen = 0                           # stations pushed
        # What diagnose_selection() reads: Eq. 1's inputs, and the search since the last progress.
        self.init_summary: dict | None = None
        self.search: dict = {}

    # -- the stream -------------------------------------------------------------------------
    def push(self, label: int, gripper2base: np.ndarray, cam2marker: np.ndarray) -> Candidate | None:
        """Take the next station; return motion pairs to calibrate from, or None."""
        if self._pending is not None:
            raise RuntimeError("feedback() must follow a candidate before the next push()")
        self._n += 1
        self.n_seen += 1
        if self._phase == "init":
            self._init.append((self._n, label, gripper2base, cam2marker))
            if len(self._init) == self.config.n_initial + 1:
                self._initialise()
                return self._drain()
            return None
        self._backlog.append((self._n, label, gripper2base, cam2marker))
        return self._drain()

    def _drain(self) -> Candidate | None:
        """Search the stations not searched yet, oldest first, until one completes a candidate."""
        while self._backlog:
            n, label, Q, P = self._backlog.popleft()
            if self._phase == "first":
                cand = self._seek_first(n, label, Q, P)
            else:
                cand = self._seek_second(n, label, Q, P)
            if cand is not None:
                return cand
        return None

    def _new_search(self, what: str) -> None:
        self.search = {"what": what, "base": self._base[0], "tried": 0, "fail_alpha": 0, "fail_beta": 0,
                       "fail_d": 0, "refused": 0, "max_theta": 0.0, "max_theta_d": float("nan"),
                       "min_d": float("inf"), "max_line_angle": 0.0, "relaxed": 0}

    def _note(self, f, ok_beta, ok_d, ok_a=True, line_angle=None) -> None:
        s = self.search
        s["tried"] += 1
        s["fail_beta"] += not ok_beta
        s["fail_d"] += not ok_d
        s["fail_alpha"] += not ok_a
        if f.theta > s["max_theta"]:
            s["max_theta"], s["max_theta_d"] = f.theta, f.d
        s["min_d"] = min(s["min_d"], f.d)
        if line_angle is not None:
            s["max_line_angle"] = max(s["max_line_angle"], line_angle)

    def _initialise(self) -> None:
        """Step 1 (Eq. 1) and step 2; Shi: the A' search from the first station."""
        Qs = [s[2] for s in self._init]
        feats = [features_between(Qs[m - 1], Qs[m]) for m in range(1, len(Qs))]
        sins = [_sin_between(a.axis, b.axis) for a, b in zip(feats, feats[1:])]
        lines = [_line_angle(a.axis, b.axis) for a, b in zip(feats, feats[1:])]
        th = initial_thresholds(sins, [f.theta for f in feats], [f.d for f in feats])
        label = self._init[-1][1]
        extra = {}
        self.init_summary = {"motions": len(feats), "stations": (self._init[0][1], label),
                             "max_theta": max(f.theta for f in feats), "beta0": th.beta0, "d0": th.d0,
                             "max_d": max(f.d for f in feats), "sin_alpha0": th.sin_alpha0}
        if not self.adaptive:
            # Shi's Rule 1 on the angle between the axes' lines; its threshold, the mean of the
            # first N motions', is stored as its sine so that the history shows the test applied.
            self.alpha0 = float(np.mean(lines))
            th = Thresholds(math.sin(self.alpha0), th.beta0, th.d0)
            extra["alpha0"] = self.alpha0
        self.thresholds = th
        self.events.append(_th_event("thresholds", f"initial thresholds: means over the first "
                                     f"{self.config.n_initial} motions (Eq. 1)", self.thresholds, label, **extra))
        if self.adaptive:
            self._base = self._init[-1][1:]       # step 3: Q_N (the text's Q_5)
            self._start = self._n + 1             # step 2: i <- N + 1, start <- i
        else:
            self._base = self._init[0][1:]        # Shi (Sec. 2): A' from (P_1, Q_1) and (P_i, Q_i), i = 2, 3, ...
            self._backlog.extend(self._init[1:])  # the stations that set the thresholds are still at hand
            self._start = 1
        self._init = []
        self._phase = "first"
        self._new_search("A'")

    def _seek_first(self, i, label, Q, P) -> None:
        """Steps 3-7 (or Shi's search for A')."""
        th = self.thresholds
        f = features_between(self._base[1], Q)
        ok_beta = f.theta >= th.beta0
        ok_d = f.d <= th.d0
        self._note(f, ok_beta, ok_d)
        if ok_beta and ok_d:                      # step 5 (theta read as theta')
            A = _inv_mul(self._base[1], Q)
            B = _inv_mul(self._base[2], P)
            self._first = (self._base[0], label, A, B, f)
            self.events.append(_th_event("select", f"A' = station {self._base[0]} -> {label}: theta' "
                                         f"{f.theta:.4g} rad >= beta0, ||t'|| {f.d:.4g} m <= d0", th, label,
                                         station_i=self._base[0], station_j=label))
            self._base = (label, Q, P)
            self._phase = "second"
            self._start = i + 1                   # step 8
            self._new_search("A''")
            return None
        if not self.adaptive or i - self._start <= self.config.interval:   # step 6
            return None
        self._relax(label, 7, "'", f, ok_beta=ok_beta, ok_d=ok_d)
        self._start = i + 1
        return None

    def _seek_second(self, j, label, Q, P) -> Candidate | None:
        """Steps 9-13 (or Shi's search for A'')."""
        th = self.thresholds
        f2 = features_between(self._base[1], Q)
        f1 = self._first[4]
        s = _sin_between(f1.axis, f2.axis)
        line = _line_angle(f1.axis, f2.axis)
        if self.adaptive:
            ok_a = s >= th.sin_alpha0
        else:
            ok_a = line >= self.alpha0            # Rule 1 on the lines of the axes
        ok_beta = f2.theta >= th.beta0
        ok_d = f2.d <= th.d0
        self._note(f2, ok_beta, ok_d, ok_a, line)
        if ok_a and ok_beta and ok_d:             # step 11 (theta' read as theta'')
            A2 = _inv_mul(self._base[1], Q)
            B2 = _inv_mul(self._base[2], P)
            i0, i1, A1, B1, _ = self._first
            self._pending = (j, label, Q, P, A2, B2, f2, (ok_a, ok_beta, ok_d))
            return Candidate(stations=(i0, i1, label), motions=((i0, i1), (i1, label)),
                             gripper_motions=np.stack([A1, A2]), cam_motions=np.stack([B1, B2]),
                             thresholds=th, sin_alpha=s, thetas=(f1.theta, f2.theta), axes=(f1.axis, f2.axis))
        self._fail_second(j, label, f2, s, (ok_a, ok_beta, ok_d))
        return None

    def _fail_second(self, j, label, f2, s, oks) -> None:
        """Steps 12-13: one more motion, or relax the failed tests."""
        if not self.adaptive or j - self._start <= self.config.interval:
            return
        ok_a, ok_beta, ok_d = oks
        if not (ok_a and ok_beta and ok_d):
            self._relax(label, 13, "''", f2, s, ok_a=ok_a, ok_beta=ok_beta, ok_d=ok_d)
        self._start = j + 1

    def _relax(self, label, step: int, prime: str, f, s: float = float("nan"), *, ok_a: bool = True,
               ok_beta: bool = True, ok_d: bool = True) -> None:
        """Step 7 (A', ``prime`` "'") or 13 (A'', "''"): relax the failed tests, count it, and say why."""
        self.thresholds = self.thresholds.relaxed(self.config, sin_alpha=not ok_a, beta=not ok_beta, d=not ok_d)
        self.search["relaxed"] += 1
        why = []
        if not ok_a:
            why.append(f"sin(alpha) {s:.4g} < sin_alpha0")
        if not ok_beta:
            why.append(f"theta{prime} {f.theta:.4g} < beta0")
        if not ok_d:
            why.append(f"||t{prime}|| {f.d:.4g} > d0")
        self.events.append(_th_event("thresholds", f"no A{prime} in {self.config.interval + 1} motions ("
                                     + ", ".join(why) + f"): relaxed (step {step})", self.thresholds, label))

    def feedback(self, accepted: bool, rms_rotation: float = float("nan"),
                 rms_translation: float = float("nan"), reason: str | None = None) -> None:
        """Report on the last candidate: calibrated (steps 14-17) or rejected by the calibrator's guard.

        ``reason`` (optional): the guard's words for a rejection, kept for :func:`diagnose_selection`.
        """
        if self._pending is None:
            raise RuntimeError("feedback() without a candidate")
        j, label, Q, P, A2, B2, f2, oks = self._pending
        self._pending = None
        if not accepted:
            # Treated as a failed candidate A'': keep A', go on with the next station (step 12).
            self.search["refused"] += 1
            if reason:
                self.search["refused_why"] = reason
            self._fail_second(j, label, f2, 0.0, oks)
            return
        th = self.thresholds
        self.calib_no += 1                                        # step 14
        self._saved.append((th, float(rms_rotation), float(rms_translation)))
        if self.adaptive:                                         # step 15
            if self.calib_no >= self.config.n_regression and all(
                    math.isfinite(v) for _, r, t in self._saved for v in (r, t)):
                saved = list(self._saved)
                self.thresholds = predict_thresholds([s[0] for s in saved], [s[1] for s in saved],
                                                     [s[2] for s in saved], self.config)
                why = "predicted from the last 5 calibrations (Algorithms I-III)"
            else:
                self.thresholds = th.tightened(self.config)
                why = "tightened after a calibration (step 15)"
            self.events.append(_th_event("thresholds", why, self.thresholds, label))
        self._first = (self._first[1], label, A2, B2, f2)         # step 16: A' <- A''
        self._base = (label, Q, P)                                # step 17: i <- j
        self._start = j + 1                                       # (start <- j, see module docstring)
        self._new_search("A''")


@dataclass(frozen=True)
class AdaptivePlusConfig:
    """Parameters of the ``adaptive+`` policy.

    Attributes
    ----------
    n_motions : int
        Motion pairs per calibration (the newest selected ones): more pairs
        average the noise down (Andreff's least squares takes any number).
    min_motions : int
        Motion pairs needed for the first calibration.
    window : int
        Candidate start stations kept (the last ``window`` stations since the
        end of the last selected motion).
    ema : float
        Weight of the newest consecutive motion in the running mean of the
        stream's rotation angle and translation length.
    quality : float
        A motion is selected when its score reaches ``quality`` times the
        running mean rotation of single steps.
    d_scale : float
        0 (default): the score is the rotation angle theta. > 0: theta times
        ``min(1, d_scale * d_ref / d)``, penalising translations longer than
        ``d_scale`` times the mean single step (Tsai-Lenz Observation 4).
    min_rotation : float
        Absolute floor of the gate, radians (1 deg, the calibrator's guard):
        a motion rotating less is never selected, whatever the stream's mean.
        Without it a start of pure translations (mean rotation ~ the noise,
        1e-5 rad) lets noise motions into the pool, whose axes are noise, and
        every calibration is refused until 20 real motions have pushed them out.
    min_gap : int
        Stations from one calibration to the next, at least (each selected
        motion still joins the pool). A calibration (Andreff on ``n_motions``
        pairs, the guard, the held-out residual) costs about 200 us here; one
        per 4 stations at most keeps the mean cost of ``add`` under 100 us on
        any stream, while short sessions with sparse selections lose little.

    Defaults were chosen on ``calib.synthetic`` streams (5 seeded trials of
    500 stations each, 0.1 % / 1 % noise, median error of the calibrations
    against the true X, ``rms="residual"``), against the paper's adaptive
    policy on the same streams:

    * random-walk: adaptive 12.0 calibrations/trial, 0.223 deg, 41.5 mm;
      adaptive+ 88.4, 0.105 deg, 19.3 mm (min_gap=1: 162, 0.105 deg, 19.2 mm).
    * bench-sweep: adaptive 10.8, 0.102 deg, 26.3 mm; adaptive+ 101.6, 0.028 deg,
      5.7 mm (min_gap=1: 111, 0.028 deg, 5.7 mm).
    * jumpy: adaptive 10.0, 0.062 deg, 12.4 mm; adaptive+ 73.4, 0.012 deg,
      3.1 mm (min_gap=1: 115, 0.012 deg, 3.0 mm).

    Also measured (min_gap=1): 10 motions per calibration instead of
    20 raised the errors by about 40 % (random-walk 0.148 deg, 28.3 mm);
    ``quality=2`` fails on "jumpy" (2.4 calibrations: single steps are already
    large); the translation penalty (``d_scale=1``) raised the translation
    error on random-walk from 33 to 56 mm (10 motions): a camera orbiting the
    marker translates in proportion to its rotation, so long motions are the
    informative ones; a window of 1 / 2 / 4 / 8 candidate starts gave
    70 / 137 / 162 / 165 calibrations on random-walk and 7 / 8 / 111 / 112 on
    bench-sweep.
    """

    n_motions: int = 20
    min_motions: int = 3
    window: int = 4
    ema: float = 0.1
    quality: float = 1.5
    d_scale: float = 0.0
    min_gap: int = 4
    min_rotation: float = math.radians(1.0)

    def __post_init__(self):
        if self.min_motions < 2 or self.n_motions < self.min_motions:
            raise HandeyeError(f"adaptive+: need 2 <= min_motions <= n_motions, got {self.min_motions}, {self.n_motions}")
        if self.window < 1:
            raise HandeyeError(f"adaptive+: window must be >= 1, got {self.window}")
        if self.min_gap < 1:
            raise HandeyeError(f"adaptive+: min_gap must be >= 1, got {self.min_gap}")
        if not 0 < self.ema <= 1:
            raise HandeyeError(f"adaptive+: ema must be in (0, 1], got {self.ema}")
        if not self.min_rotation >= 0:
            raise HandeyeError(f"adaptive+: min_rotation must be >= 0 radians, got {self.min_rotation}")


class AdaptivePlusSelector:
    """``adaptive+``: thresholds relative to the stream's own motion, a score, and N > 2 motion pairs.

    * The reference scales are running means (EMA) of the rotation angle and
      translation length of consecutive motions, so the selection adapts to
      any speed of motion without absolute thresholds (the calibrator's guard
      still rejects degenerate data).
    * At each station, every motion from one of the last ``window`` stations
      since the previous selected motion ended is a candidate; its score is
      its rotation angle (Tsai-Lenz Observation 2; optionally penalised for
      long translations, ``d_scale``). The best candidate is selected when its score reaches ``quality`` times
      the mean single-step rotation.
    * Each selected motion is kept (the newest ``n_motions``), and a new one
      gives a calibration from all kept motions, not from the last two (at
      most one per ``min_gap`` stations).
    * History: its ``beta0`` is the current gate (``quality`` times the mean
      single-step rotation, radians); it has no ``sin_alpha0`` or ``d0``
      (null), the calibrator's guard checks the axes instead.
    """

    name = "adaptive+"

    def __init__(self, config: AdaptivePlusConfig | None = None):
        self.config = config or AdaptivePlusConfig()
        self.events: list[dict] = []
        w = self.config.window
        self._labels = [0] * w                   # ring of candidate start stations
        self._Qs = np.zeros((w, 4, 4))
        self._Ps = np.zeros((w, 4, 4))
        self._count = 0                          # stations in the ring (<= w)
        self._head = 0                           # next slot to write
        self._pool: deque = deque(maxlen=self.config.n_motions)    # (start, end, A, B, features)
        self._prev = None
        self._theta_ref = None
        self._d_ref = None
        self._pending = None
        self._n_pushed = 0
        self._last_calibration = -(10 ** 9)
        self.thresholds: Thresholds | None = None
        self.best_score = 0.0                    # largest candidate score seen (radians), for diagnose_selection
        self.n_seen = 0
        self.refused = 0
        self.refused_why = None

    def push(self, label: int, gripper2base: np.ndarray, cam2marker: np.ndarray) -> Candidate | None:
        if self._pending is not None:
            raise RuntimeError("feedback() must follow a candidate before the next push()")
        cfg = self.config
        self._n_pushed += 1
        self.n_seen = self._n_pushed
        if self._prev is not None:
            f = features_between(self._prev[1], gripper2base)
            if self._theta_ref is None:
                self._theta_ref, self._d_ref = f.theta, f.d
            else:
                self._theta_ref += cfg.ema * (f.theta - self._theta_ref)
                self._d_ref += cfg.ema * (f.d - self._d_ref)
        self._prev = (label, gripper2base, cam2marker)
        cand = None
        if self._count and self._theta_ref is not None and self._theta_ref > 0:
            cand = self._best(label, gripper2base, cam2marker)
        h = self._head
        self._labels[h] = label
        self._Qs[h] = gripper2base
        self._Ps[h] = cam2marker
        self._head = (h + 1) % cfg.window
        self._count = min(self._count + 1, cfg.window)
        if cand is None and self._pending is not None:   # selected, but too few motions to calibrate yet
            self._accept_motion()
        return cand

    def _best(self, label, Q, P) -> Candidate | None:
        cfg = self.config
        w_size = cfg.window
        best_score, w = -1.0, -1
        for m in range(self._count):
            slot = (self._head - 1 - m) % w_size
            f = features_between(self._Qs[slot], Q)
            sc = f.theta
            if cfg.d_scale > 0 and f.d > 0:
                sc *= min(1.0, cfg.d_scale * max(self._d_ref, 1e-9) / f.d)
            if sc > best_score:
                best_score, w = sc, slot
        gate = max(cfg.quality * self._theta_ref, cfg.min_rotation)
        self.thresholds = Thresholds(float("nan"), gate, float("nan"))
        self.best_score = max(self.best_score, best_score)
        if best_score < gate:
            return None
        s_label, Qs_w, Ps_w = self._labels[w], self._Qs[w], self._Ps[w]
        A = _inv_mul(Qs_w, Q)
        B = _inv_mul(Ps_w, P)
        f = motion_features(A)
        pool = list(self._pool)[max(0, len(self._pool) - cfg.n_motions + 1):] + [(s_label, label, A, B, f)]
        self._pending = (s_label, label, Q, P, A, B, f)
        if len(pool) < cfg.min_motions or self._n_pushed - self._last_calibration < cfg.min_gap:
            return None
        prev_f = pool[-2][4]
        return Candidate(stations=(pool[-2][0], s_label, label),
                         motions=tuple((p[0], p[1]) for p in pool),
                         gripper_motions=np.stack([p[2] for p in pool]),
                         cam_motions=np.stack([p[3] for p in pool]),
                         thresholds=self.thresholds,
                         sin_alpha=_sin_between(prev_f.axis, f.axis),
                         thetas=tuple(p[4].theta for p in pool),
                         axes=tuple(p[4].axis for p in pool))

    def _accept_motion(self) -> None:
        s_label, label, Q, P, A, B, f = self._pending
        self._pending = None
        self._pool.append((s_label, label, A, B, f))
        # The next motion starts at this station: forget older candidate starts.
        self._labels[0] = label
        self._Qs[0] = Q
        self._Ps[0] = P
        self._head = 1 % self.config.window
        self._count = 1

    def feedback(self, accepted: bool, rms_rotation: float = float("nan"),
                 rms_translation: float = float("nan"), reason: str | None = None) -> None:
        if self._pending is None:
            raise RuntimeError("feedback() without a candidate")
        if not accepted:
            self.refused += 1
            self.refused_why = reason or self.refused_why
        # Kept either way: a rejected pool (e.g. one rotation axis so far) becomes usable
        # as soon as a motion about another axis joins it.
        if accepted:
            self._last_calibration = self._n_pushed
        self._accept_motion()


def make_selector(policy: str, config=None):
    """The selector of a policy name: ``shi``, ``adaptive`` or ``adaptive+``."""
    if policy == "shi":
        return PaperSelector(adaptive=False, config=config)
    if policy == "adaptive":
        return PaperSelector(adaptive=True, config=config)
    if policy == "adaptive+":
        return AdaptivePlusSelector(config=config)
    raise HandeyeError(f"policy: expected one of shi, adaptive, adaptive+, got {policy!r}")


def _deg(x: float) -> str:
    return f"{math.degrees(x):.2g} deg"


def _mm(x: float) -> str:
    return f"{1000 * x:.3g} mm"


def _rule23_fails(s: dict, th, *, moving: bool) -> list[str]:
    """The search's failures of Rules 2 and 3, in words (``moving``: say how far the largest rotation moved)."""
    fails = []
    if s["fail_beta"]:
        move = f", moving {_mm(s['max_theta_d'])}" if moving else ""
        fails.append(f"{s['fail_beta']} rotate less than beta0 = {_deg(th.beta0)} (Rule 2; the largest "
                     f"{_deg(s['max_theta'])}{move})")
    if s["fail_d"]:
        fails.append(f"{s['fail_d']} translate more than d0 = {_mm(th.d0)} (Rule 3; the shortest "
                     f"{_mm(s['min_d'])})")
    return fails


def diagnose_selection(selector, min_rotation: float = math.radians(1.0)) -> str:
    """Why a selector has made no calibration, in terms of the data (one line, for the user).

    Reads the selector's state: for ``shi`` and ``adaptive`` Eq. 1's inputs
    (``init_summary``) and the current search (``search``: the motions tried
    since A' was taken or the search restarted, which of Rules 1-3 they
    failed, and candidates the calibrator's guard refused); for ``adaptive+``
    its gate and the largest rotation it saw. ``min_rotation`` (radians) is
    the rotation below which a motion's axis is noise (the guard's 1 deg).

    Examples of the output::

        the first 5 motions rotate at most 0.0004 deg: shi's thresholds start at zero (beta0 2e-05 deg) ...
        A' = stations 0 -> 7 (12 deg); none of the 40 motions from station 7 since passes: 31 turn about
        an axis within alpha0 = 38 deg of A''s (Rule 1), ...
    """
    name = getattr(selector, "name", "?")
    n_seen = getattr(selector, "n_seen", 0)
    if isinstance(selector, AdaptivePlusSelector):
        gate = selector.thresholds.beta0 if selector.thresholds is not None else selector.config.min_rotation
        if n_seen < 2:
            return f"only {n_seen} station(s): adaptive+ needs motions"
        if selector.best_score < gate:
            return (f"no motion in {n_seen} stations rotates {_deg(gate)} or more (the largest "
                    f"{_deg(selector.best_score)}): adaptive+ needs rotations of at least "
                    f"{_deg(selector.config.min_rotation)}; move the robot's wrist")
        if selector._last_calibration >= 0:
            return f"adaptive+ made calibrations (the last at its station {selector._last_calibration - 1})"
        n_pool = len(selector._pool) + (selector._pending is not None)
        if n_pool < selector.config.min_motions:
            return (f"only {n_pool} motion(s) rotating {_deg(gate)} or more so far: adaptive+ calibrates from "
                    f"{selector.config.min_motions}; go on moving the wrist about other axes")
        why = f" ({selector.refused_why})" if selector.refused_why else ""
        return (f"the calibrator refused all {selector.refused} calibration(s) from the {n_pool} selected motions"
                f"{why}: rotate the wrist about at least two different axes")
    cfg = selector.config
    if selector.thresholds is None:
        return (f"only {n_seen} station(s): {name}'s thresholds are set from the first "
                f"{cfg.n_initial} motions ({cfg.n_initial + 1} stations)")
    init = selector.init_summary
    parts = []
    th = selector.thresholds
    small_start = init["max_theta"] < min_rotation
    if small_start:
        parts.append(f"the first {init['motions']} motions rotate at most {_deg(init['max_theta'])}: "
                     f"{name}'s thresholds start at zero (beta0 {_deg(init['beta0'])}"
                     + (", never changed by shi" if name == "shi" else "") + ")")
    s = selector.search
    if s.get("what") == "A'":
        if s["tried"] == 0:
            parts.append(f"no motion after the initial stations yet to take as A'")
        else:
            fails = _rule23_fails(s, th, moving=True)
            parts.append(f"no A' from station {s['base']}: of the {s['tried']} motions tried, " + ", ".join(fails))
    else:
        i0, i1 = selector._first[0], selector._first[1]
        th1 = selector._first[4].theta
        head = f"A' = stations {i0} -> {i1} rotates {_deg(th1)}"
        if th1 < min_rotation:
            head += f", too little to give an axis (its axis is noise), and it is kept while A'' is sought"
        if s["tried"] == 0:
            parts.append(head + "; no motion after it yet")
        else:
            fails = []
            if s["fail_alpha"]:
                lim = (f"alpha0 = {_deg(selector.alpha0)}" if selector.alpha0 is not None
                       else f"sin(alpha0) = {th.sin_alpha0:.2g}")
                fails.append(f"{s['fail_alpha']} turn about an axis too close to A''s ({lim}; Rule 1; the "
                             f"widest {_deg(s['max_line_angle'])})")
            fails += _rule23_fails(s, th, moving=False)
            if s["refused"]:
                fails.append(f"{s['refused']} passed but were refused by the calibrator"
                             + (f" ({s['refused_why']})" if s.get("refused_why") else ""))
            parts.append(head + f"; of the {s['tried']} motions from station {s['base']} tried as A'': "
                         + ", ".join(fails))
    if small_start:
        parts.append("move the robot's wrist in the first stations")
    elif name == "shi":
        parts.append("Shi's thresholds are fixed: try --policy adaptive or adaptive+")
    return "; ".join(parts)
