"""Readings of the pose files checked against the data (calib.conventions), on synthetic stations with a known X."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib.conventions import MAX_OFFSET_M, ConventionConfig, Reading, check_reading, estimator_inputs
from irhandeye.options import check_message, check_notes, quaternion_order_words, reading_options
from irhandeye.calib.fused import FusedEstimator, batch_optimum
from irhandeye.formats.pose_file import read_pose_file
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.calib.transforms import invert, matrix_to_pose_vector, rotation_error_deg, translation_error

from convention_oracle import as_files, noisy, quaternions_rolled

#: cam2base of a static tracker 2.3 m from the robot base (eye-to-hand sets).
CAM2BASE = np.eye(4)
CAM2BASE[:3, :3] = Rotation.from_rotvec([2.2, 0.3, -0.4]).as_matrix()
CAM2BASE[:3, 3] = [1.8, 0.4, 1.2]

#: What the files hold, as Reading fields: every wrong reading of the issue (the user states the default).
WRONG = {
    "camera direction": {"camera_poses": "marker2cam"},
    "robot direction": {"robot_poses": "base2gripper"},
    "mm in both": {"camera_units": "mm", "robot_units": "mm"},
    "robot in mm": {"robot_units": "mm"},
    "camera in mm": {"camera_units": "mm"},
}
FIX = {"camera direction": "--camera-poses marker2cam", "robot direction": "--robot-poses base2gripper",
       "mm in both": "--units mm", "robot in mm": "--robot-units mm", "camera in mm": "--camera-units mm"}


def order_words(verdict, what=""):
    """``check_quaternion_order``'s verdict as the command line words it: (refusal, also, as read)."""
    refusal, also = quaternion_order_words(verdict, what)
    return refusal, also, verdict.as_read


def stations(seed, n=30, motion="bench-sweep", setup="eye-in-hand", noise=True):
    """(camera poses, robot poses, true estimator X, true estimator M) as default-reading files hold them."""
    rng = np.random.default_rng(seed)
    s = simulate_stream(rng, n, motion=motion, rot_noise=0.0, trans_noise=0.0,
                        marker2base=CAM2BASE if setup == "eye-to-hand" else None)
    P, Q = s.cam2marker_true, s.gripper2base_true
    if noise:
        P, Q = noisy(rng, P), noisy(rng, Q)
    if setup == "eye-to-hand":
        P = invert(P)   # the static camera's cam2marker: Q Z = Y inv(P), Z = X and Y = M of the stream
    return P, Q, s.cam2gripper, s.marker2base


def fused_x(P, Q, reading):
    Pe, Qe = estimator_inputs(P, Q, reading)
    est = FusedEstimator()
    for p, q in zip(Pe, Qe):
        est.add(p, q)
    return est.estimate()


# --------------------------------------------------------------------------- the mapping


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
@pytest.mark.parametrize("truth", [{}, *WRONG.values(), {"camera_poses": "marker2cam", "robot_poses": "base2gripper",
                                                          "camera_units": "mm"}])
def test_estimator_inputs_undo_every_convention(setup, truth):
    P, Q, X, M = stations(1, n=6, setup=setup, noise=False)
    Pf, Qf = as_files(P, Q, truth)
    Pe, Qe = estimator_inputs(Pf, Qf, Reading(setup=setup, **truth))
    if setup == "eye-to-hand":
        # the estimator's camera pose is inv(cam2marker) = marker2cam: Q_i Z = Y inv(P_i)
        np.testing.assert_allclose(Pe, invert(P), atol=1e-9)
    else:
        np.testing.assert_allclose(Pe, P, atol=1e-9)
    np.testing.assert_allclose(Qe, Q, atol=1e-9)
    np.testing.assert_allclose(Qe @ X, M @ Pe, atol=1e-9)           # Q X = M P for the estimator
    assert Pf is not Pe and not np.shares_memory(Pf, Pe)              # the files' arrays are not touched


def test_eye_to_hand_relation():
    P, Q, Z, Y = stations(2, n=5, setup="eye-to-hand", noise=False)
    # the session format's relation: Q_i Z = Y inv(P_i), Y = cam2base, Z = marker2gripper
    np.testing.assert_allclose(Q @ Z, Y @ invert(P), atol=1e-9)
    # a convention test: the direction is pinned (swap it and the relation breaks)
    assert not np.allclose(Q @ Z, Y @ P, atol=1e-3)


