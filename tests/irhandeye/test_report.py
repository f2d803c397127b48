"""handeye report: the points it plots come from the result, the figure is written, errors are one line."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from irhandeye.cli import main
from irhandeye.plot import calibration_points, error_points, threshold_points


def _result(tmp_path):
    history = [
        {"event": "thresholds", "station_k": 5, "sin_alpha0": 0.6, "beta0": 0.4, "d0": 0.08},
        {"station_i": 5, "station_j": 9, "station_k": 14, "sin_alpha0": 0.6, "beta0": 0.4, "d0": 0.08,
         "rms_rotation": 0.002, "rms_translation": 0.01},
        {"event": "rejected", "station_k": 15, "reason": "small rotation"},
        {"station_i": 9, "station_j": 16, "station_k": 21, "sin_alpha0": 0.5, "beta0": 0.3, "d0": 0.05,
         "rms_rotation": 0.001, "rms_translation": 0.004, "rotation_error_deg": 0.03,
         "translation_error_mm": 0.4},
    ]
    fused = [{"station": s, "translation_m": [0.01 * s, 0.02, 0.1], "rotation_vector": [0.1, 0.0, 0.01 * s],
              "std_rotation_deg": 1.0 / s, "std_translation_mm": 5.0 / s, "converged": s > 18}
             for s in range(10, 22)]
    res = {"format": "handeye-result/1", "cam2gripper": np.eye(4).tolist(), "translation_m": [0, 0, 0],
           "quaternion_xyzw": [0, 0, 0, 1], "calibrations": 2, "frames_used": 21, "frames_skipped": 0,
           "history": history, "fused_history": fused}
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res))
    return path, res


def test_points_are_taken_from_the_history(tmp_path):
    _, res = _result(tmp_path)
    cal = calibration_points(res["history"])
    assert cal == {"station": [14, 21], "rms_rotation": [0.002, 0.001], "rms_translation": [0.01, 0.004]}
    thr = threshold_points(res["history"])
    assert thr["station"] == [5, 14, 21]
    assert thr["sin_alpha0"] == [0.6, 0.6, 0.5] and thr["d0"] == [0.08, 0.08, 0.05]
    err = error_points(res["history"])  # only the entry that knows its error against truth
    assert err == {"station": [21], "rotation_error_deg": [0.03], "translation_error_mm": [0.4]}


def test_report_writes_the_figure(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    path, _ = _result(tmp_path)
    out = tmp_path / "report.png"
    assert main(["report", str(path), "--out", str(out)]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape[:2] == (1350, 800)  # five panels: errors against truth known
    assert img.std() > 10  # not a blank canvas
    assert str(out) in capsys.readouterr().out


@pytest.mark.parametrize("content, expected", [
    (None, "file not found"),
    ("{not json", "not valid JSON"),
    ('{"format": "other"}', "handeye-result/1"),
])
def test_bad_result_is_one_line_exit_2(tmp_path, capsys, content, expected):
    path = tmp_path / "r.json"
    if content is not None:
        path.write_text(content)
    assert main(["report", str(path), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and str(path) in err[0]
    assert not (tmp_path / "x.png").exists()


def test_missing_matplotlib_is_one_line(tmp_path):
    path, _ = _result(tmp_path)
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from irhandeye.cli import main\n"
            f"sys.exit(main(['report', {str(path)!r}, '--out', {str(tmp_path / 'x.png')!r}]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "matplotlib is not installed" in lines[0]
    assert not (tmp_path / "x.png").exists()
