"""Robot station paths for an eye-in-hand stereo rig that keep a static marker in view.

The marker stands still in the robot base frame (``marker2base``); the stereo
rig rides on the gripper (``cam2gripper`` = X). Each station is chosen as a
camera pose in the marker frame: the rig looks at the marker from a direction
inside a cone about the LEDs' axis (marker ``+z``), at a distance in
0.5-1.2 m, with a random aim offset, roll and tilt, and is kept only when
every LED projects inside both views. The robot pose follows from the chain
``gripper2base = marker2base @ cam2marker @ inv(cam2gripper)``.

Successive stations differ by a rotation of 10-40 degrees about a random axis
(roll about the optical axis and changes of the viewing direction about axes
across it), so that the hand-eye problem A X = X B is well determined.

Three kinds of path:

* :func:`stopgo_path` - stop-and-go stations, one robot row and one frame each;
* :func:`continuous_path` - a smooth path through such stations (C2 splines),
  the robot sampled at e.g. 125 Hz and the cameras at e.g. 10 Hz;
* :func:`approach_path` - the real experiment of the adaptive motion selection
  paper (Zhang, Shi, Liu, Sec. 4.2): 35 stations, each closer to the marker
  than the one before, with the gripper's moves between stations growing.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from irhandeye.calib.transforms import as_transform, invert, make_transform, rotation_angle

__all__ = [
    "ViewLimits",
    "StationPath",
    "default_cam2gripper",
    "default_marker2base",
    "random_cam2gripper",
    "random_marker2base",
    "stopgo_path",
    "continuous_path",
    "approach_path",
    "make_path",
    "MODES",
]

MODES = ("stopgo", "continuous", "approach")


@dataclass(frozen=True)
class ViewLimits:
    """Where the stations may be (angles in degrees, distances in metres)."""

    distance: tuple[float, float] = (0.5, 1.2)
    """Distance from the left camera to the marker's centre."""
    max_view_angle: float = 45.0
    """Largest angle between the viewing direction and the LEDs' axis (IR LEDs dim off axis)."""
    step_angle: tuple[float, float] = (10.0, 40.0)
    """Rotation between successive stations."""
    roll_step: float = 35.0
    """Largest change of roll about the optical axis between successive stations."""
    tilt: float = 5.0
    """Largest tilt of the optical axis away from the aim point (the marker is off centre)."""
    aim_offset: float = 0.03
    """Largest offset of the aim point from the marker's centre, in the marker plane."""
    margin_px: float = 25.0
    """Every LED at least this far from the image border in both views."""


@dataclass(frozen=True)
class StationPath:
    """A robot path and the frames taken along it.

    Attributes
    ----------
    mode : str
    t : (n,) float, seconds - robot sample times (``robot.csv``).
    gripper2base : (n, 4, 4) float - robot samples.
    frame_t : (m,) float, seconds - frame times (``frames.csv``).
    frame_gripper2base : (m, 4, 4) float - exact gripper poses at the frame times.
    cam2marker : (m, 4, 4) float - exact left camera poses in the marker frame at the frame times.
    cam2gripper, marker2base : (4, 4) float - the truth the path was built with.
    """

    mode: str
    t: np.ndarray
    gripper2base: np.ndarray
    frame_t: np.ndarray
    frame_gripper2base: np.ndarray
    cam2marker: np.ndarray
    cam2gripper: np.ndarray
    marker2base: np.ndarray


# ---------------------------------------------------------------------------
# ground truth
# ---------------------------------------------------------------------------
def default_cam2gripper() -> np.ndarray:
    """A plausible X: the rig 11 cm out along the tool axis, offset sideways, looking along the tool."""
    R = Rotation.from_euler("ZYX", [92.0, 7.5, -11.0], degrees=True).as_matrix()
    return make_transform(R, [0.042, -0.087, 0.112])


def default_marker2base() -> np.ndarray:
    """The marker on the table 0.6 m in front of the robot, LEDs facing up, tilted 12 degrees."""
    R = Rotation.from_euler("ZX", [25.0, 12.0], degrees=True).as_matrix()
    return make_transform(R, [0.62, 0.08, 0.03])


