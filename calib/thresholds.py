"""Motion-selection thresholds of Zhang, Shi and Liu: Eq. 1 and Algorithms I, II, III (Eq. 2-5).

All quantities are SI: ``sin_alpha0`` is a sine (no unit), ``beta0`` radians,
``d0`` metres. The paper's numbers are converted as follows (each is a reading
of the text, which gives no units):

* Algorithm II step 5 wraps an angle with 360 and 180: degrees, so here
  ``2 pi`` and ``pi``.
* Algorithm III step 3 clamps ``d0`` to 10 (below 0) and 150 (above dMax):
  millimetres (a robot controller's unit, and 150 is the natural value of
  dMax), so here 0.010 m and 0.150 m.
* alfaMin, betaMin, dMax have no value in the paper ("one can estimate them
  using Observations 1, 2, 4 of Tsai and Lenz"); the defaults below are ours
  and say why.

Algorithm I step 3 is read *sequentially*, each test on the value the previous
line left (read literally, on ``sin(alpha0)_new`` itself, the ``abs`` line
would always be overridden by the ``alfaMin`` line and have no effect).
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "ThresholdConfig",
    "Thresholds",
    "initial_thresholds",
    "fit_cubic",
    "eval_cubic",
    "normalise",
    "predict_sin_alpha0",
    "predict_beta0",
    "predict_d0",
    "predict_thresholds",
]


@dataclass(frozen=True)
class ThresholdConfig:
    """Parameters of the adaptive motion selection (Main Algorithm, Algorithms I-III).

    Attributes
    ----------
    n_initial : int
        N of Eq. 1 and Main Algorithm step 1: motions averaged for the initial
        thresholds (paper: 5).
    interval : int
        Main Algorithm step 2: failed candidate motions tolerated before the
        thresholds are relaxed (paper: 5).
    relax : float
        Steps 7 and 13: factor on ``sin_alpha0`` and ``beta0`` when no motion
        qualifies (paper: 0.8); ``d0`` is multiplied by ``loosen_d``.
    loosen_d : float
        Steps 7 and 13: factor on ``d0`` when no motion qualifies (paper: 1.2).
    tighten : float
        Step 15 (before five calibrations): factor on ``sin_alpha0`` and
        ``beta0`` after a calibration (paper: 1.2); ``d0`` is multiplied by
        ``shrink_d``.
    shrink_d : float
        Step 15: factor on ``d0`` after a calibration (paper: 0.8).
    n_regression : int
        Calibrations before Algorithms I-III take over (paper: 5, "the
        polynomial regression needs at least four sets of data"; four fit the
        cubic, the fifth predicts).
    alfa_min : float
        Algorithm I: lowest ``sin_alpha0``. Not given in the paper; sin(10 deg):
        by Tsai-Lenz Observation 1 the rotation error grows as 1/sin(alpha), and
        below 10 deg it is more than 5.8 times its value at 90 deg.
    sin_alpha_cap : float
        Algorithm I: value taken when the prediction reaches 1 (paper: 0.9).
    beta_min : float
        Algorithm II: lowest ``beta0``, radians. Not given in the paper; 5 deg:
        by Observation 2 the errors grow as 1/beta, and 5 deg is 87 times a
        0.1 % rotation noise (about 0.001 rad).
    d_max : float
        Algorithm III: highest ``d0``, metres (the paper's 150, read as mm).
    d_low : float
        Algorithm III: ``d0`` taken when the prediction is negative, metres
        (the paper's 10, read as mm).
    d_high : float
        Algorithm III: ``d0`` taken when the prediction exceeds ``d_max``,
        metres (the paper's 150, read as mm).
    """

    n_initial: int = 5
    interval: int = 5
    relax: float = 0.8
    loosen_d: float = 1.2
    tighten: float = 1.2
    shrink_d: float = 0.8
    n_regression: int = 5
    alfa_min: float = math.sin(math.radians(10.0))
    sin_alpha_cap: float = 0.9
    beta_min: float = math.radians(5.0)
    d_max: float = 0.150
    d_low: float = 0.010
    d_high: float = 0.150

    def __post_init__(self):
        if self.n_initial < 2:
            raise HandeyeError(f"n_initial: expected >= 2 motions, got {self.n_initial}")
        if self.interval < 0:
            raise HandeyeError(f"interval: expected >= 0, got {self.interval}")
        if self.n_regression < 5:
            raise HandeyeError(f"n_regression: expected >= 5 (4 fit, 1 predicts), got {self.n_regression}")
        for name in ("relax", "loosen_d", "tighten", "shrink_d", "d_max", "d_low", "d_high"):
            if not getattr(self, name) > 0:
                raise HandeyeError(f"{name}: expected > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Thresholds:
    """The three motion-selection thresholds.

    Attributes
    ----------
    sin_alpha0 : float
        Lowest sine of the angle between the rotation axes of the two motions (Rule 1).
    beta0 : float
        Lowest rotation angle of a motion, radians (Rule 2).
    d0 : float
        Highest translation of a gripper motion, metres (Rule 3).
    """

    sin_alpha0: float
    beta0: float
    d0: float

    def relaxed(self, config: ThresholdConfig, *, sin_alpha: bool, beta: bool, d: bool) -> "Thresholds":
        """Steps 7 and 13: relax the named thresholds (``sin_alpha0``, ``beta0`` times 0.8, ``d0`` times 1.2)."""
        return replace(
            self,
            sin_alpha0=self.sin_alpha0 * config.relax if sin_alpha else self.sin_alpha0,
            beta0=self.beta0 * config.relax if beta else self.beta0,
            d0=self.d0 * config.loosen_d if d else self.d0,
        )

    def tightened(self, config: ThresholdConfig) -> "Thresholds":
        """Step 15 before ``n_regression`` calibrations: ``sin_alpha0``, ``beta0`` times 1.2, ``d0`` times 0.8."""
        return Thresholds(self.sin_alpha0 * config.tighten, self.beta0 * config.tighten,
                          self.d0 * config.shrink_d)


def initial_thresholds(sin_alpha, beta, d) -> Thresholds:
    """Initial thresholds as the means over the first N motions (Eq. 1).

    Parameters
    ----------
    sin_alpha : (m,) array_like
        Sines of the angles between the rotation axes of consecutive motions.
    beta : (N,) array_like
        Rotation angles of the motions, radians.
    d : (N,) array_like
        Translation lengths ``||t_a||`` of the gripper motions, metres.
    """
    vals = []
    for name, a in (("sin_alpha", sin_alpha), ("beta", beta), ("d", d)):
        arr = np.asarray(a, dtype=float).reshape(-1)
        if arr.size == 0 or not np.all(np.isfinite(arr)):
            raise HandeyeError(f"{name}: expected at least one finite value, got {arr.tolist()}")
        vals.append(float(arr.mean()))
    return Thresholds(*vals)


def fit_cubic(x, y) -> np.ndarray:
    """Least-squares cubic ``y = b0 + b1 x + b2 x^2 + b3 x^3`` through the points (Eq. 2-3).

    Solves the paper's centred normal equations (Eq. 3: the L matrix of
    ``x, x^2, x^3`` about their means) for ``b1, b2, b3`` and takes
    ``b0 = ybar - b1 xbar1 - b2 xbar2 - b3 xbar3``. With exactly four points of
    distinct ``x`` this is the interpolating cubic of Eq. 4. A singular L (repeated
    ``x``) is solved in the least-norm sense.

    Parameters
    ----------
    x, y : (m,) array_like, m >= 1

    Returns
    -------
    (4,) float ndarray
        ``b0, b1, b2, b3``.
    """
    xa = [float(v) for v in np.asarray(x, dtype=float).reshape(-1)]
    ya = [float(v) for v in np.asarray(y, dtype=float).reshape(-1)]
    if len(xa) != len(ya) or not xa:
        raise HandeyeError(f"fit_cubic: expected x and y of the same non-zero length, got {len(xa)} and {len(ya)}")
    if not all(math.isfinite(v) for v in xa + ya):
        raise HandeyeError("fit_cubic: non-finite values")
    m = len(xa)
    powers = [(v, v * v, v * v * v) for v in xa]                     # x, x^2, x^3
    means = [sum(p[k] for p in powers) / m for k in range(3)]       # xbar1, xbar2, xbar3
    ybar = sum(ya) / m
    centred = [[p[k] - means[k] for k in range(3)] for p in powers]
    yc = [v - ybar for v in ya]
    # L_pq = sum (x^p - xbar_p)(x^q - xbar_q), L_p0 = sum (x^p - xbar_p)(y - ybar)
    L = [[sum(c[p] * c[q] for c in centred) for q in range(3)] for p in range(3)]
    L0 = [sum(c[p] * v for c, v in zip(centred, yc)) for p in range(3)]
    b = _solve3(L, L0)
    b0 = ybar - sum(bk * mk for bk, mk in zip(b, means))
    return np.array([b0, *b])


def _solve3(L, r) -> list:
    """Solve the 3x3 system L b = r (Cramer's rule); least-norm (``numpy.linalg.lstsq``) if singular."""
    (a, b, c), (d, e, f), (g, h, i) = L
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g      # cofactors of the first row
    det = a * co0 + b * co1 + c * co2
    scale = max(abs(v) for row in L for v in row)
    if scale == 0.0 or abs(det) <= 1e-12 * scale ** 3:
        return [float(v) for v in np.linalg.lstsq(np.array(L), np.array(r), rcond=None)[0]]
    r0, r1, r2 = r
    # b = adj(L) r / det
    return [(co0 * r0 + (c * h - b * i) * r1 + (b * f - c * e) * r2) / det,
            (co1 * r0 + (a * i - c * g) * r1 + (c * d - a * f) * r2) / det,
            (co2 * r0 + (b * g - a * h) * r1 + (a * e - b * d) * r2) / det]


def eval_cubic(b, x) -> float:
    """``b0 + b1 x + b2 x^2 + b3 x^3`` (Eq. 5)."""
    b0, b1, b2, b3 = (float(v) for v in b)
    return b0 + x * (b1 + x * (b2 + x * b3))


def normalise(values) -> np.ndarray:
    """Divide the RMS values by their maximum (Sec. 3.2); all-zero input stays zero."""
    v = np.asarray(values, dtype=float).reshape(-1)
    m = float(np.max(np.abs(v))) if v.size else 0.0
    return v / m if m > 0 else np.zeros_like(v)


def _predict(x, y) -> float:
    """Fit the cubic on the first four (x, y), evaluate it at the fifth x."""
    b = fit_cubic(x[:-1], y)
    return eval_cubic(b, x[-1])


def predict_sin_alpha0(rms_r_norm, sin_alpha_hist, config: ThresholdConfig = ThresholdConfig()) -> float:
    """Algorithm I: next ``sin_alpha0`` from normalised rmsR (Eq. 4-5) and its clamps.

    Parameters
    ----------
    rms_r_norm : (5,) array_like
        Normalised rmsR of the last five calibrations (oldest first).
    sin_alpha_hist : (4,) array_like
        ``sin_alpha0`` used by the first four of them.

    Step 3, read sequentially: a prediction <= 0 is replaced by its absolute
    value; then a value <= alfaMin becomes alfaMin; then a value >= 1 becomes 0.9.
    """
    s = _predict(np.asarray(rms_r_norm, float), np.asarray(sin_alpha_hist, float))
    if s <= 0.0:
        s = abs(s)
    if s <= config.alfa_min:
        s = config.alfa_min
    if s >= 1.0:
        s = config.sin_alpha_cap
    return float(s)


def _wrap_angle(beta: float) -> float:
    """Algorithm II step 5 in radians: ``while |b| > 2 pi: b = |b| - 2 pi``; ``if b > pi: b = 2 pi - b``."""
    two_pi = 2.0 * math.pi
    if abs(beta) > two_pi:  # the while loop in closed form (same result, no loop on huge values)
        beta = abs(beta) - two_pi * math.floor(abs(beta) / two_pi)
        if beta == 0.0:
            beta = two_pi  # |b| an exact multiple: the loop stops at 2 pi, not below
    if beta > math.pi:
        beta = two_pi - beta
    return beta


def predict_beta0(rms_r_norm, rms_t_norm, beta_hist, config: ThresholdConfig = ThresholdConfig()) -> float:
    """Algorithm II: next ``beta0`` (radians) from normalised rmsR and rmsT.

    beta1 from the rmsR cubic, beta2 from the rmsT cubic, each wrapped (step 5,
    360 and 180 degrees read as 2 pi and pi), ``beta0 = (3 beta1 + beta2) / 4``,
    raised to betaMin if below it (step 6).
    """
    beta_hist = np.asarray(beta_hist, float)
    b1 = _wrap_angle(_predict(np.asarray(rms_r_norm, float), beta_hist))
    b2 = _wrap_angle(_predict(np.asarray(rms_t_norm, float), beta_hist))
    b0 = (3.0 * b1 + b2) / 4.0
    if b0 < config.beta_min:
        b0 = config.beta_min
    return float(b0)


def predict_d0(rms_t_norm, d_hist, config: ThresholdConfig = ThresholdConfig()) -> float:
    """Algorithm III: next ``d0`` (metres) from normalised rmsT.

    Step 3: a negative prediction becomes 0.010 m, one above dMax becomes 0.150 m
    (the paper's 10 and 150, read as millimetres).
    """
    d = _predict(np.asarray(rms_t_norm, float), np.asarray(d_hist, float))
    if d < 0.0:
        d = config.d_low
    if d > config.d_max:
        d = config.d_high
    return float(d)


def predict_thresholds(saved: list[Thresholds], rms_rotation, rms_translation,
                       config: ThresholdConfig = ThresholdConfig()) -> Thresholds:
    """Algorithms I, II, III together over the last five calibrations (Main Algorithm step 15).

    Parameters
    ----------
    saved : list of 5 Thresholds
        Thresholds saved with each of the last five calibrations (step 14), oldest first.
    rms_rotation, rms_translation : (5,) array_like
        Their RMS values; each set is normalised by its maximum here.
    """
    if len(saved) != 5:
        raise HandeyeError(f"predict_thresholds: expected the last 5 calibrations, got {len(saved)}")
    rr = normalise(rms_rotation)
    rt = normalise(rms_translation)
    if rr.shape != (5,) or rt.shape != (5,):
        raise HandeyeError("predict_thresholds: expected 5 rmsR and 5 rmsT values")
    first4 = saved[:4]
    return Thresholds(
        sin_alpha0=predict_sin_alpha0(rr, [s.sin_alpha0 for s in first4], config),
        beta0=predict_beta0(rr, rt, [s.beta0 for s in first4], config),
        d0=predict_d0(rt, [s.d0 for s in first4], config),
    )
