"""handeye plan: stations in view (checked with cv2.projectPoints), a predicted std the estimator then reports,
better than random stations in the same reach, a URScript program that parses, and bad input refused."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from irhandeye.calib.fused import FusedEstimator
from irhandeye.calib.synthetic import add_pose_noise
from irhandeye.calib.transforms import invert, matrix_to_pose_vector, pose_vector_to_matrix, rotation_angle
from irhandeye.calib.transforms import rotation_error_deg, translation_error
from irhandeye.cli import main
from irhandeye.result_json import write_result
from irhandeye.solving import StreamSolver
from irhandeye.vision.marker import write_marker_yaml
from irhandeye.vision.render import default_marker, default_rig
from irhandeye.vision.rig import write_rig_yaml
from irhandeye.vision.scene import default_cam2gripper, default_marker2base, stopgo_path

#: Pose noise of the sessions (calib.synthetic's Sec. 4.1 model): relative amplitudes on R and t.
ROT_NOISE, TRANS_NOISE = 5e-4, 3e-4
MARGIN_PX = 25.0


def _noisy_session(rng, Q, X, M):
    """(cam2marker, gripper2base) measured at the true gripper poses Q: noise on both, calib.synthetic's model."""
    P = invert(M) @ Q @ X
    return add_pose_noise(rng, P, ROT_NOISE, TRANS_NOISE), add_pose_noise(rng, Q, ROT_NOISE, TRANS_NOISE)


def _fused(P, Q):
    est = FusedEstimator()
    for p, q in zip(P, Q):
        est.add(p, q)
    return est.batch_estimate()


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """A first short session (12 stop-and-go stations, pose level) solved into a result file, with its truth."""
    d = tmp_path_factory.mktemp("plan")
    rig = default_rig(distortion=True)
    marker = default_marker(5)
    write_rig_yaml(d / "rig.yaml", image_size=rig.image_size, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2,
                   R=rig.R, T=rig.T)
    write_marker_yaml(d / "marker.yaml", marker)
    X, M = default_cam2gripper(), default_marker2base()
    rng = np.random.default_rng(11)
    path = stopgo_path(rng, rig, marker.points, X, M, n=12)
    P, Q = _noisy_session(rng, path.gripper2base, X, M)
    solver = StreamSolver()
    for k, (p, q) in enumerate(zip(P, Q)):
        solver.add(float(k), p, q)
    res = solver.result()
    write_result(d / "first.json", res)
    start = path.gripper2base[0]
    return {"dir": d, "rig": rig, "marker": marker, "X": X, "M": M, "start": start, "result": res,
            "from": ",".join(repr(float(v)) for v in matrix_to_pose_vector(start))}


def _argv(first, out, *extra, stations=10):
    d = first["dir"]
    return ["plan", str(d / "first.json"), "--rig", str(d / "rig.yaml"), "--marker", str(d / "marker.yaml"),
            "--from", first["from"], "--stations", str(stations), "--out", str(out), *extra]


def _plan_rows(path):
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return rows[:, 0], pose_vector_to_matrix(rows[:, 1:])


@pytest.fixture(scope="module")
def planned(first):
    out = first["dir"] / "plan.csv"
    script = first["dir"] / "plan.script"
    assert main(_argv(first, out, "--urscript", str(script), "--reach-m", "0.3", "--max-tilt-deg", "35",
                      "--speed", "0.2", "--accel", "0.8", "--still-time", "1.5")) == 0
    t, Q = _plan_rows(out)
    return {"t": t, "Q": Q, "script": script.read_text(), "csv": out}


def test_every_planned_station_keeps_every_led_in_both_images(first, planned):
    # independent projection at the TRUE geometry: cv2.projectPoints with the rig's K, D and R, T
    rig, pts = first["rig"], first["marker"].points
    w, h = rig.image_size
    np.testing.assert_array_equal(planned["t"], np.arange(1, 11))
    rvec_r, _ = cv2.Rodrigues(np.asarray(rig.R))
    for Q in planned["Q"]:
        marker2cam = invert(invert(first["M"]) @ Q @ first["X"])
        Xc = pts @ marker2cam[:3, :3].T + marker2cam[:3, 3]
        assert np.all(Xc[:, 2] > 0.3)
        Xr = Xc @ np.asarray(rig.R).T + np.asarray(rig.T).reshape(3)
        assert np.all(Xr[:, 2] > 0.3)
        left, _ = cv2.projectPoints(Xc, np.zeros(3), np.zeros(3), rig.K1, rig.D1)
        right, _ = cv2.projectPoints(Xc, rvec_r, np.asarray(rig.T).reshape(3), rig.K2, rig.D2)
        for uv in (left.reshape(-1, 2), right.reshape(-1, 2)):
            # the plan used the first session's X and M (a few 0.01 deg, 0.1 mm off): half the margin holds
            assert np.all((uv >= MARGIN_PX / 2) & (uv <= np.array([w - 1, h - 1]) - MARGIN_PX / 2)), uv


