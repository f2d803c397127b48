import math

import numpy as np
import pytest

from irhandeye.calib.thresholds import (ThresholdConfig, Thresholds, _wrap_angle, eval_cubic, fit_cubic,
                              initial_thresholds, normalise, predict_beta0, predict_d0,
                              predict_sin_alpha0, predict_thresholds)

CFG = ThresholdConfig()
# Raw RMS values whose normalised form (divided by the max, 4) is 0.25, 0.5, 0.75, 1 and then 0.875.
RMS_UP = [1.0, 2.0, 3.0, 4.0, 3.5]
X_UP = [0.25, 0.5, 0.75, 1.0, 0.875]


def test_fit_cubic_recovers_a_known_cubic():
    # y = 1 + 2x - x^2 + 0.5x^3 at x = 0, 1, 2, 3 is 1, 2.5, 5, 11.5; at x = 4 it is 25.
    b = fit_cubic([0, 1, 2, 3], [1, 2.5, 5, 11.5])
    np.testing.assert_allclose(b, [1, 2, -1, 0.5], atol=1e-9)
    assert eval_cubic(b, 4.0) == pytest.approx(25.0, abs=1e-8)


def test_fit_cubic_is_least_squares_with_more_points():
    x = np.linspace(-1, 2, 9)
    y = 0.3 - x + 2 * x**3 + np.array([1, -1, 1, -1, 1, -1, 1, -1, 1]) * 0.01
    ref = np.polynomial.polynomial.polyfit(x, y, 3)
    np.testing.assert_allclose(fit_cubic(x, y), ref, atol=1e-10)


def test_fit_cubic_repeated_x_does_not_crash():
    b = fit_cubic([0.5, 0.5, 0.5, 0.5], [0.1, 0.2, 0.3, 0.4])
    assert eval_cubic(b, 0.5) == pytest.approx(0.25)


def test_eq1_initial_thresholds_are_means():
    th = initial_thresholds([0.5, 0.7], [0.1, 0.2, 0.3], [0.01, 0.02, 0.06])
    assert (th.sin_alpha0, th.beta0, th.d0) == pytest.approx((0.6, 0.2, 0.03))


def test_normalise_divides_by_max():
    np.testing.assert_allclose(normalise(RMS_UP), X_UP)
    np.testing.assert_allclose(normalise([0, 0, 0]), [0, 0, 0])


def test_algorithm_1_on_a_true_cubic():
    # sin(alpha0) = x^3 on the first four points, predicted at x = 0.875: 0.669921875.
    y = [x**3 for x in X_UP[:4]]
    assert predict_sin_alpha0(X_UP, y) == pytest.approx(0.875**3, abs=1e-12)


@pytest.mark.parametrize("line,expected", [
    (lambda x: 1 - 2 * x, 0.75),                      # -0.75 -> abs -> 0.75 (sequential reading)
    (lambda x: 0.1 * x, math.sin(math.radians(10))),  # 0.0875 <= alfaMin -> alfaMin
    (lambda x: 2 * x, 0.9),                           # 1.75 >= 1 -> 0.9
])
def test_algorithm_1_clamps(line, expected):
    y = [line(x) for x in X_UP[:4]]
    assert predict_sin_alpha0(X_UP, y) == pytest.approx(expected, abs=1e-12)


def test_algorithm_2_combines_both_cubics():
    rms_r = [0.25, 0.5, 0.75, 1.0, 0.5]
    rms_t = [1.0, 0.75, 0.5, 0.25, 0.25]
    beta_hist = [0.2, 0.3, 0.4, 0.5]  # = 0.1 + 0.4 rmsR = 0.6 - 0.4 rmsT
    # beta1 = 0.1 + 0.4 * 0.5 = 0.3, beta2 = 0.6 - 0.4 * 0.25 = 0.5, beta0 = (3 * 0.3 + 0.5) / 4
    assert predict_beta0(rms_r, rms_t, beta_hist) == pytest.approx(0.35, abs=1e-12)


def test_algorithm_2_wrap_in_radians():
    assert _wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi)
    assert _wrap_angle(-7.0) == pytest.approx(7.0 - 2 * math.pi)
    assert _wrap_angle(4.0) == pytest.approx(2 * math.pi - 4.0)
    assert _wrap_angle(-1.0) == -1.0                      # |b| <= 2 pi: the loop does not run
    assert _wrap_angle(5 * math.pi) == pytest.approx(math.pi)
    # A negative prediction ends at betaMin.
    assert predict_beta0(X_UP, X_UP, [-0.1, -0.2, -0.3, -0.4]) == pytest.approx(math.radians(5.0))


def test_algorithm_3_and_its_clamps_in_metres():
    x = [1.0, 0.75, 0.5, 0.25, 0.25]
    assert predict_d0(x, [0.06, 0.05, 0.04, 0.03]) == pytest.approx(0.03, abs=1e-12)
    assert predict_d0(x, [0.3, 0.0, -0.3, -0.6]) == pytest.approx(0.010)     # -0.6 < 0 -> 10 mm
    assert predict_d0(x, [-0.3, 0.0, 0.3, 0.6]) == pytest.approx(0.150)      # 0.6 > dMax -> 150 mm
    assert predict_d0(x, [0.01, 0.05, 0.09, 0.13]) == pytest.approx(0.13)    # inside: kept


def test_predict_thresholds_normalises_raw_rms():
    saved = [Thresholds(x**3, 0.1 + 0.4 * x, 0.02 + 0.04 * x) for x in X_UP]
    th = predict_thresholds(saved, RMS_UP, RMS_UP)
    assert th.sin_alpha0 == pytest.approx(0.875**3)
    assert th.beta0 == pytest.approx(0.1 + 0.4 * 0.875)
    assert th.d0 == pytest.approx(0.02 + 0.04 * 0.875)


def test_relax_and_tighten_factors():
    th = Thresholds(0.5, 0.2, 0.05)
    r = th.relaxed(CFG, sin_alpha=True, beta=False, d=True)
    assert (r.sin_alpha0, r.beta0, r.d0) == pytest.approx((0.4, 0.2, 0.06))
    t = th.tightened(CFG)
    assert (t.sin_alpha0, t.beta0, t.d0) == pytest.approx((0.6, 0.24, 0.04))


def test_config_validation():
    with pytest.raises(ValueError, match="n_regression"):
        ThresholdConfig(n_regression=4)
    with pytest.raises(ValueError, match="relax"):
        ThresholdConfig(relax=0)
