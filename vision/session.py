"""A recorded session (format version 1), loaded and validated: :func:`load_session`.

See ``session-format.md``: ``SESSION/`` holds ``session.yaml``, ``rig.yaml``,
``marker.yaml``, ``robot.csv``, ``frames.csv``, the images and optionally
``truth.yaml``, each read by its module of :mod:`irhandeye.formats`.
:func:`load_session` validates everything but the images and the robot rows (the
frames are checked when they are read, the robot log by
``robot.replay.read_robot_csv``): a damaged session raises ``ValueError`` with
one line naming the file; a damaged ``frames.csv`` row is skipped, counted in
``frame_rows_skipped`` and described in ``warnings``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.frames_csv import read_frames_csv
from irhandeye.formats.session_yaml import read_session_yaml
from irhandeye.formats.truth_yaml import read_truth_yaml
from irhandeye.vision.marker import MarkerModel, load_marker
from irhandeye.vision.rig import StereoRig, load_rig

__all__ = ["Session", "load_session"]


@dataclass(frozen=True, eq=False)
class Session:
    """A loaded session directory.

    Attributes
    ----------
    path : Path
        The session directory.
    description : str
    rectified : bool
        ``frames_rectified`` of ``session.yaml``.
    rig : StereoRig
    marker : MarkerModel
    frames : tuple of formats.frames_csv.FrameRef, increasing ``t``.
    frame_rows_skipped : int
        Rows of ``frames.csv`` that were damaged and left out.
    robot_csv : Path
    truth : dict or None
        ``{"cam2gripper": (4, 4), "marker2base": (4, 4)}`` from ``truth.yaml``
        (eye-to-hand: ``cam2base`` and ``marker2gripper``), plus
        ``time_offset_s``, seconds, when it gives one.
    warnings : tuple of str
        One line per skipped ``frames.csv`` row.
    setup : str
        ``eye-in-hand`` (the camera rides on the gripper) or ``eye-to-hand``
        (the camera is static, the marker rides on the gripper).
    """

    path: Path
    description: str
    rectified: bool
    rig: StereoRig
    marker: MarkerModel
    frames: tuple
    frame_rows_skipped: int
    robot_csv: Path
    truth: dict | None
    warnings: tuple = ()
    setup: str = "eye-in-hand"

    def input_files(self) -> list:
        """Every file of the session a command reads (the five session files, truth.yaml, the images)."""
        names = ("session.yaml", "rig.yaml", "marker.yaml", "robot.csv", "frames.csv", "truth.yaml")
        return [self.path / n for n in names] + [p for f in self.frames for p in (f.left, f.right)]


def load_session(path) -> Session:
    """Load and validate a session directory (or its ``session.yaml``).

    Raises
    ------
    ValueError
        One line naming the damaged file: a required file missing or
        unparseable, a wrong ``format``, a marker with fewer than 4 points, a
        rig without ``K1``, ...
    """
    path = Path(path)
    if path.is_file() and path.name == "session.yaml":
        path = path.parent
    if not path.is_dir():
        raise HandeyeError(f"{path}: session directory not found")
    meta = read_session_yaml(path / "session.yaml")
    rectified, setup = meta.rectified, meta.setup
    rig = load_rig(path / "rig.yaml", rectified=rectified)
    marker = load_marker(path / "marker.yaml")
    robot_csv = path / "robot.csv"
    if not robot_csv.is_file():
        raise HandeyeError(f"{robot_csv}: file not found")
    frames, skipped, warnings = read_frames_csv(path / "frames.csv", root=path)
    truth = read_truth_yaml(path / "truth.yaml", setup)
    return Session(
        path=path, description=meta.description, rectified=rectified, rig=rig, marker=marker,
        frames=frames, frame_rows_skipped=skipped, robot_csv=robot_csv, truth=truth, warnings=warnings,
        setup=setup,
    )