def random_cam2gripper(rng) -> np.ndarray:
    """A random X about :func:`default_cam2gripper`: up to ~25 degrees and 5 cm away from it."""
    base = default_cam2gripper()
    dR = Rotation.from_rotvec(_random_unit(rng) * np.radians(rng.uniform(5.0, 25.0))).as_matrix()
    return make_transform(base[:3, :3] @ dR, base[:3, 3] + rng.uniform(-0.05, 0.05, 3))


def random_marker2base(rng) -> np.ndarray:
    """A random marker pose in front of the robot: facing up within 20 degrees, any heading."""
    R = Rotation.from_euler("ZX", [rng.uniform(-180, 180), rng.uniform(0.0, 20.0)], degrees=True).as_matrix()
    return make_transform(R, [rng.uniform(0.45, 0.75), rng.uniform(-0.25, 0.25), rng.uniform(0.0, 0.1)])


def _random_unit(rng) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------
# stations
# ---------------------------------------------------------------------------
def _look_at(target, direction, distance, roll, tilt_xy, centre_right) -> np.ndarray:
    """cam2marker of the left camera of a rig centred ``distance`` from ``target`` along ``direction``.

    ``direction`` (unit, marker frame) points from the target to the rig; the optical
    axis looks back along it, turned by ``roll`` about itself and tilted by
    ``tilt_xy`` (radians about the camera x and y axes); the left camera sits half the
    baseline ``centre_right`` (right camera centre in the left frame) to the side.
    """
    z = -np.asarray(direction, dtype=float)
    ref = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x0 = np.cross(ref, z)
    x0 /= np.linalg.norm(x0)
    y0 = np.cross(z, x0)
    x = np.cos(roll) * x0 + np.sin(roll) * y0
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ Rotation.from_euler("xy", tilt_xy).as_matrix()
    centre = np.asarray(target, dtype=float) + distance * np.asarray(direction, dtype=float)
    left = centre - 0.5 * (R @ centre_right)
    return make_transform(R, left)


def _right_centre(rig) -> np.ndarray:
    return -np.asarray(rig.R).T @ np.asarray(rig.T).reshape(3)


class _Sampler:
    """Draws camera stations that keep the marker in view, each a bounded rotation from the last."""

    def __init__(self, rng, rig, marker_points, limits: ViewLimits, rectified: bool):
        from irhandeye.vision.render import marker_in_view

        self.rng = rng
        self.rig = rig
        self.points = np.asarray(marker_points, dtype=float).reshape(-1, 3)
        self.centre = self.points.mean(0)
        self.limits = limits
        self.rectified = rectified
        self.centre_right = _right_centre(rig)
        self._in_view = marker_in_view

    def distance(self, cam2marker) -> float:
        return float(np.linalg.norm(cam2marker[:3, 3] - self.centre))

    def propose(self, prev_roll: float | None, distance: float | None = None):
        rng, lim = self.rng, self.limits
        cos_max = np.cos(np.radians(lim.max_view_angle))
        c = rng.uniform(cos_max, 1.0)  # uniform over the spherical cap
        phi = rng.uniform(-np.pi, np.pi)
        s = np.sqrt(1.0 - c * c)
        direction = np.array([s * np.cos(phi), s * np.sin(phi), c])
        if distance is None:
            distance = rng.uniform(*lim.distance)
        if prev_roll is None:
            roll = rng.uniform(-np.pi, np.pi)
        else:
            roll = prev_roll + np.radians(rng.uniform(-lim.roll_step, lim.roll_step))
        tilt = np.radians(rng.uniform(-lim.tilt, lim.tilt, 2))
        offset = np.r_[rng.uniform(-lim.aim_offset, lim.aim_offset, 2), 0.0]
        pose = _look_at(self.centre + offset, direction, distance, roll, tilt, self.centre_right)
        return pose, roll

    def acceptable(self, pose, prev, step=None) -> bool:
        lim = self.limits
        d = self.distance(pose)
        if not lim.distance[0] <= d <= lim.distance[1]:
            return False
        if prev is not None:
            lo, hi = step if step is not None else lim.step_angle
            ang = np.degrees(rotation_angle(prev[:3, :3].T @ pose[:3, :3]))
            if not lo <= ang <= hi:
                return False
        return self._in_view(self.rig, self.points, pose, rectified=self.rectified, margin_px=lim.margin_px)

    def stations(self, n: int, *, step=None, max_tries: int = 20000) -> list:
        poses, roll, prev = [], None, None
        for _ in range(n):
            for _try in range(max_tries):
                pose, r = self.propose(roll)
                if self.acceptable(pose, prev, step):
                    break
            else:
                raise HandeyeError("cannot place the stations: the marker does not fit in both views at "
                                 f"{self.limits.distance[0]}-{self.limits.distance[1]} m with this rig")
            poses.append(pose)
            roll, prev = r, pose
        return poses


