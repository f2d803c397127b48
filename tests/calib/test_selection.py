import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf
from irhandeye.calib.selection import (AdaptivePlusSelector, PaperSelector, features_between, make_selector,
                             motion_features)
from irhandeye.calib.thresholds import ThresholdConfig

PHI = math.asin(0.3)                                  # axes 17.46 deg apart: sin(alpha) = 0.3
AX_A = np.array([1.0, 0.0, 0.0])
AX_B = np.array([math.cos(PHI), math.sin(PHI), 0.0])


def step(axis, angle, trans):
    return tf.make_transform(Rotation.from_rotvec(np.asarray(axis) * angle).as_matrix(), trans)


def stations_from_steps(steps, start=None):
    q = np.eye(4) if start is None else start
    out = [q]
    for s in steps:
        q = q @ s
        out.append(q)
    return out


def test_motion_features_match_scipy_and_the_motion_convention():
    rng = np.random.default_rng(0)
    for k in range(50):
        Qi = tf.make_transform(Rotation.random(random_state=k).as_matrix(), rng.normal(size=3))
        rv = Rotation.random(random_state=100 + k).as_rotvec()
        if k % 5 == 0:
            rv *= (math.pi - 1e-4) / np.linalg.norm(rv)        # near pi
        Qj = Qi @ tf.make_transform(Rotation.from_rotvec(rv).as_matrix(), [0.1, -0.2, 0.2])
        f = motion_features(tf.motion(Qi, Qj))
        assert f.theta == pytest.approx(np.linalg.norm(rv), abs=1e-9)
        np.testing.assert_allclose(f.axis, rv / np.linalg.norm(rv), atol=1e-6)
        assert f.d == pytest.approx(0.3, abs=1e-12)
        h = features_between(Qi, Qj)          # the same without forming the motion
        assert h.theta == pytest.approx(f.theta, abs=1e-12) and h.d == pytest.approx(f.d, abs=1e-12)
        np.testing.assert_allclose(h.axis, f.axis, atol=1e-9)
        # The motion in the other convention (Qj Qi^-1) has the same angle but, in general, another axis.
        g = motion_features(Qj @ tf.invert(Qi))
        assert not np.allclose(g.axis, f.axis, atol=1e-3)


def init_steps():
    """Five motions: angles 0.1..0.5 rad, translations 0.01..0.05 m, axes alternating 17.46 deg apart."""
    axes = [AX_A, AX_B, AX_A, AX_B, AX_A]
    return [step(ax, 0.1 * (n + 1), [0.0, 0.0, 0.01 * (n + 1)]) for n, ax in enumerate(axes)]


@pytest.mark.parametrize("adaptive", [True, False])
def test_eq1_initial_thresholds_are_the_means_of_the_first_five_motions(adaptive):
    sel = PaperSelector(adaptive=adaptive)
    for n, Q in enumerate(stations_from_steps(init_steps())):
        assert sel.push(n, Q, Q) is None
    th = sel.thresholds
    assert th.sin_alpha0 == pytest.approx(0.3, abs=1e-12)     # four consecutive pairs, each 0.3
    assert th.beta0 == pytest.approx(0.3, abs=1e-12)          # mean of 0.1 .. 0.5
    assert th.d0 == pytest.approx(0.03, abs=1e-12)            # mean of 0.01 .. 0.05
    if not adaptive:
        assert sel.alpha0 == pytest.approx(PHI, abs=1e-12)
    assert sel.events[0]["event"] == "thresholds" and "Eq. 1" in sel.events[0]["why"]


def feed(sel, stations, first_label):
    out = []
    for n, Q in enumerate(stations):
        out.append(sel.push(first_label + n, Q, Q))
    return out


def test_step_7_relaxes_only_the_failed_threshold_after_interval_plus_two_candidates():
    sel = PaperSelector(adaptive=True)
    init = stations_from_steps(init_steps())
    feed(sel, init, 0)
    base = init[-1]
    # Candidates A' = base -> station rotating 0.05 rad (< beta0 0.3) with 5 mm (<= d0 30 mm).
    tiny = [base @ step(AX_A, 0.05, [0.005, 0, 0]) for _ in range(7)]
    feed(sel, tiny[:6], 6)
    assert sel.thresholds.beta0 == pytest.approx(0.3)         # i - start <= interval: no change yet
    feed(sel, tiny[6:], 12)
    assert sel.thresholds.beta0 == pytest.approx(0.3 * 0.8)   # step 7: beta0 * 0.8
    assert sel.thresholds.d0 == pytest.approx(0.03)           # the d test passed: unchanged
    assert sel.thresholds.sin_alpha0 == pytest.approx(0.3)
    assert "step 7" in sel.events[-1]["why"]


