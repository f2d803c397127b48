"""Tests of ``handeye simulate`` (small seeded cases of the Sec. 4.1 experiment)."""

import json

import numpy as np
import pytest

from calib.fused import batch_optimum
from calib.online import POLICIES
from calib.synthetic import simulate_stream
from calib.transforms import rotation_error_deg, translation_error
from handeye.cli import main
from handeye.cmd_simulate import opencv_anchor, run_trial

METHOD_KEYS = {"mean_calibrations", "trials_without_calibration", "median_rotation_deg", "median_translation_mm",
               "final_rotation_deg", "final_translation_mm"}
ANCHORS = {"batch-optimum", "opencv-tsai", "opencv-park", "opencv-horaud", "opencv-andreff", "opencv-daniilidis"}


def test_json_has_exactly_the_keys_and_fused_reaches_the_batch_optimum(tmp_path, capsys):
    out = tmp_path / "out.json"
    rc = main(["simulate", "--trials", "3", "--stations", "120", "--seed", "1", "--anchor-trials", "1",
               "--jobs", "1", "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert set(data) == {"methods", "anchors", "seconds"}
    expected_methods = set(POLICIES) | {"adaptive-fused"}
    assert set(data["methods"]) == expected_methods
    for m in data["methods"].values():
        assert set(m) == METHOD_KEYS
    assert set(data["anchors"]) == ANCHORS
    for a in data["anchors"].values():
        assert set(a) == {"rotation_deg", "translation_mm"}
    fused = data["methods"]["adaptive-fused"]
    batch = data["anchors"]["batch-optimum"]
    assert fused["final_rotation_deg"] <= 1.5 * batch["rotation_deg"]
    assert fused["final_translation_mm"] <= 1.5 * batch["translation_mm"]
    # the fused X is far better than the paper's per-pair calibrations
    assert fused["final_translation_mm"] < data["methods"]["adaptive"]["median_translation_mm"]
    assert data["methods"]["adaptive-fused"]["mean_calibrations"] == data["methods"]["adaptive"]["mean_calibrations"]
    text = capsys.readouterr()
    assert "36.43" in text.out and "OpenCV on the first 1" in text.out
    assert "simulate: 3/3 trials" in text.err


def test_trial_numbers_match_an_independent_recomputation():
    # run_trial's batch-optimum and OpenCV anchors against the same stream rebuilt here.
    task = {"trial": 0, "seed": 5, "stations": 100, "motion": "jumpy", "rot_noise": 0.002, "trans_noise": 0.005,
            "random_x": True, "rms": "truth", "policies": ["adaptive"], "anchors": True, "fig3_trial": 0}
    r = run_trial(task)
    from calib.synthetic import random_cam2gripper
    rng = np.random.default_rng(np.random.SeedSequence([5, 0]))
    X = random_cam2gripper(rng)
    s = simulate_stream(rng, 100, motion="jumpy", rot_noise=0.002, trans_noise=0.005, cam2gripper=X)
    b = batch_optimum(s.cam2marker, s.gripper2base)
    assert r["anchors"]["batch-optimum"][0] == pytest.approx(rotation_error_deg(b.cam2gripper, X), rel=1e-6)
    Xt = opencv_anchor("tsai", s.cam2marker, s.gripper2base)
    assert r["anchors"]["opencv-tsai"][1] == pytest.approx(1e3 * translation_error(Xt, X), rel=1e-6)
    # unseen model, random X, other noise: fused final within 1.5x batch, no worse than the best anchor here
    fused = r["methods"]["adaptive-fused"]["final"]
    best = np.min([v for k, v in r["anchors"].items() if k.startswith("opencv")], axis=0)
    assert fused[0] <= 1.5 * r["anchors"]["batch-optimum"][0]
    assert fused[1] <= 1.5 * r["anchors"]["batch-optimum"][1]
    assert fused[0] <= best[0] * 1.05


@pytest.mark.parametrize("motion", ["pure-translation", "single-axis", "static"])
def test_degenerate_streams_yield_no_calibration_and_no_fused_x(tmp_path, capsys, motion):
    out = tmp_path / "d.json"
    assert main(["simulate", "--motion", motion, "--trials", "2", "--stations", "80", "--anchor-trials", "0",
                 "--jobs", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for name, m in data["methods"].items():
        assert m["mean_calibrations"] == 0.0, name
        assert m["trials_without_calibration"] == 2, name
        assert m["final_rotation_deg"] is None and m["final_translation_mm"] is None, name
    assert data["anchors"]["batch-optimum"] == {"rotation_deg": None, "translation_mm": None}
    assert "trial 1: no fused X:" in capsys.readouterr().out


def test_bad_values_exit_2(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--motion", "circle"])
    assert main(["simulate", "--trials", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("handeye simulate: error: --trials")
    assert main(["simulate", "--policy", "nope", "--trials", "1"]) == 2
    assert "--policy: expected one of" in capsys.readouterr().err
    # a bad output path is reported before the run, in one line
    assert main(["simulate", "--trials", "1", "--json", "/nonexistent/dir/out.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--json /nonexistent/dir/out.json: the directory does not exist" in err[0]


def test_plot_draws_figures_2_and_3(tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "fig.png"
    assert main(["simulate", "--trials", "2", "--stations", "80", "--anchor-trials", "0", "--jobs", "1",
                 "--policy", "shi", "--policy", "adaptive", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
