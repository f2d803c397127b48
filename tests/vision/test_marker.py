"""marker.yaml reading, writing and validation."""

import numpy as np
import pytest

from irhandeye.vision.marker import load_marker, make_marker, write_marker_yaml

PTS = [[0.0, 0.0, 0.0], [0.1, 0.055, 0.0], [0.005, 0.08, 0.0], [0.135, 0.105, 0.0], [0.025, 0.02, 0.03]]


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    pts = np.array(PTS) + rng.normal(0, 1e-4, (5, 3))
    m = make_marker(pts, name="five: non-coplanar")
    back = load_marker(write_marker_yaml(tmp_path / "marker.yaml", m))
    assert back.name == "five: non-coplanar"
    np.testing.assert_array_equal(back.points, pts)
    assert not back.coplanar
    assert make_marker(PTS[:4]).coplanar


def test_distances_match_scipy():
    from scipy.spatial.distance import cdist

    m = make_marker(PTS)
    np.testing.assert_allclose(m.distances, cdist(PTS, PTS))


@pytest.mark.parametrize(
    "points, message",
    [
        (PTS[:3], "at least 4 LEDs, got 3"),
        ([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.17, 0, 0]], "collinear"),
        ([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], "pairwise distances must differ"),
        ([[0, 0, 0], [50, 0, 0], [0, 80, 0], [90, 40, 0]], "metres"),
        ([[0, 0], [1, 1], [2, 0], [3, 1]], "x, y, z"),
    ],
)
def test_invalid_layouts(points, message):
    with pytest.raises(ValueError, match=message):
        make_marker(points, source="marker.yaml")


def test_damaged_files(tmp_path):
    p = tmp_path / "marker.yaml"
    p.write_text("name: x\n")
    with pytest.raises(ValueError, match=f"{p}: missing points"):
        load_marker(p)
    p.write_text("points: [[0, 0, 0], [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_marker(p)
    p.write_text("points:\n  - [0, 0, 0]\n  - [0.1, 0.055, 0]\n  - [0.005, 0.08, 0]\n")
    with pytest.raises(ValueError, match=f"{p}: points must hold at least 4 LEDs, got 3"):
        load_marker(p)
    with pytest.raises(ValueError, match="file not found"):
        load_marker(tmp_path / "none.yaml")
