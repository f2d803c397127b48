"""rig.yaml's extra keys: written after the calibration, ignored by the reader, never in place of it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from irhandeye.calib.errors import HandeyeError
from irhandeye.vision.render import default_rig
from irhandeye.vision.rig import load_rig, write_rig_yaml


def _args(rig):
    return dict(image_size=rig.image_size, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2, R=rig.R, T=rig.T)


def test_extra_keys_round_trip(tmp_path):
    rig = default_rig(distortion=True)
    path = write_rig_yaml(tmp_path / "rig.yaml", **_args(rig),
                          extra={"rms_px": 0.0371, "pairs": np.int64(30), "board": "chessboard:9x6:25"})
    back = load_rig(path)
    assert np.allclose(back.K1, rig.K1) and np.allclose(back.T, rig.T)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("rms_px").real() == pytest.approx(0.0371)
    assert fs.getNode("pairs").isInt() and fs.getNode("pairs").real() == 30
    assert fs.getNode("board").string() == "chessboard:9x6:25"
    fs.release()


@pytest.mark.parametrize("extra, words", [({"T": 1.0}, "new identifier"), ({"a b": 1}, "new identifier"),
                                          ({"pairs": [1, 2]}, "a number or a text"), ({"ok": True}, "a number")])
def test_extra_keys_refused(tmp_path, extra, words):
    with pytest.raises(HandeyeError, match=words):
        write_rig_yaml(tmp_path / "rig.yaml", **_args(default_rig()), extra=extra)
    assert not (tmp_path / "rig.yaml").exists()