def test_shi_never_relaxes():
    sel = PaperSelector(adaptive=False)
    init = stations_from_steps(init_steps())
    feed(sel, init, 0)
    feed(sel, [init[-1] @ step(AX_A, 0.05, [0.005, 0, 0]) for _ in range(50)], 6)
    assert (sel.thresholds.sin_alpha0, sel.thresholds.beta0, sel.thresholds.d0) == pytest.approx((0.3, 0.3, 0.03))


def shi_with_a_first_motion():
    """Shi after five motions of mean 0.3 rad, 30 mm, axes 17.46 deg apart; A' = station 0 -> 1 about x."""
    sel = PaperSelector(adaptive=False)
    angles = [0.4, 0.2, 0.3, 0.3, 0.3]
    trans = [0.01, 0.05, 0.03, 0.03, 0.03]
    axes = [AX_A, AX_B, AX_A, AX_B, AX_A]
    init = stations_from_steps([step(ax, a, [0.0, 0.0, d]) for ax, a, d in zip(axes, angles, trans)])
    assert all(c is None for c in feed(sel, init, 0))
    assert sel.alpha0 == pytest.approx(PHI, abs=1e-12)
    sel_events = [e for e in sel.events if e["event"] == "select"]
    # Shi starts from (P_1, Q_1): A' = station 0 -> 1 (0.4 rad >= beta0, 10 mm <= d0), found among the
    # stations that set the thresholds
    assert [(e["station_i"], e["station_j"]) for e in sel_events] == [(0, 1)]
    return sel, init[1]


@pytest.mark.parametrize("deg,passes", [(0.0, False), (180.0, False), (170.0, False), (10.0, False),
                                        (60.0, True), (120.0, True), (90.0, True)])
def test_shi_rule_1_is_on_the_line_of_the_axes(deg, passes):
    # A'' about an axis `deg` from A''s (x): antiparallel axes (180) turn about the same line, the
    # degenerate case; 170 deg apart is a line 10 deg off, below alpha0 = 17.46 deg; 120 deg is 60 deg.
    sel, q1 = shi_with_a_first_motion()
    a = math.radians(deg)
    axis = [math.cos(a), math.sin(a), 0.0]
    q = q1 @ step(axis, 0.5, [0.0, 0.0, 0.002])
    cand = sel.push(6, q, q)
    assert (cand is not None) is passes
    if passes:
        assert cand.stations == (0, 1, 6)
        assert cand.sin_alpha == pytest.approx(abs(math.sin(a)), abs=1e-9)
        # the threshold in the history is the sine of Shi's alpha0
        assert cand.thresholds.sin_alpha0 == pytest.approx(math.sin(PHI), abs=1e-12)


def test_shi_proposes_a_calibration_the_initial_stations_complete():
    # A' = 0 -> 1 and A'' = 1 -> 2 pass among the stations that set the thresholds: the push that ends the
    # initialisation (station 5) proposes (0, 1, 2); the next candidate of those stations, (1, 2, 3), comes
    # on the next push, one candidate at a time.
    sel = PaperSelector(adaptive=False)
    axes = [AX_A, [0.0, 1.0, 0.0], AX_A, AX_B, AX_A]          # line angles 90, 90, 17.5, 17.5: alpha0 53.7 deg
    angles = [0.4, 0.4, 0.4, 0.4, 0.2]                         # beta0 0.36 rad
    trans = [0.01, 0.01, 0.01, 0.01, 0.03]                     # d0 14 mm
    init = stations_from_steps([step(ax, a, [0.0, 0.0, d]) for ax, a, d in zip(axes, angles, trans)])
    got = []
    for n, q in enumerate(init + [init[-1]]):
        c = sel.push(n, q, q)
        if c is not None:
            got.append((n, c.stations))
            sel.feedback(True, 0.1, 0.1)
    assert got == [(5, (0, 1, 2)), (6, (1, 2, 3))]


def run_main_algorithm(n_calibrations, rms_r, rms_t):
    """Init as above, then one-step motions of 0.5 rad, 1 mm, about x and y alternately; every A'' qualifies."""
    sel = PaperSelector(adaptive=True)
    stations = stations_from_steps(init_steps())
    feed(sel, stations, 0)
    q = stations[-1]
    label = 6
    used = []
    axes = [np.array([1.0, 0, 0]), np.array([0, 1.0, 0])]
    k = 0
    while len(used) < n_calibrations:
        q = q @ step(axes[k % 2], 0.5, [0.001, 0, 0])
        k += 1
        cand = sel.push(label, q, q)
        if cand is not None:
            used.append(cand.thresholds)
            sel.feedback(True, rms_r[len(used) - 1], rms_t[len(used) - 1])
        label += 1
    return sel, used


