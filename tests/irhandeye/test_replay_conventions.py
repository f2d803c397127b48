"""handeye replay with a robot log in another convention: refused naming the option, the fixture's X with it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from irhandeye.calib.transforms import invert, rotation_error_deg, translation_error
from irhandeye.cli import main
from irhandeye.formats.robot_csv import write_robot_csv
from irhandeye.robot.replay import read_robot_csv

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "fixtures" / "stopgo-raw"


def test_replay_base2gripper_robot_log_refused_then_right(tmp_path, capsys):
    if not (FIXTURE / "session.yaml").is_file():
        pytest.skip("fixture stopgo-raw not present")
    session = tmp_path / "session"
    session.mkdir()
    for f in FIXTURE.iterdir():
        if f.name == "frames":
            (session / "frames").symlink_to(f)
        elif f.is_file():
            shutil.copy(f, session / f.name)
    log = read_robot_csv(FIXTURE / "robot.csv")
    write_robot_csv(session / "robot.csv", log.track.t, invert(log.track.gripper2base))   # base2gripper
    out = tmp_path / "r.json"
    capsys.readouterr()
    assert main(["replay", str(session), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "add --robot-poses base2gripper" in err[-1] and not out.exists()
    assert main(["replay", str(session), "--out", str(out), "--quiet", "--robot-poses", "base2gripper"]) == 0
    X = np.array(json.loads(out.read_text())["cam2gripper"])
    X_true = np.array(yaml.safe_load((FIXTURE / "truth.yaml").read_text())["cam2gripper"], dtype=float)
    assert rotation_error_deg(X, X_true) < 0.1 and 1e3 * translation_error(X, X_true) < 1.5
