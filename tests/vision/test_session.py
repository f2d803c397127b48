"""Session directory reader."""

import numpy as np
import pytest

from irhandeye.vision.marker import make_marker, write_marker_yaml
from irhandeye.vision.rig import write_rig_yaml
from irhandeye.formats.frames_csv import write_frames_csv
from irhandeye.formats.session_yaml import write_session_yaml
from irhandeye.formats.truth_yaml import write_truth_yaml
from irhandeye.vision.session import load_session

K = np.array([[800.0, 0, 376], [0, 800, 291], [0, 0, 1]])


def make_session(root, *, rectified=False, frames=None):
    root.mkdir(parents=True, exist_ok=True)
    write_session_yaml(root, rectified=rectified, description="test")
    kw = {}
    if rectified:
        P1 = np.hstack([K, np.zeros((3, 1))])
        P2 = P1.copy()
        P2[0, 3] = -800 * 0.12
        kw = dict(R1=np.eye(3), P1=P1, P2=P2)
    write_rig_yaml(root / "rig.yaml", image_size=(752, 582), K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5),
                   R=np.eye(3), T=[-0.12, 0, 0], **kw)
    write_marker_yaml(root / "marker.yaml", make_marker([[0, 0, 0], [0.1, 0.055, 0], [0.005, 0.08, 0],
                                                         [0.135, 0.105, 0]], "m"))
    (root / "robot.csv").write_text("t,x,y,z,rx,ry,rz\n0,0,0,0,0,0,0\n")
    write_frames_csv(root / "frames.csv", frames or [(0.0, "f/0l.png", "f/0r.png"), (0.5, "f/1l.png", "f/1r.png")])
    return root


def test_load_session(tmp_path):
    s = make_session(tmp_path / "s")
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    write_truth_yaml(s / "truth.yaml", cam2gripper=T, marker2base=np.eye(4))
    sess = load_session(s)
    assert sess.path == s and sess.description == "test" and not sess.rectified
    assert [f.t for f in sess.frames] == [0.0, 0.5]
    assert sess.frames[1].left == s / "f/1l.png"
    assert sess.frame_rows_skipped == 0
    np.testing.assert_array_equal(sess.truth["cam2gripper"], T)
    assert sess.robot_csv == s / "robot.csv"
    assert sess.marker.n == 4
    assert load_session(s / "session.yaml").path == s


def test_rectified_session(tmp_path):
    sess = load_session(make_session(tmp_path / "s", rectified=True))
    assert sess.rectified and sess.rig.rectified
    assert sess.rig.P2[0, 3] == pytest.approx(-96.0)


def test_damaged_frame_rows_are_skipped_and_counted(tmp_path):
    s = make_session(tmp_path / "s")
    with open(s / "frames.csv", "a") as fh:
        fh.write("0.25,a.png,b.png\n")  # t decreases
        fh.write("nan,a.png,b.png\n")
        fh.write("1.0,a.png\n")  # wrong width
        fh.write("2.0,c.png,d.png\n")
    sess = load_session(s)
    assert [f.t for f in sess.frames] == [0.0, 0.5, 2.0]
    assert sess.frame_rows_skipped == 3
    assert len(sess.warnings) == 3 and all("frames.csv:" in w and "\n" not in w for w in sess.warnings)


@pytest.mark.parametrize(
    "damage, where",
    [
        (lambda s: (s / "rig.yaml").unlink(), "rig.yaml: file not found"),
        (lambda s: (s / "robot.csv").unlink(), "robot.csv: file not found"),
        (lambda s: (s / "frames.csv").write_text("time,l,r\n"), "frames.csv: expected header t,left,right"),
        (lambda s: (s / "session.yaml").write_text("format: other/2\n"), "session.yaml: format must be"),
        (lambda s: (s / "session.yaml").write_text("format: handeye-session/1\nframes_rectified: 3\n"),
         "frames_rectified must be true or false"),
        (lambda s: (s / "marker.yaml").write_text("points: [[0,0,0],[0.1,0,0],[0,0.07,0]]\n"),
         "marker.yaml: points must hold at least 4 LEDs"),
        (lambda s: (s / "rig.yaml").write_text((s / "rig.yaml").read_text().replace("K1:", "Q1:")),
         "rig.yaml: missing K1"),
        (lambda s: (s / "truth.yaml").write_text("cam2gripper: [[1, 0], [0, 1]]\nmarker2base: []\n"),
         "truth.yaml"),
    ],
)
def test_damaged_session_raises_one_line_naming_the_file(tmp_path, damage, where):
    s = make_session(tmp_path / "s")
    damage(s)
    with pytest.raises(ValueError) as e:
        load_session(s)
    assert where in str(e.value) and "\n" not in str(e.value)


def test_rectified_flag_needs_rectification_in_rig(tmp_path):
    s = make_session(tmp_path / "s")
    write_session_yaml(s, rectified=True)
    with pytest.raises(ValueError, match="rig.yaml: R1 missing"):
        load_session(s)
