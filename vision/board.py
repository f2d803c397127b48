"""Planar calibration boards: the spec, their corners, and rendered stereo pairs of them.

A board is written ``chessboard:COLSxROWS:SQUARE_MM`` (COLS x ROWS *inner*
corners, as ``cv2.findChessboardCorners`` counts them) or
``charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT`` (COLS x ROWS *squares*, an OpenCV
aruco dictionary such as ``DICT_5X5_100``), see :func:`parse_board`.

Board frame (OpenCV's): ``x`` along a row of corners, ``y`` along a column,
``z`` into the board (away from a camera that sees its printed side), metres,
the origin at the first corner. Chessboard corner ``k = j * COLS + i`` (row
``j``, column ``i``) sits at ``(i, j, 0) * square``. The board's squares are
``(COLS + 1) x (ROWS + 1)``; the square diagonally outside corner 0 (and so
the one diagonally inside it) is black. With one of COLS, ROWS even and the
other odd, the square at the far end (outside the last corner) is white: the
colour tells from which end a detector read the board. ChArUco corners are
``(COLS - 1) x (ROWS - 1)`` inner corners of the square grid, numbered as
``cv2.aruco.CharucoBoard.getChessboardCorners`` numbers them, re-based on
corner 0.

:func:`render_board_pairs` draws stereo pairs of a board in varied poses
through a rig's lens model (distortion, blur, noise) for tests and the
``handeye render --board`` command; the rig it used is the truth.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError

__all__ = ["BoardSpec", "parse_board", "board_texture", "BoardRenderConfig", "BoardPairs", "random_board_poses",
           "render_board_view", "render_board_pairs"]

#: Board sizes accepted (corners or squares per side), square and marker sizes (mm).
_MAX_SIDE = 100
_SQUARE_MM = (1.0, 1000.0)

_SPEC_HELP = ("expected chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:25) or "
              "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT (squares, e.g. charuco:8x6:30:22:DICT_5X5_100)")


@dataclass(frozen=True)
class BoardSpec:
    """A planar calibration board.

    Attributes
    ----------
    kind : {"chessboard", "charuco"}
    cols, rows : int
        Inner corners (chessboard) or squares (charuco) along a row / a column.
    square_m : float
        Side of a square, metres.
    marker_m : float
        Side of an aruco marker (charuco), metres; 0 for a chessboard.
    dictionary : str
        OpenCV aruco dictionary name (charuco), ``""`` for a chessboard.
    """

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""

    @property
    def spec(self) -> str:
        """The spec text this board parses from (``chessboard:9x6:25``)."""
        mm = f"{self.square_m * 1e3:g}"
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{mm}"
        return f"charuco:{self.cols}x{self.rows}:{mm}:{self.marker_m * 1e3:g}:{self.dictionary}"

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(cols, rows)`` of inner corners, as ``cv2.findChessboardCorners`` takes it."""
        if self.kind == "chessboard":
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    @property
    def squares(self) -> tuple[int, int]:
        """Squares along a row / a column."""
        return (self.cols + 1, self.rows + 1) if self.kind == "chessboard" else (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        c, r = self.pattern_size
        return c * r

    @property
    def object_points(self) -> np.ndarray:
        """(n, 3) float64, metres: every corner in the board frame, in corner-id order."""
        c, r = self.pattern_size
        j, i = np.mgrid[0:r, 0:c]
        return np.stack([i.ravel(), j.ravel(), np.zeros(c * r)], axis=1) * self.square_m

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)``: the printed squares in the board frame, metres."""
        s = self.square_m
        cx, cy = self.squares
        return -s, -s, (cx - 1) * s, (cy - 1) * s

    def aruco_board(self):
        """The ``cv2.aruco.CharucoBoard`` of a charuco board."""
        import cv2

        if self.kind != "charuco":
            raise HandeyeError(f"board {self.spec}: not a charuco board")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)


def parse_board(text: str) -> BoardSpec:
    """Parse a board spec (see the module docstring).

    Raises
    ------
    HandeyeError
        One line naming what does not parse and the expected forms. A chessboard
        whose inner corner counts are both even or both odd is refused: it looks
        the same turned by 180 degrees, so the two views of a pair cannot be put
        in the same corner order.
    """
    import cv2

    s = str(text).strip()
    parts = s.split(":")
    kind = parts[0].lower()
    if kind not in ("chessboard", "charuco"):
        raise HandeyeError(f"board {s!r}: unknown kind {parts[0]!r}; {_SPEC_HELP}")
    want = 3 if kind == "chessboard" else 5
    if len(parts) != want:
        raise HandeyeError(f"board {s!r}: {kind} takes {want - 1} fields after the kind, got {len(parts) - 1}; "
                           f"{_SPEC_HELP}")
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", parts[1])
    if not m:
        raise HandeyeError(f"board {s!r}: size {parts[1]!r} is not COLSxROWS (e.g. 9x6); {_SPEC_HELP}")
    cols, rows = int(m.group(1)), int(m.group(2))
    lo = 3 if kind == "chessboard" else 3
    if not (lo <= cols <= _MAX_SIDE and lo <= rows <= _MAX_SIDE):
        raise HandeyeError(f"board {s!r}: COLS and ROWS must be {lo} to {_MAX_SIDE}, got {cols}x{rows}")

    def mm(field: str, name: str) -> float:
        try:
            v = float(field)
        except ValueError:
            v = float("nan")
        if not _SQUARE_MM[0] <= v <= _SQUARE_MM[1]:
            raise HandeyeError(f"board {s!r}: {name} must be millimetres from {_SQUARE_MM[0]:g} to "
                               f"{_SQUARE_MM[1]:g}, got {field!r}")
        return v * 1e-3

    square = mm(parts[2], "SQUARE_MM")
    if kind == "chessboard":
        if (cols + rows) % 2 == 0:
            raise HandeyeError(f"board {s!r}: a chessboard of {cols}x{rows} inner corners looks the same turned "
                               f"by 180 degrees, so the views of a pair cannot be matched corner for corner; use "
                               f"a board with one even and one odd count (e.g. {cols}x{rows + 1}) or a charuco board")
        return BoardSpec("chessboard", cols, rows, square)
    marker = mm(parts[3], "MARKER_MM")
    if marker >= square:
        raise HandeyeError(f"board {s!r}: MARKER_MM must be smaller than SQUARE_MM, got {parts[3]} >= {parts[2]}")
    name = parts[4].strip().upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    if not hasattr(cv2.aruco, name) or not isinstance(getattr(cv2.aruco, name), int):
        known = sorted(k for k in dir(cv2.aruco) if k.startswith("DICT_") and isinstance(getattr(cv2.aruco, k), int))
        raise HandeyeError(f"board {s!r}: {parts[4]!r} is not an OpenCV aruco dictionary; expected one of "
                           f"{', '.join(known[:6])}, ...")
    board = BoardSpec("charuco", cols, rows, square, marker, name)
    n_markers = (cols * rows) // 2
    size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]
    if n_markers > size:
        raise HandeyeError(f"board {s!r}: {cols}x{rows} squares need {n_markers} markers, {name} has {size}")
    return board


def board_texture(board: BoardSpec, px_per_m: float, *, black: int = 0, white: int = 255, margin_squares: float = 1.0):
    """The printed board as an 8-bit image and its placement in the board frame.

    Returns
    -------
    image : (H, W) uint8
    origin : (2,) float, metres
        Board-frame ``(x, y)`` of the texture's pixel ``(0, 0)`` corner (not centre).
    px_per_m : float
        Texture pixels per metre.
    """
    import cv2

    x0, y0, x1, y1 = board.extent_m
    s = board.square_m
    mg = margin_squares * s
    W = int(round((x1 - x0 + 2 * mg) * px_per_m))
    H = int(round((y1 - y0 + 2 * mg) * px_per_m))
    img = np.full((H, W), 255, np.uint8)
    off = int(round(mg * px_per_m))
    cx, cy = board.squares
    sq_px = int(round(s * px_per_m))
    if board.kind == "chessboard":
        for b in range(cy):
            for a in range(cx):
                if (a + b) % 2 == 0:
                    img[off + b * sq_px: off + (b + 1) * sq_px, off + a * sq_px: off + (a + 1) * sq_px] = 0
    else:
        drawn = board.aruco_board().generateImage((cx * sq_px, cy * sq_px), marginSize=0, borderBits=1)
        img[off: off + cy * sq_px, off: off + cx * sq_px] = drawn
    px_per_m = sq_px / s  # the squares' exact scale
    if black != 0 or white != 255:
        img = cv2.convertScaleAbs(img, alpha=(white - black) / 255.0, beta=black)
    origin = np.array([x0 - off / px_per_m, y0 - off / px_per_m])
    return img, origin, px_per_m


@dataclass(frozen=True)
class BoardRenderConfig:
    """Photometric settings of rendered board views (DN of an 8-bit image)."""

    black: int = 30
    """The board's black squares, DN (an IR-lit print)."""
    white: int = 200
    """Its white squares and margin, DN."""
    background: int = 70
    """Beyond the board, DN."""
    vignetting: float = 0.25
    """Brightness loss at the image corners (cos^4-like falloff), fraction."""
    blur_sigma_px: float = 0.7
    """Lens and sensor blur, Gaussian sigma, pixels."""
    noise_dn: float = 2.0
    """Gaussian read noise, DN."""
    supersample: int = 3
    """Samples per pixel side (anti-aliasing of the square edges)."""