def test_reading_options_and_validation():
    assert reading_options(Reading()) == ()
    r = Reading(camera_poses="marker2cam", camera_units="mm", robot_units="mm", setup="eye-to-hand")
    assert reading_options(r) == ("--camera-poses marker2cam", "--units mm", "--setup eye-to-hand")
    assert reading_options(Reading(robot_units="mm")) == ("--robot-units mm",)
    assert reading_options(Reading(camera_units="mm"), relative_to=Reading(camera_units="mm")) == ()
    with pytest.raises(ValueError, match=r"--camera-poses: expected one of cam2marker, marker2cam, got 'target2cam'"):
        Reading(camera_poses="target2cam")
    with pytest.raises(ValueError, match="--robot-units"):
        Reading(robot_units="cm")
    with pytest.raises(ValueError, match="--setup"):
        Reading(setup="hand-in-eye")
    P, Q, _, _ = stations(1, n=5, noise=False)
    with pytest.raises(ValueError, match="same number of stations"):
        check_reading(P, Q[:4])
    with pytest.raises(ValueError, match="at least 3 stations"):
        check_reading(P[:2], Q[:2])
    with pytest.raises(ValueError, match="--max-offset-m"):
        check_reading(P, Q, max_offset_m=-1)


# --------------------------------------------------------------------------- the check


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
@pytest.mark.parametrize("case", list(WRONG))
def test_each_wrong_reading_is_refused_naming_the_option_and_the_option_gives_x(setup, case):
    P, Q, X, M = stations(11, n=30, setup=setup)
    Pf, Qf = as_files(P, Q, WRONG[case])
    stated = Reading(setup=setup)
    c = check_reading(Pf, Qf, stated)
    message = check_message(c, "poses.csv + robot.csv")
    assert c.refused and c.determined
    assert f"add {FIX[case]}" in message or f"{FIX[case]}" in message.split("add ")[-1].split(" (")[0]
    assert message.startswith("poses.csv + robot.csv: ") and "\n" not in message
    if case == "mm in both":
        assert "--units" in message and "implausible" in message
    else:
        assert c.factor > 10
    fixed = Reading(setup=setup, **WRONG[case])
    assert c.best.reading == fixed
    # the verdict itself, before any words: which kind, and the reading it proposes
    assert c.refusal.kind == ("offset" if case == "mm in both" else "reading") and c.refusal.proposal == fixed
    again = check_reading(Pf, Qf, fixed)
    assert not again.refused and check_message(again) == ""
    est = fused_x(Pf, Qf, fixed)
    assert rotation_error_deg(est.cam2gripper, X) < 0.1 and translation_error(est.cam2gripper, X) < 2e-3


def test_a_wrong_direction_names_the_equivalent_readings():
    # The data cannot tell a wrong camera direction from a wrong robot direction (X and M exchanged)
    # nor from the other setup: the message proposes the one with X near the flange and names the others.
    P, Q, X, M = stations(12, n=30)
    c = check_reading(*as_files(P, Q, WRONG["camera direction"]))
    assert "add --camera-poses marker2cam (--robot-poses base2gripper fits as well" in check_message(c)
    assert "--setup eye-to-hand" in check_message(c)
    mirror = next(f for f in c.fits if f.reading == Reading(robot_poses="base2gripper"))
    assert c.refusal.alternative.reading == mirror.reading and c.refusal.setup_hint == "eye-to-hand"
    assert mirror.consistent and np.linalg.norm(mirror.cam2gripper[:3, 3]) == pytest.approx(
        np.linalg.norm(M[:3, 3]), abs=0.01)


@pytest.mark.parametrize("motion", ["bench-sweep", "jumpy"])
def test_stop_and_go_with_8_stations_decides(motion):
    for seed in range(5):
        P, Q, X, _ = stations(100 + seed, n=8, motion=motion)
        assert not check_reading(P, Q).refused, seed
        for case, truth in WRONG.items():
            c = check_reading(*as_files(P, Q, truth))
            assert c.refused and c.best.reading == Reading(**truth), (seed, case, check_message(c), check_notes(c))
            assert FIX[case] in check_message(c)