def test_planned_stations_are_within_the_reach_and_the_tilt(first, planned):
    Q0 = first["start"]
    assert np.all(np.linalg.norm(planned["Q"][:, :3, 3] - Q0[:3, 3], axis=1) <= 0.3 + 1e-9)
    assert np.all(np.degrees(rotation_angle(np.swapaxes(planned["Q"], 1, 2) @ Q0)) <= 35.0 + 1e-6)


def test_urscript_is_one_program_with_one_movel_per_station(planned):
    text = planned["script"]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    assert re.fullmatch(r"def [A-Za-z_]\w*\(\):", lines[0]) and lines[-1] == "end"
    assert sum(ln.startswith("def ") for ln in lines) == 1 and sum(ln == "end" for ln in lines) == 1
    num = r"(-?\d+(?:\.\d*)?)"
    moves = [re.fullmatch(rf"movel\(p\[{', '.join([num] * 6)}\], a={num}, v={num}\)", ln) for ln in lines
             if ln.startswith("movel")]
    assert len(moves) == len(planned["Q"]) and all(moves)
    sleeps = [ln for ln in lines if ln.startswith("sleep(")]
    assert sleeps == ["sleep(1.5)"] * len(planned["Q"])
    body = lines[1:-1]
    assert all(body[2 * k].startswith("movel") and body[2 * k + 1].startswith("sleep") for k in range(len(moves)))
    for m, Q in zip(moves, planned["Q"]):
        values = [float(v) for v in m.groups()]
        assert values[6] <= 0.8 and values[7] <= 0.2
        np.testing.assert_allclose(pose_vector_to_matrix(values[:6]), Q, atol=1e-8)


def test_predicted_std_is_what_the_estimator_reports_at_the_planned_stations(first, planned, capsys):
    out = first["dir"] / "plan8.csv"
    main(_argv(first, out, stations=8))
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("predicted std"))
    pred_r, pred_t = (float(v) for v in re.findall(r"([\d.]+) (?:deg|mm)", line))
    _, Q = _plan_rows(out)
    rng = np.random.default_rng(3)
    stds = np.array([[e.std_rotation_deg, e.std_translation_mm] for e in
                     (_fused(*_noisy_session(rng, Q, first["X"], first["M"])) for _ in range(8))])
    rms = np.sqrt(np.mean(stds**2, axis=0))
    assert 0.8 < rms[0] / pred_r < 1.25 and 0.8 < rms[1] / pred_t < 1.25, (rms, pred_r, pred_t)


def test_a_plan_beats_random_stations_in_the_same_reach(first, planned):
    from irhandeye.guidance import Reach, View, feasible_candidates

    view = View(first["rig"], first["marker"].points, MARGIN_PX)
    cq, _ = feasible_candidates(first["start"], first["X"], first["M"], view, Reach(0.3, 35.0),
                                rng=np.random.default_rng(99))
    rng = np.random.default_rng(5)
    X = first["X"]

    def figures(Q):
        e = _fused(*_noisy_session(rng, Q, X, first["M"]))
        return e.std_rotation_deg, e.std_translation_mm, rotation_error_deg(e.cam2gripper, X), \
            1e3 * translation_error(e.cam2gripper, X)

    plan = np.array([figures(planned["Q"]) for _ in range(6)])
    rand = np.array([figures(cq[rng.choice(len(cq), 10, replace=False)]) for _ in range(6)])
    p, r = np.sqrt(np.mean(plan**2, axis=0)), np.sqrt(np.mean(rand**2, axis=0))
    assert p[0] <= 0.7 * r[0] and p[1] <= 0.7 * r[1], (p, r)
    assert p[2] <= r[2] and p[3] <= r[3], (p, r)


def _refused(capsys, argv, *outputs):
    code = main(argv)
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("plan: ")]  # progress
    assert code == 2 and len(err) == 1, err
    assert not any(o.exists() for o in outputs)
    return err[0]


def test_a_result_without_marker2base_is_refused(first, capsys, tmp_path):
    res = dict(first["result"], marker2base=None)
    bad = tmp_path / "nomarker.json"
    write_result(bad, res)
    argv = _argv(first, tmp_path / "p.csv", "--urscript", str(tmp_path / "p.script"))
    argv[1] = str(bad)
    msg = _refused(capsys, argv, tmp_path / "p.csv", tmp_path / "p.script")
    assert "no marker2base" in msg and "fused estimate" in msg