def test_step_15_tightens_before_five_calibrations():
    sel, used = run_main_algorithm(4, [1, 1, 1, 1], [1, 1, 1, 1])
    assert used[0].sin_alpha0 == pytest.approx(0.3)
    for a, b in zip(used, used[1:]):
        assert b.sin_alpha0 == pytest.approx(a.sin_alpha0 * 1.2)
        assert b.beta0 == pytest.approx(a.beta0 * 1.2)
        assert b.d0 == pytest.approx(a.d0 * 0.8)
    # Candidates are (i, j, k) with A' = i -> j and A'' = j -> k, consecutive after each calibration.
    assert sel.thresholds.sin_alpha0 == pytest.approx(0.3 * 1.2**4)


def test_algorithms_1_to_3_take_over_after_five_calibrations():
    rms_r = [1.0, 2.0, 3.0, 4.0, 3.5]
    rms_t = [4.0, 3.0, 2.0, 1.0, 1.0]
    sel, used = run_main_algorithm(5, rms_r, rms_t)
    x_r = np.array(rms_r) / 4.0
    x_t = np.array(rms_t) / 4.0
    P = np.polynomial.polynomial
    sin_hist = [u.sin_alpha0 for u in used[:4]]
    beta_hist = [u.beta0 for u in used[:4]]
    d_hist = [u.d0 for u in used[:4]]
    # Independent reference: numpy's polyfit through the four points, evaluated at the fifth.
    s_new = P.polyval(x_r[4], P.polyfit(x_r[:4], sin_hist, 3))
    b1 = P.polyval(x_r[4], P.polyfit(x_r[:4], beta_hist, 3))
    b2 = P.polyval(x_t[4], P.polyfit(x_t[:4], beta_hist, 3))
    d_new = P.polyval(x_t[4], P.polyfit(x_t[:4], d_hist, 3))
    assert 0.17 < s_new < 1 and 0 < b1 < math.pi and 0 < b2 < math.pi and 0 < d_new < 0.15  # no clamp applies
    th = sel.thresholds
    assert th.sin_alpha0 == pytest.approx(s_new, rel=1e-9)
    assert th.beta0 == pytest.approx(max((3 * b1 + b2) / 4, math.radians(5)), rel=1e-9)
    assert th.d0 == pytest.approx(d_new, rel=1e-9)
    assert "Algorithms I-III" in sel.events[-1]["why"]


def test_step_13_relaxes_only_failed_tests():
    sel = PaperSelector(adaptive=True, config=ThresholdConfig(interval=2))
    stations = stations_from_steps(init_steps())
    feed(sel, stations, 0)
    q = stations[-1] @ step(AX_A, 0.5, [0.001, 0, 0])        # A' found at once
    sel.push(6, q, q)
    assert sel.events[-1]["event"] == "select"
    # A'' candidates: good angle and axis (y), but 0.2 m of translation (> d0 = 0.03)
    far = q @ step([0, 1.0, 0], 0.5, [0.2, 0, 0])
    for label in range(7, 7 + 4):
        assert sel.push(label, far, far) is None
    th = sel.thresholds
    assert th.d0 == pytest.approx(0.03 * 1.2)
    assert (th.sin_alpha0, th.beta0) == pytest.approx((0.3, 0.3))
    assert "step 13" in sel.events[-1]["why"] and "||t''||" in sel.events[-1]["why"]


def test_adaptive_plus_calibrates_from_all_kept_motions():
    sel = AdaptivePlusSelector()
    rng = np.random.default_rng(2)
    q = np.eye(4)
    got = None
    for label in range(60):
        cand = sel.push(label, q, q)
        if cand is not None:
            got = cand
            sel.feedback(True, 0.0, 0.0)
        q = q @ step(Rotation.random(random_state=label).as_rotvec() / math.pi, 0.2 + 0.3 * rng.random(),
                     rng.normal(0, 0.01, 3))
    assert got is not None
    assert len(got.motions) == sel.config.n_motions          # the newest ten selected motions
    # motions do not overlap: each starts at or after the end of the previous one
    assert all(a[1] <= b[0] for a, b in zip(got.motions, got.motions[1:]))
    assert all(a[0] < a[1] for a in got.motions)


def test_make_selector_names():
    assert make_selector("shi").name == "shi"
    assert make_selector("adaptive").name == "adaptive"
    assert make_selector("adaptive+").name == "adaptive+"
    with pytest.raises(ValueError, match="policy"):
        make_selector("best")
