"""LED identification by pairwise distances: strays, hidden LEDs, mirrors, ambiguity."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.vision.identify import identify
from irhandeye.vision.marker import make_marker

M4 = make_marker([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0], [0.135, 0.105, 0]])
M5 = make_marker([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0], [0.135, 0.105, 0], [0.025, 0.02, 0.03]])


def _view(marker, seed, noise=3e-4):
    """LEDs in a camera frame that looks at the marker's front (+z towards the camera)."""
    rng = np.random.default_rng(seed)
    # camera 0.6-1.2 m in front, looking back at the marker: marker z axis points at the camera
    R = Rotation.from_euler("xyz", [180 + rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(0, 360)],
                            degrees=True).as_matrix()
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.6, 1.2)])
    X = marker.points @ R.T + t + rng.normal(0, noise, marker.points.shape)
    return X, R, t, rng


def _strays(rng, k, t):
    return t + rng.uniform(-0.15, 0.15, (k, 3))


@pytest.mark.parametrize("marker", [M4, M5])
def test_finds_the_permuted_marker_among_strays(marker):
    for seed in range(20):
        X, R, t, rng = _view(marker, seed)
        pts = np.vstack([X, _strays(rng, 4, t)])
        perm = rng.permutation(len(pts))
        res = identify(pts[perm], marker)
        assert res.ok, res.reason
        # candidate perm[j] ... the model index each point came from
        inv = np.argsort(perm)
        np.testing.assert_array_equal(np.sort(res.model_index), np.arange(marker.n))
        np.testing.assert_array_equal(res.point_index, inv[res.model_index])
        np.testing.assert_allclose(res.marker2cam[:3, :3], R, atol=0.02)


def test_one_hidden_led_of_five_is_tolerated_two_are_not():
    X, R, t, rng = _view(M5, 1)
    res = identify(np.vstack([X[[0, 1, 3, 4]], _strays(rng, 2, t)]), M5)
    assert res.ok and sorted(res.model_index.tolist()) == [0, 1, 3, 4]
    half = identify(np.vstack([X[[0, 4, 2]], _strays(rng, 3, t)]), M5)
    assert not half.ok


def test_four_led_marker_needs_all_four():
    X, R, t, rng = _view(M4, 2)
    res = identify(np.vstack([X[:3], _strays(rng, 3, t)]), M4)
    assert not res.ok


def test_only_strays_give_no_fit():
    """Random points where the marker would be: no fit (with the 3 mm + 1 % tolerance of
    earlier versions, 2 of these 300 frames passed for the 4-LED marker)."""
    rng = np.random.default_rng(9)
    wrong = 0
    for k in range(300):
        m = (8, 15)[k % 2]
        pts = np.array([0.0, 0.0, 0.9]) + rng.uniform(-0.075, 0.075, (m, 3))
        wrong += identify(pts, M4).ok + identify(pts, M5).ok
    assert wrong == 0


def test_mirrored_layouts_are_refused():
    # non-coplanar: the mirror image has the same distances but no rigid fit
    mirror5 = make_marker(M5.points * [-1, 1, 1])
    X, _, _, _ = _view(mirror5, 3, noise=1e-4)
    res = identify(X, M5)
    assert not res.ok and "mirror" in res.reason
    # coplanar: the mirror image fits only with the camera behind the LEDs
    mirror4 = make_marker(M4.points * [-1, 1, 1])
    X, _, _, _ = _view(mirror4, 4, noise=1e-4)
    res = identify(X, M4)
    assert not res.ok and "behind" in res.reason
    # the unmirrored marker under the same view is found
    X, _, _, _ = _view(M4, 4, noise=1e-4)
    assert identify(X, M4).ok


def test_two_copies_of_the_marker_are_ambiguous():
    X, R, t, _ = _view(M4, 5, noise=1e-4)
    res = identify(np.vstack([X, X + [0.3, 0.0, 0.0]]), M4)
    assert not res.ok and "ambiguous" in res.reason