@dataclass(frozen=True)
class BoardPairs:
    """Rendered stereo pairs and their truth.

    Attributes
    ----------
    left, right : tuple of Path
        The PNG files (one per pair, in order).
    board2left : (n, 4, 4) float
        The board's pose in the left camera frame, metres.
    rig : vision.rig.StereoRig
        The true rig (also written to ``rig.yaml``).
    board : BoardSpec
    """

    left: tuple
    right: tuple
    board2left: np.ndarray
    rig: object
    board: BoardSpec


def _board_corners_3d(board: BoardSpec) -> np.ndarray:
    x0, y0, x1, y1 = board.extent_m
    return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])


def random_board_poses(rng, rig, board: BoardSpec, n: int, *, margin_px: float = 12.0,
                       max_tilt_deg: float = 40.0, max_roll_deg: float = 30.0, fill=(0.35, 0.75)) -> np.ndarray:
    """Board poses seen whole by both cameras, spread over the left image.

    Parameters
    ----------
    rng : numpy Generator
    rig : vision.rig.StereoRig
    board : BoardSpec
    n : int
        Poses wanted.
    margin_px : float
        Every printed corner of the board stays this far inside both images.
    max_tilt_deg, max_roll_deg : float
        Tilt about the board's x and y axes, turn about its normal (uniform within +-).
    fill : (float, float)
        Range of the board's width as a fraction of the image width.

    Returns
    -------
    (n, 4, 4) float: board2left transforms, metres.
    """
    from scipy.spatial.transform import Rotation

    w, h = rig.image_size
    fx = rig.K1[0, 0]
    x0, y0, x1, y1 = board.extent_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    outline = _board_corners_3d(board)
    edges = np.concatenate([outline + (outline[[1, 2, 3, 0]] - outline) * t for t in np.linspace(0, 1, 6)[:-1]])
    poses = []
    tries = 0
    # Spread the targets: a shuffled grid of cells over the left image, one pose per cell in turn.
    cells = [(a, b) for a in range(4) for b in range(3)]
    while len(poses) < n:
        tries += 1
        if tries > 200 * max(n, 1):
            raise HandeyeError(f"could not place {n} board poses in view of both cameras (board {board.spec} "
                               f"too large for the {w}x{h} images?)")
        a, b = cells[len(poses) % len(cells)] if tries < 50 * max(n, 1) else (rng.integers(4), rng.integers(3))
        u = (a + rng.uniform(0.1, 0.9)) / 4 * w
        v = (b + rng.uniform(0.1, 0.9)) / 3 * h
        frac = rng.uniform(*fill)
        d = (x1 - x0) * fx / (frac * w)
        ray = np.linalg.solve(rig.K1, [u, v, 1.0])
        R = Rotation.from_euler("zyx", [rng.uniform(-max_roll_deg, max_roll_deg),
                                        rng.uniform(-max_tilt_deg, max_tilt_deg),
                                        rng.uniform(-max_tilt_deg, max_tilt_deg)], degrees=True).as_matrix()
        t = ray / ray[2] * d - R @ centre
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        pts = edges @ R.T + t
        if np.any(pts[:, 2] < 0.05):
            continue
        left, right = rig.project_raw(pts)
        ok = all(np.all((p[:, 0] >= margin_px) & (p[:, 0] <= w - 1 - margin_px) & (p[:, 1] >= margin_px)
                        & (p[:, 1] <= h - 1 - margin_px)) for p in (left, right))
        if ok:
            poses.append(T)
    return np.array(poses)


