"""Tests of ``handeye simulate`` (small seeded cases of the Sec. 4.1 experiment)."""

import json

import numpy as np
import pytest

from scipy.spatial.transform import Rotation

from irhandeye.calib.online import POLICIES
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.cli import main
from irhandeye.simulation import run_trial

METHOD_KEYS = {"mean_calibrations", "trials_without_calibration", "median_rotation_deg", "median_translation_mm",
               "final_rotation_deg", "final_translation_mm", "motion_pairs_per_calibration"}
ANCHORS = {"batch-optimum", "opencv-tsai", "opencv-park", "opencv-horaud", "opencv-andreff", "opencv-daniilidis"}


def test_json_has_exactly_the_keys_and_fused_reaches_the_batch_optimum(tmp_path, capsys):
    out = tmp_path / "out.json"
    rc = main(["simulate", "--trials", "3", "--stations", "120", "--seed", "1", "--anchor-trials", "1",
               "--jobs", "1", "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert set(data) == {"methods", "anchors", "opencv_criterion", "per_trial", "seconds"}
    assert [t["trial"] for t in data["per_trial"]] == [0, 1, 2]
    crit = data["opencv_criterion"]
    assert crit["trials"] == 1 and set(crit["rotation"]["anchors_rms"]) == ANCHORS - {"batch-optimum"}
    # the paper's policies calibrate from 2 motion pairs, adaptive+ from up to 20
    assert data["methods"]["adaptive"]["motion_pairs_per_calibration"] == {"min": 2, "median": 2.0, "max": 2}
    assert 3 <= data["methods"]["adaptive+"]["motion_pairs_per_calibration"]["max"] <= 20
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
    assert "simulate: 8/8 tasks" in text.err                # 3 trials + 5 OpenCV anchors of the first
    assert "criterion (RMS <= best anchor's" in text.out


def _inv(T):
    return np.linalg.inv(T)


def _rot_err_deg(A, B):
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).as_rotvec())))


def test_trial_numbers_match_an_independent_recomputation():
    # run_trial's anchors against cv2.calibrateHandEye called here on the same stream, with this test's own
    # conversions (numpy inverse, scipy angle), none of irhandeye.simulation's functions.
    cv2 = pytest.importorskip("cv2")
    task = {"trial": 0, "seed": 5, "stations": 100, "motion": "jumpy", "rot_noise": 0.002, "trans_noise": 0.005,
            "random_x": True, "rms": "truth", "policies": ["adaptive"], "anchors": True, "fig3_trial": 0}
    r = run_trial(task)
    from irhandeye.calib.synthetic import random_cam2gripper
    rng = np.random.default_rng(np.random.SeedSequence([5, 0]))
    X = random_cam2gripper(rng)
    s = simulate_stream(rng, 100, motion="jumpy", rot_noise=0.002, trans_noise=0.005, cam2gripper=X)
    target2cam = [_inv(P) for P in s.cam2marker]
    for method in ("tsai", "park"):
        R, t = cv2.calibrateHandEye([Q[:3, :3] for Q in s.gripper2base], [Q[:3, 3] for Q in s.gripper2base],
                                    [T[:3, :3] for T in target2cam], [T[:3, 3] for T in target2cam],
                                    method=getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}"))
        Xm = np.eye(4)
        Xm[:3, :3], Xm[:3, 3] = R, np.ravel(t)
        assert r["anchors"][f"opencv-{method}"][0] == pytest.approx(_rot_err_deg(Xm, X), rel=1e-6)
        assert r["anchors"][f"opencv-{method}"][1] == pytest.approx(1e3 * np.linalg.norm(Xm[:3, 3] - X[:3, 3]),
                                                                    rel=1e-6)
    # the batch optimum against an independent one: OpenCV's all-pairs Park (same data) is close to optimal
    park = r["anchors"]["opencv-park"]
    assert r["anchors"]["batch-optimum"][0] <= 1.5 * park[0] and r["anchors"]["batch-optimum"][1] <= 1.5 * park[1]
    # unseen model, random X, other noise: fused final within 1.5x batch, no worse than the best anchor here
    fused = r["methods"]["adaptive-fused"]["final"]
    best = np.min([v for k, v in r["anchors"].items() if k.startswith("opencv")], axis=0)
    assert fused[0] <= 1.5 * r["anchors"]["batch-optimum"][0]
    assert fused[1] <= 1.5 * r["anchors"]["batch-optimum"][1]
    assert fused[0] <= best[0] * 1.05
    # the per-calibration errors are the calibrations' own, recomputed here
    from irhandeye.calib.online import OnlineCalibrator
    cal = OnlineCalibrator("adaptive", rms="truth", cam2gripper_true=X, fuse=False)
    for t_, P, Q in zip(s.t, s.cam2marker, s.gripper2base):
        cal.add(t_, P, Q)
    errs = [_rot_err_deg(c.cam2gripper, X) for c in cal.calibrations]
    assert r["methods"]["adaptive"]["n"] == len(errs) >= 1
    assert r["methods"]["adaptive"]["median"][0] == pytest.approx(float(np.median(errs)), rel=1e-6)


def _per_trial(path):
    return json.loads(path.read_text())["per_trial"]


SMALL = ["simulate", "--trials", "4", "--stations", "80", "--seed", "3", "--anchor-trials", "1"]


def test_results_do_not_depend_on_the_number_of_local_workers(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(SMALL + ["--jobs", "1", "--json", str(a)]) == 0
    assert main(SMALL + ["--jobs", "2", "--json", str(b)]) == 0
    assert _per_trial(a) == _per_trial(b)


def _close(a, b, rel=1e-9):
    """Nested equality of JSON values, floats to ``rel``."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=rel, abs=1e-12)
    return a == b


@pytest.mark.xdist_group("ray")  # a Ray instance of all CPUs: one at a time, and not beside the clock-bound tests
def test_ray_executor_equals_the_local_one_trial_by_trial(tmp_path):
    pytest.importorskip("ray")
    a, b = tmp_path / "local.json", tmp_path / "ray.json"
    assert main(SMALL + ["--jobs", "1", "--json", str(a)]) == 0
    # starts a local Ray instance of 2 CPUs for the run and shuts it down after
    assert main(SMALL + ["--executor", "ray", "--jobs", "2", "--json", str(b)]) == 0
    local, ray_ = _per_trial(a), _per_trial(b)
    # equal to rounding: Ray's workers run BLAS single-threaded, this process may not (last-bit differences)
    assert len(local) == 4 and _close(local, ray_)
    assert any(t["calibrations"]["adaptive"] > 0 for t in local)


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
    assert main(["simulate", "--trials", "1", "--address", "auto"]) == 2
    assert "--address: only with --executor ray" in capsys.readouterr().err
    assert main(["simulate", "--trials", "1", "--jobs", "-1"]) == 2
    assert "--jobs: expected an integer >= 0" in capsys.readouterr().err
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
