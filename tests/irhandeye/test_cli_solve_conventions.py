"""``handeye solve`` on pose files in other layouts and conventions: refused naming the option, right X with it."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irhandeye.calib import transforms as tf
from irhandeye.calib.synthetic import simulate_stream
from irhandeye.cli import main

from convention_oracle import noisy

CAM2BASE = tf.make_transform(Rotation.from_rotvec([2.2, 0.3, -0.4]).as_matrix(), [1.8, 0.4, 1.2])


def _stations(seed, n=30, setup="eye-in-hand"):
    rng = np.random.default_rng(seed)
    s = simulate_stream(rng, n, motion="jumpy", rot_noise=0.0, trans_noise=0.0,
                        marker2base=CAM2BASE if setup == "eye-to-hand" else None)
    P, Q = noisy(rng, s.cam2marker_true), noisy(rng, s.gripper2base_true)
    if setup == "eye-to-hand":
        P = tf.invert(P)   # a static camera's cam2marker: Q Z = Y inv(P), Z = s.cam2gripper, Y = CAM2BASE
    return s.t, P, Q, s.cam2gripper


def _write_quaternions(path, t, T):
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    with open(path, "w") as f:
        f.write("qx,qy,qz,qw,t,x,y,z\n")
        for ti, qi, Ti in zip(t, q, T):
            f.write(",".join(repr(float(v)) for v in (*qi, ti, *Ti[:3, 3])) + "\n")


def _write_tum(path, t, T, *, sep=" ", header=None, scalar_first=False):
    """Header-less lines t x y z qx qy qz qw (TUM, ETH), or t x y z qw qx qy qz (EuRoC, Eigen)."""
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    if scalar_first:
        q = np.roll(q, 1, axis=1)
    with open(path, "w") as f:
        if header:
            f.write(header + "\n")
        for ti, Ti, qi in zip(t, T, q):
            f.write(sep.join(repr(float(v)) for v in (ti, *Ti[:3, 3], *qi)) + "\n")


def _write_matrices(path, T, sep=" "):
    with open(path, "w") as f:
        for Ti in T:
            f.write(sep.join(repr(float(v)) for v in Ti.ravel()) + "\n")


def _solve(capsys, *args):
    capsys.readouterr()
    code = main(["solve", *map(str, args)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip().splitlines()


def test_marker2cam_quaternions_refused_then_right_with_the_option(tmp_path, capsys):
    t, P, Q, X = _stations(1)
    _write_quaternions(tmp_path / "cam.csv", t, tf.invert(P))     # OpenCV's target2cam
    _write_quaternions(tmp_path / "rob.csv", t, Q)
    out = tmp_path / "r.json"
    code, _, err = _solve(capsys, tmp_path / "cam.csv", tmp_path / "rob.csv", "--out", out)
    assert code == 2 and len(err) == 1 and "add --camera-poses marker2cam" in err[0] and not out.exists()
    code, stdout, err = _solve(capsys, tmp_path / "cam.csv", tmp_path / "rob.csv", "--out", out,
                               "--camera-poses", "marker2cam")
    assert code == 0, err
    r = json.loads(out.read_text())
    assert tf.rotation_error_deg(np.array(r["cam2gripper"]), X) < 0.1
    assert 1e3 * tf.translation_error(np.array(r["cam2gripper"]), X) < 2.0
    assert r["inputs"]["poses_layout"] == "quaternion" and r["inputs_reading"]["camera_poses"] == "marker2cam"


def test_eth_and_tum_files_as_those_tools_write_them(tmp_path, capsys):
    # ETH hand_eye_calibration's CSV (t, x, y, z, q_x, q_y, q_z, q_w; here without a header) for the camera
    # and a TUM trajectory (space-separated, '#' header) for the robot, sampled at other times: joined by t.
    t, P, Q, X = _stations(4, n=40)
    _write_tum(tmp_path / "eye.csv", t, P, sep=", ")
    _write_tum(tmp_path / "hand.txt", t, Q, header="# timestamp tx ty tz qx qy qz qw")
    out = tmp_path / "r.json"
    code, _, err = _solve(capsys, tmp_path / "eye.csv", tmp_path / "hand.txt", "--out", out)
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["inputs"]["poses_layout"] == "tum" and r["frames_used"] == 40
    assert tf.rotation_error_deg(np.array(r["cam2gripper"]), X) < 0.1
    assert 1e3 * tf.translation_error(np.array(r["cam2gripper"]), X) < 2.0


def test_a_scalar_first_robot_file_is_refused_then_right_with_the_option(tmp_path, capsys):
    # EuRoC-style lines (t x y z qw qx qy qz under a '#' header) read as TUM's scalar-last order
    t, P, Q, X = _stations(5, n=40)
    _write_tum(tmp_path / "eye.txt", t, P)
    _write_tum(tmp_path / "hand.csv", t, Q, sep=",", header="#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z",
               scalar_first=True)
    out = tmp_path / "r.json"
    code, _, err = _solve(capsys, tmp_path / "eye.txt", tmp_path / "hand.csv", "--out", out)
    assert code == 2 and len(err) == 1 and err[0].endswith("add --robot-quaternion-order wxyz"), err
    assert not out.exists()
    code, _, err = _solve(capsys, tmp_path / "eye.txt", tmp_path / "hand.csv", "--out", out,
                          "--robot-quaternion-order", "wxyz")
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["inputs"]["robot_quaternion_order"] == "wxyz" and r["inputs"]["poses_quaternion_order"] == "xyzw"
    assert tf.rotation_error_deg(np.array(r["cam2gripper"]), X) < 0.1
    assert 1e3 * tf.translation_error(np.array(r["cam2gripper"]), X) < 2.0
    code, _, err = _solve(capsys, tmp_path / "eye.txt", tmp_path / "hand.csv", "--out", out,
                          "--quaternion-order", "wzyx")
    assert code == 2 and len(err) == 1 and "--quaternion-order" in err[0]


@pytest.mark.parametrize("truth,option", [
    ({"robot": "mm"}, ["--robot-units", "mm"]),
    ({"robot": "mm", "camera": "mm"}, ["--units", "mm"]),
    ({"camera": "mm"}, ["--camera-units", "mm"]),
])
def test_millimetre_matrix_files_refused_then_right_with_the_option(tmp_path, capsys, truth, option):
    t, P, Q, X = _stations(2)
    P, Q = P.copy(), Q.copy()
    if truth.get("camera") == "mm":
        P[:, :3, 3] *= 1e3
    if truth.get("robot") == "mm":
        Q[:, :3, 3] *= 1e3
    _write_matrices(tmp_path / "cam.txt", P)
    _write_matrices(tmp_path / "rob.txt", Q, sep=",")
    out = tmp_path / "r.json"
    code, _, err = _solve(capsys, tmp_path / "cam.txt", tmp_path / "rob.txt", "--out", out)
    assert code == 2 and len(err) == 1 and f"add {' '.join(option)}" in err[0]
    code, _, err = _solve(capsys, tmp_path / "cam.txt", tmp_path / "rob.txt", "--out", out, *option)
    assert code == 0, err
    Xr = np.array(json.loads(out.read_text())["cam2gripper"])
    assert tf.rotation_error_deg(Xr, X) < 0.1 and 1e3 * tf.translation_error(Xr, X) < 2.0


def test_eye_to_hand_gives_cam2base_and_marker2gripper(tmp_path, capsys):
    t, P, Q, Z = _stations(3, setup="eye-to-hand")
    _write_matrices(tmp_path / "cam.txt", P)
    _write_matrices(tmp_path / "rob.txt", Q)
    out = tmp_path / "r.json"
    code, _, err = _solve(capsys, tmp_path / "cam.txt", tmp_path / "rob.txt", "--out", out)
    assert code == 2 and len(err) == 1 and "--setup eye-to-hand" in err[0]
    code, stdout, err = _solve(capsys, tmp_path / "cam.txt", tmp_path / "rob.txt", "--out", out,
                               "--setup", "eye-to-hand")
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["setup"] == "eye-to-hand" and "cam2gripper" not in r and "marker2base" not in r
    Y, Zr = np.array(r["cam2base"]), np.array(r["marker2gripper"])
    assert tf.rotation_error_deg(Y, CAM2BASE) < 0.1 and 1e3 * tf.translation_error(Y, CAM2BASE) < 3.0
    assert tf.rotation_error_deg(Zr, Z) < 0.1 and 1e3 * tf.translation_error(Zr, Z) < 3.0
    np.testing.assert_allclose(r["translation_m"], Y[:3, 3])          # the main result is cam2base
    assert "marker2gripper" in stdout and "cam2base" in stdout


def test_bad_options_one_line(tmp_path, capsys):
    t, P, Q, _ = _stations(4, n=10)
    _write_matrices(tmp_path / "cam.txt", P)
    _write_matrices(tmp_path / "rob.txt", Q)
    for args, message in ((["--camera-poses", "target2cam"], "--camera-poses: expected one of cam2marker, marker2cam"),
                          (["--units", "cm"], "--units: expected one of m, mm, got 'cm'"),
                          (["--setup", "eye-on-hand"], "--setup: expected one of eye-in-hand, eye-to-hand")):
        code, _, err = _solve(capsys, tmp_path / "cam.txt", tmp_path / "rob.txt", "--out", tmp_path / "r.json",
                              *args)
        assert code == 2 and len(err) == 1 and message in err[0], (args, err)
