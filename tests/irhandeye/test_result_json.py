import json
import os

import numpy as np
import pytest

from irhandeye.calib.errors import HandeyeError
from irhandeye.result_json import FORMAT, read_result, write_result


def test_write_result_is_atomic_and_plain_json(tmp_path):
    out = tmp_path / "r.json"
    out.write_text("old")
    write_result(out, {"a": np.eye(2), "b": np.float64(1.5), "c": float("nan"), "d": np.int64(3),
                       "e": (True, None)})
    assert json.loads(out.read_text()) == {"a": [[1.0, 0.0], [0.0, 1.0]], "b": 1.5, "c": None, "d": 3,
                                           "e": [True, None]}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]           # no temporary left behind
    with pytest.raises(TypeError, match="cannot write"):         # a value no result holds: a bug, not input
        write_result(out, {"x": object()})
    assert json.loads(out.read_text())["b"] == 1.5             # the old file survives a failed write
    assert sorted(os.listdir(tmp_path)) == ["r.json"]
    with pytest.raises(HandeyeError, match="does not exist"):
        write_result(tmp_path / "nodir" / "r.json", {})


@pytest.mark.parametrize("content, words", [
    (b"\xff\xfe\x00binary", "not UTF-8"),
    ("{\"format\": \"handeye-result/1\", \"history\": 3}".encode(), "history must be a list"),
    (b"[1, 2]", FORMAT),
    (b"{", "not valid JSON"),
    ("{\"format\": \"caf\xe9\"}".encode("latin-1"), "not UTF-8"),
])
def test_read_result_names_the_file_and_what_is_wrong(tmp_path, content, words):
    p = tmp_path / "bad.json"
    p.write_bytes(content)
    with pytest.raises(HandeyeError) as exc:
        read_result(p)
    assert str(p) in str(exc.value) and words in str(exc.value)
    assert "\n" not in str(exc.value)