def _check_truth(cam2gripper, marker2base):
    return as_transform(cam2gripper, "cam2gripper"), as_transform(marker2base, "marker2base")


def _to_gripper(cam2marker, cam2gripper, marker2base) -> np.ndarray:
    """gripper2base = marker2base @ cam2marker @ inv(cam2gripper), for (m, 4, 4) cam2marker."""
    return marker2base @ np.asarray(cam2marker) @ invert(cam2gripper)


def stopgo_path(rng, rig, marker_points, cam2gripper, marker2base, n: int = 50, *, dwell_s: float = 2.0,
                rectified: bool = False, limits: ViewLimits = ViewLimits(), max_tries: int = 20000) -> StationPath:
    """Stop-and-go stations: one robot row and one frame each, ``dwell_s`` apart.

    Parameters
    ----------
    rng : numpy.random.Generator
    rig : vision.rig.StereoRig
    marker_points : (k, 3) float, metres, marker frame.
    cam2gripper, marker2base : (4, 4) float - the truth.
    n : int - number of stations (>= 2).
    dwell_s : float - seconds between stations.
    rectified : bool - check visibility in the rectified views instead of the raw ones.
    limits : ViewLimits
    max_tries : int - random draws per station before giving up (ValueError).
    """
    X, M = _check_truth(cam2gripper, marker2base)
    if n < 2:
        raise HandeyeError(f"stations: at least 2 expected, got {n}")
    cams = np.stack(_Sampler(rng, rig, marker_points, limits, rectified).stations(n, max_tries=max_tries))
    t = 1.0 + dwell_s * np.arange(n)
    Q = _to_gripper(cams, X, M)
    return StationPath("stopgo", t, Q, t.copy(), Q.copy(), cams, X, M)


def approach_path(rng, rig, marker_points, cam2gripper, marker2base, n: int = 35, *, dwell_s: float = 2.0,
                  distance=(1.15, 0.55), gripper_step=(0.04, 0.12), lateral: float | None = None,
                  rectified: bool = False, limits: ViewLimits = ViewLimits()) -> StationPath:
    """The paper's real experiment (Sec. 4.2): ``n`` stations, each closer to the marker than the last.

    The path is ``calib.synthetic.approach_poses`` (its one home; the Table 1
    study runs it at the pose level): the distance from the middle of the
    stereo pair to the marker's centre falls evenly from ``distance[0]`` to
    ``distance[1]`` (strictly at every station), the rotation between stations
    stays in ``limits.step_angle`` (mostly a roll, up to ``limits.roll_step``;
    the optical axis off the marker's centre by up to ``limits.tilt``) and the
    gripper's move between stations grows from about ``gripper_step[0]`` to
    ``gripper_step[1]`` metres (+-30 %; None: free), within ``lateral`` metres
    of the marker's axis if given. Here every station must also keep each LED
    in both views, ``limits.margin_px`` from the border.
    """
    from irhandeye.calib.synthetic import approach_poses

    X, M = _check_truth(cam2gripper, marker2base)
    if n < 2:
        raise HandeyeError(f"stations: at least 2 expected, got {n}")
    far, near = float(distance[0]), float(distance[1])
    if not far > near > 0:
        raise HandeyeError(f"distance: expected (far, near) with far > near > 0, got {distance}")
    lim = ViewLimits(**{**limits.__dict__, "distance": (min(near, limits.distance[0]) - 0.05,
                                                        max(far, limits.distance[1]) + 0.05)})
    sampler = _Sampler(rng, rig, marker_points, lim, rectified)
    cams = approach_poses(
        rng, n, distance=(far, near), gripper_step=gripper_step, step_angle_deg=lim.step_angle,
        max_view_angle_deg=lim.max_view_angle, roll_step_deg=lim.roll_step, gaze_deg=lim.tilt, lateral=lateral,
        cam2gripper=X, marker2base=M, centre=sampler.centre, rig_centre=0.5 * sampler.centre_right,
        accept=lambda pose: sampler.acceptable(pose, None), max_tries=5000, restarts=3)
    t = 1.0 + dwell_s * np.arange(n)
    Q = _to_gripper(cams, X, M)
    return StationPath("approach", t, Q, t.copy(), Q.copy(), cams, X, M)