def test_no_false_alarm_at_1mm_and_a_tenth_of_a_degree():
    """The right reading is never refused at 1 mm / 0.1 deg per axis on both files (many seeded sets)."""
    refused = []
    for seed in range(60):
        motion = ("bench-sweep", "jumpy", "random-walk")[seed % 3]
        n = (8, 30, 88)[(seed // 3) % 3]
        setup = ("eye-in-hand", "eye-to-hand")[(seed // 9) % 2]
        P, Q, _, _ = stations(1000 + seed, n=n, motion=motion, setup=setup)
        c = check_reading(P, Q, Reading(setup=setup))
        if c.refused:
            refused.append((seed, motion, n, setup, check_message(c)))
        assert c.stated.rotation_ratio < 4.0 and c.stated.translation_ratio < 4.0, (seed, motion, n, setup)
    assert refused == []


def test_no_false_alarm_with_anisotropic_stereo_noise_and_an_outlier_station():
    rng = np.random.default_rng(7)
    for seed in range(10):
        s = simulate_stream(seed, 30, motion="jumpy", rot_noise=0.0, trans_noise=0.0)
        n = 30
        D = np.tile(np.eye(4), (n, 1, 1))    # depth 10x worse than across, tilt 7x worse than roll
        D[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(size=(n, 3)) * [0.2, 0.2, 0.03])).as_matrix()
        D[:, :3, 3] = rng.normal(size=(n, 3)) * [0.3e-3, 0.3e-3, 3e-3]
        P = s.cam2marker_true @ D
        Q = noisy(rng, s.gripper2base_true, 0.01, 1e-4)
        P[5] = P[5] @ np.block([[Rotation.from_rotvec([0.3, 0, 0]).as_matrix(), np.array([[0.05], [0], [0]])],
                                [np.zeros((1, 3)), np.ones((1, 1))]])   # one station 17 deg, 5 cm off
        c = check_reading(P, Q)
        assert not c.refused, (seed, check_message(c))
        assert check_reading(*as_files(P, Q, WRONG["camera direction"])).refused


def test_the_verdict_does_not_depend_on_the_row_order():
    P, Q, _, _ = stations(21, n=30)
    Pf, Qf = as_files(P, Q, WRONG["robot in mm"])
    a = check_reading(Pf, Qf)
    perm = np.random.default_rng(0).permutation(30)
    b = check_reading(Pf[perm], Qf[perm])
    assert check_message(a) == check_message(b) and a.factor == b.factor and a.refused


def test_implausible_offset_names_units_and_max_offset():
    P, Q, X, _ = stations(22, n=30)
    c = check_reading(P, Q, max_offset_m=0.1)          # |t_X| = 0.140 m
    assert c.refused and "--max-offset-m 0.1" in check_message(c) and "--units" in check_message(c)
    assert MAX_OFFSET_M == {"eye-in-hand": 2.0, "eye-to-hand": 10.0}
    c = check_reading(P, Q, Reading(setup="eye-to-hand"))
    assert c.refused   # eye-in-hand data read eye-to-hand: the camera direction's mirror fits
    Pm, Qm = as_files(P, Q, WRONG["mm in both"])
    c = check_reading(Pm, Qm)
    message = check_message(c)
    assert c.refused and "cam2gripper translation 140" in message and message.endswith("add --units mm")


def test_metre_files_read_as_millimetres_get_a_note_naming_units_m():
    # Read as mm, metre files fit exactly as well (every length 1000 times shorter): not refused, but
    # a camera 0.14 mm from the flange and a marker 0.7 mm from the base is no rig, and the note says so.
    P, Q, X, M = stations(24, n=30)
    c = check_reading(P, Q, Reading(camera_units="mm", robot_units="mm"))
    assert not c.refused
    note = [n for n in check_notes(c) if "1000 times" in n]
    assert len(note) == 1 and note[0].endswith("give --units m")
    assert f"{1e3 * np.linalg.norm(X[:3, 3]) * 1e-3:.3g} mm from the flange" in note[0]
    assert all("1000 times" not in n for n in check_notes(check_reading(P, Q)))            # read as metres: no note
    Pm, Qm = as_files(P, Q, WRONG["mm in both"])                                     # true mm files: no note
    assert all("1000 times" not in n for n in check_notes(check_reading(Pm, Qm, Reading(camera_units="mm",
                                                                                        robot_units="mm"))))
    Pe, Qe, _, _ = stations(25, n=30, setup="eye-to-hand")
    c = check_reading(Pe, Qe, Reading(camera_units="mm", robot_units="mm", setup="eye-to-hand"))
    assert not c.refused and any("cam2base" in n and n.endswith("give --units m") for n in check_notes(c))


@pytest.mark.parametrize("wrong", ["robot", "camera", "both"])
def test_quaternions_read_in_the_wrong_order_are_refused_naming_the_option(wrong):
    # A scalar-first file (w, x, y, z) read scalar-last: the motion angles agree all the same (a
    # permutation keeps the quaternions' dot products), the hand-eye relation does not.
    from irhandeye.calib.conventions import check_quaternion_order
    P, Q, X, _ = stations(31, n=30)
    Pf = quaternions_rolled(P, 1) if wrong in ("camera", "both") else P     # w-first numbers, read xyzw
    Qf = quaternions_rolled(Q, 1) if wrong in ("robot", "both") else Q
    msg, also, _ = order_words(check_quaternion_order(Pf, Qf, camera="xyzw", robot="xyzw"), "a + b")
    want = {"robot": ["--robot-quaternion-order wxyz"], "camera": ["--camera-quaternion-order wxyz"],
            "both": ["--camera-quaternion-order wxyz", "--robot-quaternion-order wxyz"]}[wrong]
    assert msg.startswith("a + b: ") and msg.endswith("add " + " ".join(want)) and also == "", msg
    assert order_words(check_quaternion_order(P, Q, camera="xyzw", robot="xyzw"))[:2] == ("", "")   # the right order
    assert order_words(check_quaternion_order(Pf, Qf)) == ("", "", None)               # no file in question
    # a file read scalar-first that was scalar-last: the other way round
    assert order_words(check_quaternion_order(P, quaternions_rolled(Q, -1), robot="wxyz"))[0].endswith(
        "add --robot-quaternion-order xyzw")
    with pytest.raises(ValueError, match="--robot-quaternion-order"):
        check_quaternion_order(P, Q, robot="wxzy")


def test_a_wrong_quaternion_order_and_a_wrong_direction_are_both_named():
    from irhandeye.calib.conventions import check_quaternion_order
    P, Q, _, _ = stations(32, n=30)
    msg, _, _ = order_words(check_quaternion_order(invert(P), quaternions_rolled(Q, 1), robot="xyzw"))
    assert "add --robot-quaternion-order wxyz; then --camera-poses marker2cam" in msg, msg


def test_when_the_translations_cannot_tell_the_other_order_is_named_beside():
    # The paper's noise (1 % of every translation), eye-to-hand, the camera file scalar-first: a wrong
    # camera direction fits about as well, so the order is not refused, but it is offered beside.
    from irhandeye.calib.conventions import check_quaternion_order
    rng = np.random.default_rng(8000)
    s = simulate_stream(rng, 8, motion="bench-sweep", marker2base=CAM2BASE)
    P, Q = quaternions_rolled(invert(s.cam2marker), 1), s.gripper2base
    refused, also, _ = order_words(check_quaternion_order(P, Q, Reading(setup="eye-to-hand"), camera="xyzw",
                                                        robot="xyzw"))
    assert refused == "" and also == "--camera-quaternion-order wxyz"
    assert check_reading(P, Q, Reading(setup="eye-to-hand")).refused        # the reading check's own verdict


def test_data_that_do_not_rotate_are_not_judged():
    s = simulate_stream(3, 30, motion="pure-translation")
    Pf, Qf = as_files(s.cam2marker, s.gripper2base, WRONG["camera direction"])
    c = check_reading(Pf, Qf)
    assert not c.determined and not c.refused and check_notes(c) == ()
    s = simulate_stream(3, 30, motion="single-axis")          # nor about a single axis (t_X undetermined along it)
    c = check_reading(*as_files(s.cam2marker, s.gripper2base, WRONG["mm in both"]))
    assert not c.refused


def test_no_reading_fits_cm_files():
    P, Q, _, _ = stations(23, n=30)
    P = P.copy()
    P[:, :3, 3] *= 100.0          # camera in cm: neither m nor mm
    c = check_reading(P, Q)
    assert not check_reading(P, Q, max_offset_m=1e3).refused   # nothing else fits: the bound decides
    # X comes out tens of metres from the flange: --max-offset-m refuses, naming the unit ratio
    assert c.refused and "--max-offset-m 2" in check_message(c) and "neither m nor mm" in check_message(c)
    assert c.unit_ratio == pytest.approx(100.0, rel=0.2)   # weakly determined: the camera keeps its distance


def test_config_validation():
    with pytest.raises(ValueError, match="consistent_factor"):
        ConventionConfig(consistent_factor=0)
    with pytest.raises(ValueError, match="max_pairs"):
        ConventionConfig(max_pairs=2)


# --------------------------------------------------------------------------- files in every layout


def _write(path, layout, t, T):
    if layout == "quaternion":
        q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
        with open(path, "w") as f:
            f.write("t,qx,qy,qz,qw,x,y,z\n")
            for ti, qi, Ti in zip(t, q, T):
                f.write(",".join(repr(float(v)) for v in (ti, *qi, *Ti[:3, 3])) + "\n")
    elif layout == "matrix":
        with open(path, "w") as f:
            for Ti in T:
                f.write(" ".join(repr(float(v)) for v in Ti.ravel()) + "\n")
    else:
        with open(path, "w") as f:
            f.write("t,ok,x,y,z,rx,ry,rz\n")
            for ti, v in zip(t, matrix_to_pose_vector(T)):
                f.write(",".join(repr(float(x)) for x in (ti, 1, *v)) + "\n")


@pytest.mark.parametrize("layout", ["track", "quaternion", "matrix"])
def test_files_in_every_layout_marker2cam_in_mm_give_x(tmp_path, layout):
    P, Q, X, _ = stations(31, n=30)
    truth = {"camera_poses": "marker2cam", "camera_units": "mm", "robot_units": "mm"}
    Pf, Qf = as_files(P, Q, truth)
    t = np.arange(30, dtype=float)
    _write(tmp_path / "cam", layout, t, Pf)
    _write(tmp_path / "rob", "matrix" if layout == "track" else layout, t, Qf)
    cam = read_pose_file(tmp_path / "cam", warn=pytest.fail)
    rob = read_pose_file(tmp_path / "rob", what="robot", warn=pytest.fail)
    assert cam.t.tolist() == rob.t.tolist() == t.tolist()
    c = check_reading(cam.poses, rob.poses)
    assert c.refused and "--camera-poses marker2cam" in check_message(c)
    # with the camera direction fixed, the units are next: the check names them, and then passes
    c2 = check_reading(cam.poses, rob.poses, Reading(camera_poses="marker2cam"))
    assert c2.refused and check_message(c2).endswith("add --units mm")
    right = Reading(**truth)
    assert not check_reading(cam.poses, rob.poses, right).refused
    Pe, Qe = estimator_inputs(cam.poses, rob.poses, right)
    est = batch_optimum(Pe, Qe)
    assert rotation_error_deg(est.cam2gripper, X) < 0.1 and translation_error(est.cam2gripper, X) < 2e-3


def test_both_files_inverted_fit_alike_and_a_note_says_so():
    # (Q, P, X, M) -> (inv Q, inv P, M, X) is a symmetry of Q X = M P: no data can refuse it, but the
    # result's X would be the true marker2base; the note names the reading with X nearer the flange.
    P, Q, X, M = stations(41, n=30)
    c = check_reading(*as_files(P, Q, {"camera_poses": "marker2cam", "robot_poses": "base2gripper"}))
    assert not c.refused
    assert np.linalg.norm(c.stated.cam2gripper[:3, 3]) == pytest.approx(np.linalg.norm(M[:3, 3]), abs=0.01)
    assert len(check_notes(c)) == 1 and "--camera-poses marker2cam --robot-poses base2gripper" in check_notes(c)[0]
    assert not check_notes(check_reading(P, Q))          # the right reading has no such note



def test_max_offset_refuses_whatever_the_fit():
    # --max-offset-m bounds the camera's distance from the flange even where no reading fits at
    # the noise level (it used to apply only to a consistent reading: a noisy set read the wrong
    # way passed with X 3 m from the flange). Every reading is made inconsistent here by a
    # consistency factor below 1.
    P, Q, _, _ = stations(5, n=30)
    strict = ConventionConfig(consistent_factor=0.5)
    c = check_reading(P, Q, config=strict)
    assert not c.refused and not c.stated.consistent and c.stated.offset_m > 0.1
    c = check_reading(P, Q, config=strict, max_offset_m=0.05)
    assert c.refused and c.refusal.kind == "offset-no-fit" and c.refusal.limit_m == 0.05
    message = check_message(c, "poses.csv + robot.csv")
    assert message.startswith("poses.csv + robot.csv: cam2gripper translation ")
    assert "(--max-offset-m 0.05), and the poses do not fit as stated" in message
    # no reading fits (the strict factor): the hint is the unit ratio's, none names a reading
    assert message.endswith("neither m nor mm: convert a file to m or mm") and ": add --" not in message