class _RayGrid:
    """Normalised rays of every sub-pixel sample of one camera (computed once per lens)."""

    def __init__(self, K, D, size, ss: int, step: int = 8):
        import cv2
        from scipy.interpolate import RectBivariateSpline

        w, h = size
        # Undistortion is smooth: exact on a coarse grid (every ``step`` px, past the borders),
        # bicubic in between (errors far below 1e-3 px).
        gu = np.arange(-2 * step, w + 3 * step, step, dtype=float)
        gv = np.arange(-2 * step, h + 3 * step, step, dtype=float)
        uu, vv = np.meshgrid(gu, gv)
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        und = cv2.undistortPoints(pts, K, D if np.size(D) else None, criteria=crit).reshape(len(gv), len(gu), 2)
        # sample k of pixel u sits at u + (k + 0.5) / ss - 0.5
        s_u = (np.arange(w * ss) + 0.5) / ss - 0.5
        s_v = (np.arange(h * ss) + 0.5) / ss - 0.5
        self.x = RectBivariateSpline(gv, gu, und[..., 0])(s_v, s_u).astype(np.float32)
        self.y = RectBivariateSpline(gv, gu, und[..., 1])(s_v, s_u).astype(np.float32)
        self.shape = self.x.shape
        self.xy = np.dstack([self.x, self.y])  # (H, W, 2) float32
        self.border = np.concatenate([self.xy[0], self.xy[-1], self.xy[:, 0], self.xy[:, -1]]).astype(float)
        self.ss = ss
        self.size = (w, h)


