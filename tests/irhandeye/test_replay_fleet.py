"""replay SESSION... --out-dir DIR: many sessions, one result each, a summary table; any executor."""

import csv
import json

import numpy as np
import pytest

from irhandeye.cli import main

SESSIONS = ["fixtures/stopgo-raw", "fixtures/eye-to-hand"]


def _results(d):
    return {name: json.loads((d / f"{name}.json").read_text()) for name in ("stopgo-raw", "eye-to-hand")}


def test_several_sessions_one_result_each_the_same_as_alone_and_whatever_the_workers(tmp_path, capsys):
    one, two = tmp_path / "one", tmp_path / "two"
    two.mkdir()                                                 # one is new: made by replay
    assert main(["replay", *SESSIONS, "--out-dir", str(one), "--jobs", "1", "--quiet"]) == 0
    assert main(["replay", *SESSIONS, "--out-dir", str(two), "--jobs", "2", "--quiet"]) == 0
    a, b = _results(one), _results(two)
    alone = tmp_path / "alone.json"
    assert main(["replay", SESSIONS[0], "--out", str(alone), "--quiet"]) == 0
    ref = json.loads(alone.read_text())
    np.testing.assert_allclose(a["stopgo-raw"]["cam2gripper"], ref["cam2gripper"], rtol=0, atol=1e-12)
    for name in a:
        assert a[name]["fused"] == b[name]["fused"]
    assert a["eye-to-hand"]["setup"] == "eye-to-hand"           # each session's own setup
    rows = list(csv.DictReader((one / "summary.csv").open()))
    assert [r["session"] for r in rows] == SESSIONS and all(r["status"] == "ok" for r in rows)
    assert float(rows[0]["std_rotation_deg"]) == pytest.approx(ref["fused"]["std_rotation_deg"])


def test_an_out_dir_whose_parent_is_missing_is_one_line_naming_both(tmp_path, capsys):
    out = tmp_path / "no" / "dir"
    assert main(["replay", *SESSIONS, "--out-dir", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("handeye replay: error: --out-dir: ") and str(out) in err[0], err
    assert f"nor does its parent {tmp_path / 'no'}" in err[0] and not (tmp_path / "no").exists()


def test_a_failing_session_is_one_line_and_the_others_go_on(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    assert main(["replay", SESSIONS[0], str(tmp_path / "missing"), "--out-dir", str(out), "--jobs", "1",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0] and "not found" in err[0]
    assert (out / "stopgo-raw.json").is_file()
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert rows[0]["status"] == "ok" and rows[1]["status"].startswith("error:")


@pytest.mark.xdist_group("ray")  # a Ray instance of all CPUs: one at a time, and not beside the clock-bound tests
def test_ray_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    loc, ray_ = tmp_path / "l", tmp_path / "r"
    loc.mkdir()
    ray_.mkdir()
    assert main(["replay", *SESSIONS, "--out-dir", str(loc), "--jobs", "1", "--quiet"]) == 0
    assert main(["replay", *SESSIONS, "--out-dir", str(ray_), "--executor", "ray", "--jobs", "2", "--quiet"]) == 0
    a, b = _results(loc), _results(ray_)
    for name in a:
        np.testing.assert_allclose(a[name]["translation_m"], b[name]["translation_m"], rtol=1e-9, atol=1e-12)
        assert a[name]["frames_used"] == b[name]["frames_used"]