def test_candidates_sharing_a_blob_are_not_both_used():
    X, R, t, rng = _view(M4, 6, noise=1e-4)
    # a wrong candidate close to LED 2 that reuses LED 2's left blob: allowed as an alternative only
    alt = X[2] + [0.0, 0.0, 0.0005]
    pts = np.vstack([X, alt])
    left = np.array([0, 1, 2, 3, 2])
    right = np.array([0, 1, 2, 3, 4])
    res = identify(pts, M4, left_index=left, right_index=right)
    assert res.ok
    assert len(set(left[res.point_index])) == 4


def _scene(rng, marker, kind):
    """Candidate points and blob indices: the marker (maybe a hidden LED), strays, a second copy,
    candidates sharing blobs (as stereo pairs do), a non-finite point, or strays only."""
    X, R, t, _ = _view(marker, int(rng.integers(1 << 30)))
    if kind == "hidden":
        X = X[rng.permutation(marker.n)[1:]]
    if kind == "copies":
        X = np.vstack([X, X + [0.25, 0.0, 0.0]])
    if kind == "strays":
        X = t + rng.uniform(-0.1, 0.1, (12, 3))
    if kind == "clusters":  # 4 candidates per LED: 4^n assignments, past the search's cap for n = 5
        X = np.repeat(X, 4, axis=0) + rng.normal(0, 1e-5, (4 * len(X), 3))
    pts = np.vstack([X, _strays(rng, int(rng.integers(0, 6)) if kind != "clusters" else 0, t)])
    if kind == "nan":
        pts[rng.integers(len(pts))] = np.nan
    m = len(pts)
    left = np.arange(m)
    right = np.arange(m)
    if kind == "shared":
        # extra candidates near real ones, made from one of their blobs
        k = int(rng.integers(1, 4))
        src = rng.integers(0, marker.n, k)
        pts = np.vstack([pts, pts[src] + rng.normal(0, 5e-4, (k, 3))])
        left = np.concatenate([left, src])
        right = np.concatenate([right, m + np.arange(k)])
    o = rng.permutation(len(pts))
    return pts[o], left[o], right[o]


@pytest.mark.parametrize("marker", [M4, M5])
def test_compiled_search_meets_the_assignments_of_the_reference(marker):
    """The compiled interpretation tree finds the same assignments, in the same order, as the
    recursive reference search, scene for scene."""
    from irhandeye.vision.identify import IdentifyConfig, _marker_tables, _search, _search_numpy

    rng = np.random.default_rng(21)
    cfg = IdentifyConfig()
    need = max(cfg.min_points, marker.n - cfg.max_missing, 3)
    Dm, tol = _marker_tables(marker, cfg)[:2]
    found = capped = 0
    for k in range(280):
        kinds = ("plain", "hidden", "copies", "strays", "nan", "shared", "clusters")
        pts, left, right = _scene(rng, marker, kinds[k % 7])
        ref = _search_numpy(pts, marker, cfg, need, left, right)
        code, sols = _search(pts, left, right, Dm, tol, need, cfg.max_missing, 256)
        assert (code == 0) == (ref is not None)
        if ref is not None:
            assert [tuple(r) for r in sols.tolist()] == ref
            found += 1
            capped += len(ref) > 256
    assert found > 100
    assert capped == (40 if marker.n == 5 else 0)


@pytest.mark.parametrize("marker", [M4, M5])
def test_the_backends_identify_alike(marker):
    """identify(backend="numpy") and the compiled one: the same LEDs, reasons and fits."""
    rng = np.random.default_rng(22)
    ok = 0
    for k in range(70):
        kinds = ("plain", "hidden", "copies", "strays", "nan", "shared", "clusters")
        pts, left, right = _scene(rng, marker, kinds[k % 7])
        a = identify(pts, marker, left_index=left, right_index=right, backend="compiled")
        b = identify(pts, marker, left_index=left, right_index=right, backend="numpy")
        assert (a.ok, a.reason) == (b.ok, b.reason)
        if a.ok:
            ok += 1
            np.testing.assert_array_equal(a.model_index, b.model_index)
            np.testing.assert_array_equal(a.point_index, b.point_index)
            np.testing.assert_allclose(a.marker2cam, b.marker2cam, atol=1e-12)
    assert ok > 20