def continuous_path(rng, rig, marker_points, cam2gripper, marker2base, n_frames: int = 60, *,
                    frame_rate: float = 10.0, robot_rate: float = 125.0, segment_s: float = 1.0,
                    step=(15.0, 30.0), rectified: bool = False, limits: ViewLimits = ViewLimits(),
                    max_tries: int = 200) -> StationPath:
    """A smooth continuous path through random stations, robot and cameras sampled at their own rates.

    The camera pose is a C2 spline through stations ``segment_s`` apart
    (``scipy.interpolate.CubicSpline`` of the position, clamped: at rest at both
    ends; ``scipy.spatial.transform.RotationSpline`` of the orientation); the
    whole path is drawn again until every frame keeps the marker in both views.
    Robot samples are at ``k / robot_rate``; frames at ``t0 + k / frame_rate``
    with ``t0`` off the robot's grid (the cameras are not synchronised).

    Returns
    -------
    StationPath with ``frame_gripper2base``/``cam2marker`` exact at the frame times.
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import RotationSpline

    from irhandeye.vision.render import marker_in_view

    X, M = _check_truth(cam2gripper, marker2base)
    if n_frames < 2:
        raise HandeyeError(f"frames: at least 2 expected, got {n_frames}")
    if not (frame_rate > 0 and robot_rate > 0 and segment_s > 0):
        raise HandeyeError("frame_rate, robot_rate and segment_s must be positive")
    t0 = 0.2 + 0.37 / robot_rate
    t_end_frames = t0 + (n_frames - 1) / frame_rate
    n_way = int(np.ceil((t_end_frames + 0.2) / segment_s)) + 1
    sampler = _Sampler(rng, rig, marker_points, limits, rectified)
    points = np.asarray(marker_points, dtype=float)
    ft = t0 + np.arange(n_frames) / frame_rate
    for _ in range(max_tries):
        way = np.stack(sampler.stations(n_way, step=step))
        tw = segment_s * np.arange(n_way)
        pos = CubicSpline(tw, way[:, :3, 3], bc_type="clamped")
        rot = RotationSpline(tw, Rotation.from_matrix(way[:, :3, :3]))

        def cams_at(ts):
            out = np.tile(np.eye(4), (len(ts), 1, 1))
            out[:, :3, :3] = rot(ts).as_matrix()
            out[:, :3, 3] = pos(ts)
            return out

        cams = cams_at(ft)
        # Marker in view, LEDs' distance within limits, at every frame (a little margin off).
        if all(marker_in_view(rig, points, c, rectified=rectified, margin_px=0.6 * limits.margin_px)
               and limits.distance[0] - 0.05 <= sampler.distance(c) <= limits.distance[1] + 0.05 for c in cams):
            break
    else:
        raise HandeyeError("cannot draw a continuous path that keeps the marker in view; fewer frames may help")
    t = np.arange(int(np.floor(tw[-1] * robot_rate)) + 1) / robot_rate
    Q = _to_gripper(cams_at(t), X, M)
    return StationPath("continuous", t, Q, ft, _to_gripper(cams, X, M), cams, X, M)


def make_path(mode: str, rng, rig, marker_points, cam2gripper, marker2base, n: int | None = None, *,
              rectified: bool = False, **kwargs) -> StationPath:
    """Dispatch to :func:`stopgo_path`, :func:`continuous_path` or :func:`approach_path` by ``mode``."""
    if mode == "stopgo":
        return stopgo_path(rng, rig, marker_points, cam2gripper, marker2base, 50 if n is None else n,
                           rectified=rectified, **kwargs)
    if mode == "continuous":
        return continuous_path(rng, rig, marker_points, cam2gripper, marker2base, 60 if n is None else n,
                               rectified=rectified, **kwargs)
    if mode == "approach":
        return approach_path(rng, rig, marker_points, cam2gripper, marker2base, 35 if n is None else n,
                             rectified=rectified, **kwargs)
    raise HandeyeError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