def render_board_view(rays: _RayGrid, board2cam, texture, origin, px_per_m, rng,
                      config: BoardRenderConfig = BoardRenderConfig()) -> np.ndarray:
    """Render one 8-bit view of the board through a lens (rays of :class:`_RayGrid`).

    The board plane ``z = 0`` maps to the camera's normalised image plane by the
    homography ``[r1 r2 t]``; its inverse takes every sample's ray to the board.
    """
    import cv2

    T = np.asarray(board2cam, dtype=float)
    Hn = np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    # normalised image -> texture pixel coordinates (pixel centres at k + 0.5 / px_per_m from the origin)
    S = np.array([[px_per_m, 0.0, -origin[0] * px_per_m - 0.5], [0.0, px_per_m, -origin[1] * px_per_m - 0.5],
                  [0.0, 0.0, 1.0]])
    G = S @ np.linalg.inv(Hn)
    w_border = rays.border @ G[2, :2] + G[2, 2]  # w is linear in the ray: its least value is on the border
    if np.all(w_border > 0):
        maps = cv2.perspectiveTransform(rays.xy.reshape(-1, 1, 2), G).reshape(rays.xy.shape)
    else:  # the board's plane reaches the horizon of the view: mask the rays that miss it
        X = G[0, 0] * rays.x + G[0, 1] * rays.y + G[0, 2]
        Y = G[1, 0] * rays.x + G[1, 1] * rays.y + G[1, 2]
        Wz = G[2, 0] * rays.x + G[2, 1] * rays.y + G[2, 2]
        front = Wz > 0
        Wz = np.where(front, Wz, 1.0)
        maps = np.dstack([np.where(front, X / Wz, -1e4), np.where(front, Y / Wz, -1e4)]).astype(np.float32)
    c = config
    tex = cv2.convertScaleAbs(texture, alpha=(c.white - c.black) / 255.0, beta=c.black)
    fine = cv2.remap(tex, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=c.background)
    w, h = rays.size
    img = cv2.resize(fine.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    if c.vignetting:
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        img *= (1.0 - c.vignetting * r2).astype(np.float32)
    if c.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), c.blur_sigma_px)
    img += rng.normal(0.0, c.noise_dn, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_board_pairs(out_dir, board: BoardSpec, *, rig=None, n_pairs: int = 20, seed: int = 0,
                       config: BoardRenderConfig = BoardRenderConfig(), progress=None) -> BoardPairs:
    """Render ``n_pairs`` stereo views of ``board`` and write them with the true rig.

    Writes ``left_NNN.png`` and ``right_NNN.png`` (8-bit, raw distorted views)
    and ``rig.yaml`` (the truth, with the board spec as the key ``board``) into
    ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        An existing directory.
    board : BoardSpec
    rig : vision.rig.StereoRig, optional
        Default: :func:`vision.render.default_rig` with lens distortion, 752x582.
    n_pairs : int
    seed : int
        Same seed, same poses and bytes.
    config : BoardRenderConfig
    progress : callable(str), optional

    Returns
    -------
    BoardPairs
    """
    import cv2

    from irhandeye.formats.files import write_bytes_atomic
    from irhandeye.vision.render import default_rig
    from irhandeye.vision.rig import write_rig_yaml

    out = Path(out_dir)
    rig = default_rig(distortion=True) if rig is None else rig
    if n_pairs < 1:
        raise HandeyeError(f"pairs: expected at least 1, got {n_pairs}")
    rng = np.random.default_rng([seed, 20])
    poses = random_board_poses(rng, rig, board, n_pairs)
    # about 1.5 texture pixels per sample at the nearest pose
    d_min = float(np.min(poses[:, 2, 3]))
    px_per_m = float(np.clip(1.5 * rig.K1[0, 0] * config.supersample / d_min, 500, 20000))
    texture, origin, px_per_m = board_texture(board, px_per_m)
    ss = int(config.supersample)
    rays_l = _RayGrid(rig.K1, rig.D1, rig.image_size, ss)
    rays_r = _RayGrid(rig.K2, rig.D2, rig.image_size, ss)
    left2right = np.eye(4)
    left2right[:3, :3], left2right[:3, 3] = rig.R, rig.T
    lefts, rights = [], []
    for k, T in enumerate(poses):
        pair_rng = np.random.default_rng([seed, 21, k])
        for side, rays, pose, names in (("left", rays_l, T, lefts), ("right", rays_r, left2right @ T, rights)):
            img = render_board_view(rays, pose, texture, origin, px_per_m, pair_rng, config)
            ok, buf = cv2.imencode(".png", img)
            path = out / f"{side}_{k:03d}.png"
            write_bytes_atomic(path, buf.tobytes(), "board image", fsync=False)
            names.append(path)
        if progress is not None:
            progress(f"pair {k + 1}/{n_pairs}")
    write_rig_yaml(out / "rig.yaml", image_size=rig.image_size, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2,
                   R=rig.R, T=rig.T, extra={"board": board.spec})
    return BoardPairs(left=tuple(lefts), right=tuple(rights), board2left=poses, rig=rig, board=board)
