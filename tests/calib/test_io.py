import json
import math
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.io import read_poses_csv, write_result_json


def write_poses(path, rows, header="t,ok,x,y,z,rx,ry,rz,residual_m"):
    with open(path, "w") as f:
        f.write(header + "\n")
        for r in rows:
            f.write(",".join(str(v) for v in r) + "\n")


def test_reads_poses_as_cam2marker_with_ur_rotation_vectors(tmp_path):
    p = tmp_path / "poses.csv"
    write_poses(p, [[0.0, 1, 0.1, 0.2, 0.3, 0.0, 0.0, math.pi / 2, 0.0004],
                    [0.5, 0, "", "", "", "", "", "", ""],
                    [1.0, 1, -0.1, 0.0, 0.5, 0.1, -0.2, 0.3, 0.0002]])
    log = read_poses_csv(p, warn=lambda s: None)
    assert log.t.tolist() == [0.0, 1.0] and log.rows_skipped == 0 and log.rows_without_marker == 1
    P0 = log.cam2marker[0]
    # 90 deg about z: the camera's x axis is the marker's y axis; its origin sits at (0.1, 0.2, 0.3).
    np.testing.assert_allclose(P0 @ [1, 0, 0, 1], [0.1, 1.2, 0.3, 1], atol=1e-12)
    np.testing.assert_allclose(log.cam2marker[1][:3, :3], Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(),
                               atol=1e-12)


def test_bad_rows_are_skipped_counted_and_named(tmp_path):
    p = tmp_path / "poses.csv"
    write_poses(p, [[0.0, 1, 0, 0, 0.5, 0, 0, 0, 0],
                    [1.0, 1, 0, "nan", 0.5, 0, 0, 0, 0],         # non-finite
                    [2.0, 1, 0, 0, 0.5, 0, 0],                   # short row
                    [3.0, 2, 0, 0, 0.5, 0, 0, 0, 0],             # ok must be 0/1
                    [2.5, 1, 0, 0, 0.5, 0, 0, 0, 0],             # fine (after the bad t=3.0 row)
                    [1.5, 1, 0, 0, 0.5, 0, 0, 0, 0],             # back in time
                    [4.0, 1, 0, 0, "inf", 0, 0, 0, 0]])
    lines = []
    log = read_poses_csv(p, warn=lines.append)
    assert log.t.tolist() == [0.0, 2.5]
    assert log.rows_skipped == 5 and len(lines) == 5 and list(log.warnings) == lines
    assert "line 3" in lines[0] and "finite" in lines[0] and str(p) in lines[0]
    assert "fields" in lines[1] and "ok" in lines[2] and "back in time" in lines[3]


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_poses_csv(tmp_path / "missing.csv")
    p = tmp_path / "p.csv"
    write_poses(p, [[0, 1, 0, 0, 0, 0, 0, 0]], header="t,x,y,z,rx,ry,rz,ok")
    with pytest.raises(ValueError, match=r"p.csv: expected header t,ok,x,y,z,rx,ry,rz"):
        read_poses_csv(p)
    p.write_text("")
    with pytest.raises(ValueError, match="empty file"):
        read_poses_csv(p)


def test_write_result_json_is_atomic_and_plain_json(tmp_path):
    out = tmp_path / "r.json"
    out.write_text("old")
    write_result_json(out, {"a": np.eye(2), "b": np.float64(1.5), "c": float("nan"), "d": np.int64(3),
                            "e": (True, None)})
    assert json.loads(out.read_text()) == {"a": [[1.0, 0.0], [0.0, 1.0]], "b": 1.5, "c": None, "d": 3,
                                           "e": [True, None]}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]           # no temporary left behind
    with pytest.raises(ValueError, match="cannot write"):
        write_result_json(out, {"x": object()})
    assert json.loads(out.read_text())["b"] == 1.5             # the old file survives a failed write
    assert sorted(os.listdir(tmp_path)) == ["r.json"]
    with pytest.raises(ValueError, match="does not exist"):
        write_result_json(tmp_path / "nodir" / "r.json", {})