def test_a_start_without_the_marker_in_view_is_refused(first, capsys, tmp_path):
    away = first["start"].copy()
    away[:3, 3] += [0.0, 0.0, 3.0]  # 3 m higher: the LEDs beyond the depth range
    argv = _argv(first, tmp_path / "p.csv")
    argv[argv.index("--from") + 1] = ",".join(repr(float(v)) for v in matrix_to_pose_vector(away))
    msg = _refused(capsys, argv, tmp_path / "p.csv")
    assert "--from: the marker is not in both views" in msg


def test_a_reach_without_enough_stations_in_view_is_refused(first, capsys, tmp_path):
    argv = _argv(first, tmp_path / "p.csv", "--reach-m", "0.002", "--max-tilt-deg", "1")
    msg = _refused(capsys, argv, tmp_path / "p.csv")
    assert "--reach-m 0.002" in msg and "10 needed" in msg and "larger" in msg


@pytest.mark.parametrize("extra, what", [(("--speed", "0"), "--speed"), (("--still-time", "-1"), "--still-time"),
                                         (("--reach-m", "nan"), "--reach-m")])
def test_bad_limits_are_refused_before_anything_is_written(first, capsys, tmp_path, extra, what):
    msg = _refused(capsys, _argv(first, tmp_path / "p.csv", "--urscript", str(tmp_path / "p.script"), *extra),
                   tmp_path / "p.csv", tmp_path / "p.script")
    assert what in msg


def test_every_replay_result_has_a_guide_in_view(first):
    # the result of the first session (no rig given to the solver): a guide, its view not checked
    g = first["result"]["guide"]
    assert g["next"] and g["view_checked"] is False
    assert g["predicted_std_rotation_deg"] < g["std_rotation_deg"]
    json.dumps(g)


@pytest.mark.xdist_group("realtime-b")
def test_calibrate_guide_prints_the_next_motion_and_the_result_holds_it(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import yaml

    from rtde_harness import write_hold_trajectory
    from irhandeye.vision.rig import load_rig

    fixture = Path(__file__).resolve().parents[2] / "fixtures" / "approach-35"
    traj = tmp_path / "hold.csv"
    write_hold_trajectory(fixture / "robot.csv", traj, first_hold=0.6, hold=0.4)
    argv = [sys.executable, "-m", "irhandeye", "calibrate", "--out", str(tmp_path / "cal.json"),
            "--robot", f"sim://{traj}", "--left", str(fixture / "frames" / "%06d_left.png"),
            "--right", str(fixture / "frames" / "%06d_right.png"), "--rig", str(fixture / "rig.yaml"),
            "--marker", str(fixture / "marker.yaml"), "--still-time", "0.05", "--max-frames", "8", "--guide"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    nexts = [ln for ln in p.stdout.splitlines() if ln.startswith("next: ")]
    assert nexts and all(re.search(r"; std [\d.e-]+ -> [\d.e-]+ deg, [\d.e-]+ -> [\d.e-]+ mm$", ln) for ln in nexts)
    res = json.loads((tmp_path / "cal.json").read_text())
    g = res["guide"]
    assert g["view_checked"] is True and g["next"]
    assert g["predicted_std_rotation_deg"] <= g["std_rotation_deg"]
    # the suggested station keeps every LED in both images at the fixture's TRUE geometry
    truth = yaml.safe_load((fixture / "truth.yaml").read_text())
    X, M = np.array(truth["cam2gripper"]), np.array(truth["marker2base"])
    rig = load_rig(fixture / "rig.yaml")
    pts = np.array(yaml.safe_load((fixture / "marker.yaml").read_text())["points"], dtype=float)
    marker2cam = invert(invert(M) @ np.array(g["gripper2base"]) @ X)
    Xc = pts @ marker2cam[:3, :3].T + marker2cam[:3, 3]
    rvec_r, _ = cv2.Rodrigues(np.asarray(rig.R))
    w, h = rig.image_size
    for rvec, tvec, K, D in ((np.zeros(3), np.zeros(3), rig.K1, rig.D1),
                             (rvec_r, np.asarray(rig.T).reshape(3), rig.K2, rig.D2)):
        uv = cv2.projectPoints(Xc, rvec, tvec, K, D if D.size else None)[0].reshape(-1, 2)
        assert np.all((uv >= 5) & (uv <= np.array([w - 1, h - 1]) - 5)), uv
