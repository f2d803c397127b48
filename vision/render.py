"""Synthetic IR stereo sessions: a rig, a marker and a robot path in, a session directory out.

The renderer draws what an IR-filtered stereo pair on a gripper sees of a static
LED marker: a dark background with little noise and one bright spot per LED,
whose size and brightness follow the distance (inverse-square flux, an emitting
disc seen through a blurring lens), with a faint glow halo, saturation of the
near spots, shot and read noise, stray reflections (bright spots that are not
on the marker) and now and then a hidden LED. Raw views go through the lens
distortion of ``rig.yaml``; rectified views through ``R1``/``P1``/``P2``.

Each spot is the integral of an (anisotropic) 2-D Gaussian over every pixel of
a small window around the exact projected LED centre (OpenCV pixel convention:
pixel ``(x, y)`` covers ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``), so the
intensity-weighted centroid of a clean spot is the projected centre. Other
spot models (``RenderConfig.spot``, :data:`SPOT_MODELS`) draw what real LEDs
look like: a saturated disk with a wide halo, elliptic when seen obliquely,
neighbours' halos overlapping, defocus; each is point-symmetric about the
projected centre, which stays the truth.

The session follows ``session-format.md``; the truth goes alongside:
``truth.yaml`` (``cam2gripper``, ``marker2base``), ``truth_frames.csv``
(``t,x,y,z,rx,ry,rz``: the true ``cam2marker`` of each frame) and
``truth_blobs.csv`` (``t,cam,led,stray,u,v,visible``: the true pixel centre of
every LED and stray spot in each view), plus ``render.yaml`` with the settings.
Output is deterministic given the seed: the same call writes the same bytes.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.special import ndtr

from irhandeye.calib.transforms import as_transform, invert

__all__ = [
    "RenderConfig",
    "default_rig",
    "default_marker",
    "project_points",
    "marker_in_view",
    "render_spots",
    "render_views",
    "render_session",
    "SpotModel",
    "SPOT_MODELS",
    "FULL_SCALE",
]

#: Saturation value of each bit depth (16-bit images use the full 0..65535 range).
FULL_SCALE = {8: 255, 16: 65535}

#: Default 4-LED coplanar layout (metres). Found by a search on a 5 mm grid for
#: the layout whose sorted pairwise distances differ the most (by >= 15.9 mm),
#: so that triangulated points match the model by distances alone.
_MARKER4 = ((0.0, 0.0, 0.0), (0.100, 0.055, 0.0), (0.005, 0.080, 0.0), (0.135, 0.105, 0.0))
#: Fifth LED raised 30 mm off the plane (non-coplanar variant). Placed at least 64 mm
#: (in the plane) from every other LED, so that seen from up to 45 degrees off axis its spot
#: stays >= 34 mm from the others' (a raised LED near another one merges with it in the
#: image); pairwise distances differ by >= 6.3 mm.
_MARKER5_EXTRA = (0.140, 0.005, 0.030)


@dataclass(frozen=True)
class RenderConfig:
    """Photometric and scene settings of the renderer (DN = digital number of an 8-bit image).

    Defaults model an analogue CCIR IR camera (e.g. Watec-902B, 752x582) with an
    8 mm lens and an IR-pass filter, watching 5 mm IR LEDs at 0.5-1.2 m: a near
    spot saturates, a far one peaks near 180 DN.
    """

    led_radius_m: float = 0.0012
    """Radius of the emitting area of an LED, metres (sets the geometric spot size)."""
    psf_sigma_px: float = 0.7
    """Lens and sensor blur, Gaussian sigma in pixels, added in quadrature."""
    led_flux: float = 3000.0
    """Integrated spot energy, DN * px^2, of an LED seen on axis at 1 m."""
    led_flux_spread: float = 0.10
    """Relative spread of the LEDs' brightness (fixed per session)."""
    emission_exponent: float = 2.0
    """Brightness falls as cos(angle off the LED axis) ** exponent."""
    halo_fraction: float = 0.08
    """Share of the spot energy in the glow halo."""
    halo_scale: float = 3.5
    """Halo sigma as a multiple of the spot sigma."""
    dark_level: float = 2.0
    """Background level, DN."""
    read_noise: float = 0.2
    """Gaussian read noise, DN (kept low: a dark IR frame compresses well only when most pixels are equal)."""
    shot_gain: float = 0.05
    """Shot noise variance per DN of signal (DN)."""
    strays: int = 0
    """Number of stray reflectors fixed near the marker (bright spots not on the marker)."""
    stray_presence: float = 0.8
    """Probability that a stray shows in one view of one frame (glints depend on the view)."""
    hidden_prob: float = 0.0
    """Probability per frame that one LED is hidden (in the left, the right or both views)."""
    bit_depth: int = 8
    """8 or 16 bits per pixel PNG."""
    png_compression: int = 9
    """``cv2.IMWRITE_PNG_COMPRESSION`` (with the RLE strategy: fast, small and deterministic)."""
    spot: str = "gaussian"
    """Spot model of the LEDs, a key of :data:`SPOT_MODELS` (strays stay Gaussian glints)."""

    def __post_init__(self):
        if self.bit_depth not in FULL_SCALE:
            raise HandeyeError(f"bit depth must be 8 or 16, got {self.bit_depth}")
        for name in ("led_radius_m", "psf_sigma_px", "led_flux", "halo_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise HandeyeError(f"{name} must be a positive number, got {v!r}")
        for name in ("led_flux_spread", "halo_fraction", "dark_level", "read_noise", "shot_gain"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise HandeyeError(f"{name} must be a number >= 0, got {v!r}")
        for name in ("hidden_prob", "stray_presence", "halo_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise HandeyeError(f"{name} must be in [0, 1], got {v!r}")
        if int(self.strays) != self.strays or self.strays < 0:
            raise HandeyeError(f"strays must be an integer >= 0, got {self.strays!r}")
        if not 0 <= int(self.png_compression) <= 9:
            raise HandeyeError(f"png_compression must be 0..9, got {self.png_compression!r}")
        if self.spot not in SPOT_MODELS:
            raise HandeyeError(f"spot: expected one of {', '.join(SPOT_MODELS)}, got {self.spot!r}")


@dataclass(frozen=True)
class SpotModel:
    """How an LED's spot looks, besides the Gaussian model of :class:`RenderConfig`.

    A disk model draws the LED's dome as a uniform disk of radius
    ``radius_m`` (projected at the LED's depth), its edge blurred by the lens
    (``psf_sigma_px``) and by defocus, supersampled over every pixel, plus a
    Gaussian halo of ``halo_fraction`` of the energy and ``halo_px`` sigma.
    Every model is point-symmetric about the projected LED centre, so the
    truth of ``truth_blobs.csv`` stays the centre of each spot, whatever
    overlaps it.

    Attributes
    ----------
    disk : bool
        A disk (True) or the Gaussian spot of :class:`RenderConfig` (False).
    radius_m : float
        Radius of the bright dome, metres.
    flux_gain : float
        Multiplies ``led_flux`` (a disk model's near spots saturate).
    halo_fraction, halo_px : float
        Share of the energy in the halo, and its Gaussian sigma in pixels (the
        lens's scatter: the same at every distance).
    oblique : bool
        The disk seen obliquely: an ellipse whose minor axis lies along the
        image of the LED's axis (marker +z), shortened by the cosine of the
        angle between that axis and the view direction.
    defocus_px : float
        Defocus: the disk edge blurred by this much more (Gaussian sigma,
        pixels, in quadrature with the lens blur).
    """

    disk: bool = False
    radius_m: float = 0.0025
    flux_gain: float = 4.0
    halo_fraction: float = 0.15
    halo_px: float = 4.0
    oblique: bool = False
    defocus_px: float = 0.0


#: Spot models of ``handeye render --spot``. ``gaussian`` is the renderer's model of
#: :class:`RenderConfig` (the bundled fixtures); the others are saturated disks with halos.
SPOT_MODELS = {
    "gaussian": SpotModel(),
    "disk-halo": SpotModel(disk=True),
    "oblique": SpotModel(disk=True, oblique=True),
    "crowded": SpotModel(disk=True, oblique=True, halo_fraction=0.35, halo_px=14.0),
    "defocus": SpotModel(disk=True, oblique=True, defocus_px=2.5, halo_px=6.0),
    "glare": SpotModel(disk=True, oblique=True, flux_gain=20.0, halo_fraction=0.4, halo_px=12.0),
}


# ---------------------------------------------------------------------------
# rig and marker
# ---------------------------------------------------------------------------
def default_rig(
    width: int = 752,
    height: int = 582,
    *,
    baseline_m: float = 0.14,
    toe_in_deg: float = 4.0,
    distortion: bool = False,
    focal_scale: float = 1.0,
):
    """A plausible stereo IR rig: two similar, not identical, cameras side by side.

    Parameters
    ----------
    width, height : int
        Image size, pixels. The focal length scales with the width so that the
        field of view stays about 44 degrees wide (8 mm lens on a 1/2" CCD at 752 px).
    baseline_m : float
        Distance between the camera centres, metres; the right camera sits at
        ``+x`` of the left one.
    toe_in_deg : float
        Convergence: the right camera is turned about its ``y`` axis towards the left one.
    distortion : bool
        Mild radial and tangential lens distortion (different in each camera).
    focal_scale : float
        Multiplies the focal lengths.

    Returns
    -------
    vision.rig.StereoRig (rectification computed by ``cv2.stereoRectify``).
    """
    from scipy.spatial.transform import Rotation

    from irhandeye.vision.rig import make_rig

    w, h = int(width), int(height)
    if w < 64 or h < 48:
        raise HandeyeError(f"image size must be at least 64x48, got {width}x{height}")
    if not 0.01 <= baseline_m <= 1.0:
        raise HandeyeError(f"baseline must be 0.01-1 m, got {baseline_m}")
    if not -20.0 <= toe_in_deg <= 20.0:
        raise HandeyeError(f"toe-in must be within +-20 degrees, got {toe_in_deg}")
    s = w / 752.0 * float(focal_scale)
    # Non-square CCIR pixels (8.6 x 8.3 um), slightly different lenses and principal points.
    K1 = np.array([[930.0 * s, 0.0, (w - 1) / 2 + 3.2 * w / 752], [0.0, 963.5 * s, (h - 1) / 2 - 2.1 * h / 582],
                   [0.0, 0.0, 1.0]])
    K2 = np.array([[936.0 * s, 0.0, (w - 1) / 2 - 4.5 * w / 752], [0.0, 969.0 * s, (h - 1) / 2 + 1.7 * h / 582],
                   [0.0, 0.0, 1.0]])
    if distortion:
        D1 = np.array([-0.12, 0.06, 4e-4, -3e-4, 0.0])
        D2 = np.array([-0.10, 0.04, -2e-4, 5e-4, 0.0])
    else:
        D1 = np.zeros(5)
        D2 = np.zeros(5)
    # right2left: turned by -toe_in about y (looking slightly towards -x), with a small
    # assembly misalignment about x and z; R = left2right rotation = right2left^T.
    right2left = Rotation.from_euler("YXZ", [-toe_in_deg, 0.3, -0.2], degrees=True).as_matrix()
    R = right2left.T
    centre_right = np.array([baseline_m, 0.002, -0.001])
    T = -R @ centre_right
    return make_rig(image_size=(w, h), K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, source="default rig")


def default_marker(n: int = 4):
    """The default IR marker: 4 coplanar LEDs, or 5 with one raised 30 mm (non-coplanar).

    Returns
    -------
    vision.marker.MarkerModel, points in metres (marker frame: z is the LEDs' axis).
    """
    from irhandeye.vision.marker import make_marker

    if n == 4:
        return make_marker(_MARKER4, name="ir-marker-4 (rendered)")
    if n == 5:
        return make_marker(_MARKER4 + (_MARKER5_EXTRA,), name="ir-marker-5 (rendered, non-coplanar)")
    raise HandeyeError(f"marker: 4 or 5 LEDs expected, got {n}")


# ---------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------
def project_points(rig, points_cam, *, rectified: bool = False):
    """Project points of the left camera frame into both views.

    Parameters
    ----------
    rig : vision.rig.StereoRig
    points_cam : (n, 3) float, metres, left camera frame.
    rectified : bool
        Rectified views (``P1``/``P2`` of ``R1 x``) instead of the raw, distorted ones.

    Returns
    -------
    uv : (2, n, 2) float, pixel positions in the left [0] and right [1] view.
    depth : (2, n) float, metres, z of the points in each camera's frame.
    """
    X = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    depth = np.stack([X[:, 2], (X @ np.asarray(rig.R).T + np.asarray(rig.T).reshape(3))[:, 2]])
    if rectified:
        left, right = rig.project_rectified(X)
    else:
        left, right = rig.project_raw(X)
    return np.stack([left, right]), depth


def _in_fov(rig, X_cam, depth, rectified: bool) -> np.ndarray:
    """(2, n) bool: in front of each camera and inside the distortion model's valid cone."""
    ok = depth > 0.05
    if rectified:
        return ok
    # The distortion polynomial folds back far off axis: keep rays within ~40% beyond the image corner.
    w, h = rig.image_size
    Xr = X_cam @ np.asarray(rig.R).T + np.asarray(rig.T).reshape(3)
    out = []
    for K, Xc, d in ((rig.K1, X_cam, depth[0]), (rig.K2, Xr, depth[1])):
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, 0] / d
            yn = Xc[:, 1] / d
        lim_x = 1.4 * max(K[0, 2], w - K[0, 2]) / K[0, 0]
        lim_y = 1.4 * max(K[1, 2], h - K[1, 2]) / K[1, 1]
        out.append((np.abs(xn) < lim_x) & (np.abs(yn) < lim_y))
    return ok & np.stack(out)


#: Depths (metres, left camera frame) at which the renderer draws the LEDs of a station.
DEPTH_RANGE_M = (0.3, 2.0)


def marker_in_view(rig, marker_points, cam2marker, *, rectified: bool = False, margin_px: float = 20.0,
                   depth_range=DEPTH_RANGE_M) -> bool:
    """True when every LED projects inside both views, ``margin_px`` from the border, within ``depth_range``.

    Parameters
    ----------
    rig : vision.rig.StereoRig
    marker_points : (n, 3) float, metres, marker frame.
    cam2marker : (4, 4) float, pose of the left camera in the marker frame.
    """
    P = np.asarray(marker_points, dtype=float).reshape(-1, 3)
    marker2cam = invert(cam2marker)
    X = P @ marker2cam[:3, :3].T + marker2cam[:3, 3]
    uv, depth = project_points(rig, X, rectified=rectified)
    if not np.all(_in_fov(rig, X, depth, rectified)):
        return False
    if np.any(depth < depth_range[0]) or np.any(depth > depth_range[1]):
        return False
    w, h = rig.image_size
    m = float(margin_px)
    return bool(np.all((uv[..., 0] >= m) & (uv[..., 0] <= w - 1 - m) & (uv[..., 1] >= m) & (uv[..., 1] <= h - 1 - m)))


# ---------------------------------------------------------------------------
# photometry
# ---------------------------------------------------------------------------
def _pixel_integrals(lo: int, n: int, centre: float, sigma: float) -> np.ndarray:
    """Share of a 1-D Gaussian (centre, sigma) falling in pixels lo..lo+n-1 (pixel x covers [x-.5, x+.5])."""
    edges = (np.arange(lo, lo + n + 1, dtype=float) - 0.5 - centre) / sigma
    return np.diff(ndtr(edges))


def render_spots(shape, spots, *, halo_fraction: float = 0.0, halo_scale: float = 3.5) -> np.ndarray:
    """Noise-free signal image of Gaussian spots, each integrated exactly over the pixel area.

    Parameters
    ----------
    shape : (height, width)
    spots : (k, 5) float
        Rows ``(u, v, energy, sigma_x, sigma_y)``: centre in pixels (x right, y
        down, pixel centres at integers), integrated energy in DN * px^2 and the
        Gaussian sigmas in pixels.
    halo_fraction : float
        Share of each spot's energy put into a halo of ``halo_scale`` times its sigma.

    Returns
    -------
    (height, width) float64 image, DN. Only a window of +-4.5 sigma (halo
    included) around each spot is touched.
    """
    h, w = int(shape[0]), int(shape[1])
    img = np.zeros((h, w), dtype=np.float64)
    S = np.asarray(spots, dtype=float).reshape(-1, 5)
    for u, v, energy, sx, sy in S:
        if not (np.isfinite(u) and np.isfinite(v)) or energy <= 0:
            continue
        comps = [(1.0 - halo_fraction, sx, sy)]
        if halo_fraction > 0:
            comps.append((halo_fraction, sx * halo_scale, sy * halo_scale))
        rx = int(np.ceil(4.5 * max(c[1] for c in comps))) + 1
        ry = int(np.ceil(4.5 * max(c[2] for c in comps))) + 1
        x0, y0 = int(np.floor(u)) - rx, int(np.floor(v)) - ry
        x1, y1 = int(np.floor(u)) + rx + 1, int(np.floor(v)) + ry + 1
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if cx0 >= cx1 or cy0 >= cy1:
            continue
        patch = np.zeros((cy1 - cy0, cx1 - cx0))
        for share, gx_s, gy_s in comps:
            gx = _pixel_integrals(cx0, cx1 - cx0, u, gx_s)
            gy = _pixel_integrals(cy0, cy1 - cy0, v, gy_s)
            patch += (energy * share) * np.outer(gy, gx)
        img[cy0:cy1, cx0:cx1] += patch
    return img


def _render_disks(img: np.ndarray, disks, edge_sigma: float, supersample: int = 5) -> None:
    """Add disk spots to ``img`` (float DN, in place), each supersampled over every pixel.

    Parameters
    ----------
    img : (height, width) float64
    disks : iterable of ``(u, v, energy, S)``
        Centre (pixels), energy (DN * px^2) and the (2, 2) shape ``S``: the disk is
        ``c + S q`` for ``|q| <= 1``, its edge blurred by a Gaussian of ``edge_sigma`` px
        across it (the profile ``ndtr(d / edge_sigma)`` of the distance ``d`` inside
        the edge along the ray from the centre).
    """
    h, w = img.shape
    ss = int(supersample)
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    for u, v, energy, S in disks:
        if not (np.isfinite(u) and np.isfinite(v)) or energy <= 0:
            continue
        S = np.asarray(S, dtype=float)
        r = int(np.ceil(np.linalg.norm(S, 2) + 4.5 * edge_sigma)) + 1
        x0, y0 = max(int(np.floor(u)) - r, 0), max(int(np.floor(v)) - r, 0)
        x1, y1 = min(int(np.floor(u)) + r + 1, w), min(int(np.floor(v)) + r + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel() - u  # (nx * ss,)
        ys = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel() - v
        dx, dy = np.meshgrid(xs, ys)
        q = np.linalg.solve(S, np.stack([dx.ravel(), dy.ravel()]))  # (2, m)
        rho = np.maximum(np.hypot(q[0], q[1]), 1e-12)
        radius = np.hypot(*(S @ (q / rho)))  # the edge's distance from the centre along each ray, px
        prof = ndtr((1.0 - rho) * radius / edge_sigma).reshape(y1 - y0, ss, x1 - x0, ss).mean((1, 3))
        total = prof.sum()
        if total > 0:
            img[y0:y1, x0:x1] += energy / total * prof


def _disk_shape(model: SpotModel, f, z, cos_view, axis_px) -> np.ndarray:
    """(2, 2) shape ``S`` of an LED's disk (see :func:`_render_disks`): radius
    ``model.radius_m`` at depth ``z`` through focal lengths ``f = (fx, fy)``, foreshortened
    by ``cos_view`` along the image direction ``axis_px`` of the LED's axis (oblique models)."""
    fx, fy = float(f[0]), float(f[1])
    r = model.radius_m / z
    if not model.oblique:
        return np.diag([fx * r, fy * r])
    e = np.array([axis_px[0] / fx, axis_px[1] / fy])
    n = np.hypot(*e)
    e = e / n if n > 1e-12 and np.isfinite(n) else np.array([1.0, 0.0])
    p = np.array([-e[1], e[0]])
    return np.diag([fx, fy]) @ np.stack([p, e], 1) @ np.diag([r, r * max(float(cos_view), 0.05)])


def _sensor(signal: np.ndarray, rng, config: RenderConfig) -> np.ndarray:
    """Add shot and read noise and the dark level, quantise and saturate: float DN -> uint8/uint16."""
    img = signal.copy()
    if config.shot_gain > 0:
        lit = img > 1e-3
        img[lit] += np.sqrt(img[lit] * config.shot_gain) * rng.standard_normal(int(lit.sum()))
    img = img.astype(np.float32)  # the whole-image stages in single precision: twice as fast
    if config.read_noise > 0:
        img += np.float32(config.read_noise) * rng.standard_normal(img.shape, dtype=np.float32)
    img += np.float32(config.dark_level)
    full = FULL_SCALE[config.bit_depth]
    if full != 255:
        img *= np.float32(full / 255.0)
    np.rint(img, out=img)
    np.clip(img, 0, full, out=img)
    return img.astype(np.uint8 if config.bit_depth == 8 else np.uint16)


@dataclass(frozen=True)
class _Scene:
    """What stays fixed through a session: the LEDs' brightness and the stray reflectors."""

    led_gain: np.ndarray  # (n,)
    stray_points: np.ndarray  # (k, 3) marker frame, metres
    stray_gain: np.ndarray  # (k,)


def _make_scene(rng, marker_points: np.ndarray, config: RenderConfig) -> _Scene:
    n = len(marker_points)
    gain = 1.0 + config.led_flux_spread * rng.uniform(-1.0, 1.0, n)
    lo = marker_points.min(0)[:2] - 0.12
    hi = marker_points.max(0)[:2] + 0.12
    pts = []
    while len(pts) < config.strays:
        p = np.array([*rng.uniform(lo, hi), rng.uniform(-0.02, 0.03)])
        if np.min(np.linalg.norm(marker_points - p, axis=1)) > 0.02:  # not on top of an LED
            pts.append(p)
    stray_points = np.array(pts).reshape(-1, 3)
    stray_gain = rng.uniform(0.3, 1.0, len(stray_points))
    return _Scene(led_gain=gain, stray_points=stray_points, stray_gain=stray_gain)


def render_views(rig, marker_points, cam2marker, rng, *, config: RenderConfig = RenderConfig(),
                 rectified: bool = False, scene: _Scene | None = None):
    """Render one stereo frame.

    Parameters
    ----------
    rig : vision.rig.StereoRig
    marker_points : (n, 3) float, metres, marker frame (LED axes along marker +z).
    cam2marker : (4, 4) float, the left camera's pose in the marker frame.
    rng : numpy.random.Generator
        Draws the noise, the hidden LED and the strays' glints of this frame.
    config : RenderConfig
    rectified : bool
        Render the rectified views instead of the raw ones.
    scene : optional
        Fixed LED brightness and stray reflectors (default: uniform LEDs, no strays).

    Returns
    -------
    left, right : (h, w) uint8 or uint16 images.
    blobs : list of ``(cam, led, stray, u, v, visible)`` rows, ``cam`` 0 left / 1 right,
        ``led`` the LED (or stray) index, ``stray`` 0/1, ``(u, v)`` the true centre in pixels.
    """
    P = np.asarray(marker_points, dtype=float).reshape(-1, 3)
    n = len(P)
    if scene is None:
        scene = _Scene(led_gain=np.ones(n), stray_points=np.zeros((0, 3)), stray_gain=np.zeros(0))
    cam2marker = np.asarray(cam2marker, dtype=float)
    marker2cam = invert(cam2marker)
    w, h = rig.image_size
    R, T = np.asarray(rig.R), np.asarray(rig.T).reshape(3)
    # Camera centres in the marker frame (left, right), for the LEDs' emission angle.
    centres = np.stack([cam2marker[:3, 3], cam2marker[:3, :3] @ (-R.T @ T) + cam2marker[:3, 3]])
    if rectified:
        f = np.array([[rig.P1[0, 0], rig.P1[1, 1]], [rig.P2[0, 0], rig.P2[1, 1]]])
    else:
        f = np.array([[rig.K1[0, 0], rig.K1[1, 1]], [rig.K2[0, 0], rig.K2[1, 1]]])

    k = len(scene.stray_points)
    pts = np.vstack([P, scene.stray_points])
    X = pts @ marker2cam[:3, :3].T + marker2cam[:3, 3]
    uv, depth = project_points(rig, X, rectified=rectified)
    valid = _in_fov(rig, X, depth, rectified)

    # Per-frame random events, drawn in a fixed order.
    hidden = np.zeros((2, n), dtype=bool)
    if rng.random() < config.hidden_prob:
        led = int(rng.integers(n))
        which = int(rng.integers(3))  # 0 left, 1 right, 2 both
        hidden[0, led] = which in (0, 2)
        hidden[1, led] = which in (1, 2)
    stray_on = rng.random((2, k)) < config.stray_presence
    stray_flicker = rng.uniform(0.5, 1.0, (2, k))

    model = SPOT_MODELS[config.spot]
    if model.disk:  # the image direction of each LED's axis (marker +z), for the oblique disks
        axis_uv, _ = project_points(rig, X[:n] + 1e-3 * marker2cam[:3, 2], rectified=rectified)
        axis_uv = axis_uv - uv[:, :n]
    images, blobs = [], []
    for cam in (0, 1):
        to_cam = centres[cam] - pts
        dist = np.linalg.norm(to_cam, axis=1)
        cos_emit = np.clip(to_cam[:, 2] / dist, 0.0, 1.0)
        z = np.maximum(depth[cam], 1e-6)
        spots, disks = [], []
        for i in range(n + k):
            stray = i >= n
            u, v = uv[cam, i]
            inside = bool(valid[cam, i] and -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5)
            if stray:
                on = stray_on[cam, i - n] and inside
                energy = config.led_flux * scene.stray_gain[i - n] * stray_flicker[cam, i - n] / z[i] ** 2
                sig = config.psf_sigma_px * (1.0 + 0.3 * scene.stray_gain[i - n])
                sx = sy = sig
            else:
                on = inside and cos_emit[i] > 0.05 and not hidden[cam, i]
                energy = config.led_flux * scene.led_gain[i] * cos_emit[i] ** config.emission_exponent / z[i] ** 2
                sx = float(np.hypot(f[cam, 0] * config.led_radius_m / z[i], config.psf_sigma_px))
                sy = float(np.hypot(f[cam, 1] * config.led_radius_m / z[i], config.psf_sigma_px))
            if valid[cam, i] and np.isfinite(u) and np.isfinite(v):
                blobs.append((cam, i - n if stray else i, int(stray), float(u), float(v), int(on)))
            if on and model.disk and not stray:
                e = energy * model.flux_gain
                disks.append((u, v, e * (1.0 - model.halo_fraction),
                              _disk_shape(model, f[cam], z[i], cos_emit[i], axis_uv[cam, i])))
                if model.halo_fraction > 0:
                    spots.append((u, v, e * model.halo_fraction, model.halo_px, model.halo_px))
            elif on:
                spots.append((u, v, energy, sx, sy))
        if model.disk:  # strays keep their glints; the halos are spots of their own
            signal = render_spots((h, w), spots)
            _render_disks(signal, disks, float(np.hypot(config.psf_sigma_px, model.defocus_px)))
        else:
            signal = render_spots((h, w), spots, halo_fraction=config.halo_fraction, halo_scale=config.halo_scale)
        images.append(_sensor(signal, rng, config))
    return images[0], images[1], blobs


# ---------------------------------------------------------------------------
# sessions
# ---------------------------------------------------------------------------
def _interpolate(t, poses, ts) -> np.ndarray:
    """Poses at ``ts`` from samples (t, poses): ``calib.trajectory.Trajectory``, the readers' rule.

    No gap rule (``math.inf``): the renderer makes the truth, it does not read a log.
    """
    from irhandeye.calib.trajectory import Trajectory

    out, ok = Trajectory(t, poses, math.inf).poses_at(ts)
    if not ok.all():
        raise HandeyeError("frame times must lie within the robot samples' span")
    return out


def _robot_noise(rng, poses: np.ndarray, noise_mm: float, noise_deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    out = poses.copy()
    if noise_deg > 0:
        rv = rng.standard_normal((len(poses), 3)) * np.radians(noise_deg)
        out[:, :3, :3] = poses[:, :3, :3] @ Rotation.from_rotvec(rv).as_matrix()
    if noise_mm > 0:
        out[:, :3, 3] += rng.standard_normal((len(poses), 3)) * noise_mm * 1e-3
    return out


def render_session(
    out_dir,
    *,
    rig=None,
    marker=None,
    cam2gripper,
    marker2base,
    gripper2base_path,
    t,
    mode: str = "stopgo",
    rectified: bool = False,
    seed: int = 0,
    frame_t=None,
    frame_gripper2base=None,
    config: RenderConfig | None = None,
    robot_noise_mm: float = 0.0,
    robot_noise_deg: float = 0.0,
    description: str = "",
    progress=None,
    time_offset_s: float = 0.0,
    setup: str = "eye-in-hand",
) -> Path:
    """Render a synthetic session in the ``handeye-session/1`` format, with its truth.

    Parameters
    ----------
    out_dir : str or Path
        Session directory (created; existing files of the same names are overwritten).
    rig : vision.rig.StereoRig, optional
        Default :func:`default_rig` (752x582, no distortion).
    marker : vision.marker.MarkerModel, optional
        Default :func:`default_marker` (4 LEDs).
    cam2gripper : (4, 4) float
        The true X (camera pose in the gripper frame).
    marker2base : (4, 4) float
        The static marker's pose in the robot base frame.
    gripper2base_path : (n, 4, 4) float
        The robot's samples, written to ``robot.csv`` (noise-free unless asked).
    t : (n,) float, seconds
        Robot sample times, non-decreasing.
    mode : {"stopgo", "continuous", "approach"}
        ``stopgo``/``approach``: one frame per robot row at the same ``t``.
        ``continuous``: frames at ``frame_t`` (robot sampled faster).
    rectified : bool
        Render rectified views and write ``R1``/``P1``/``P2`` with ``frames_rectified: true``.
    seed : int
        Seeds the per-session scene (LED brightness, strays) and each frame's noise.
    frame_t : (m,) float, optional
        Frame times (continuous mode; default: the robot times).
    frame_gripper2base : (m, 4, 4) float, optional
        Exact gripper poses at ``frame_t`` (default: interpolated from the robot samples).
    config : RenderConfig
    robot_noise_mm, robot_noise_deg : float
        Gaussian noise (per axis) added to the poses written to ``robot.csv``; the truth stays exact.
    description : str
        Free text for ``session.yaml``.
    progress : callable(str), optional
        Called with a short progress line now and then.
    time_offset_s : float, seconds, optional
        The camera clock runs ahead of the robot's by this much (continuous
        mode only): a frame taken at robot time ``tau`` (``frame_t``, the
        robot's clock) is stamped ``tau + time_offset_s`` in ``frames.csv``,
        ``truth_frames.csv`` and ``truth_blobs.csv``, so that
        robot_t = frame_t - time_offset_s (session format, ``truth.yaml``).
        The images are those of the same session without an offset, bit for
        bit. A non-zero offset is written to ``truth.yaml`` and ``render.yaml``
        as ``time_offset_s``. Default 0.
    setup : {"eye-in-hand", "eye-to-hand"}
        ``eye-in-hand`` (default): the camera rides on the gripper, ``P_i =
        inv(M) Q_i X``. ``eye-to-hand``: the camera is static and the marker
        rides on the gripper; then ``cam2gripper`` is read as Z =
        ``marker2gripper`` and ``marker2base`` as Y = ``cam2base``, and
        ``P_i = inv(Z) inv(Q_i) Y`` (from Q_i Z = Y inv(P_i)); truth.yaml
        and session.yaml say so.

    Returns
    -------
    Path of the session directory.
    """
    import cv2
    import yaml

    from irhandeye.formats.files import atomic_write, write_text_atomic
    from irhandeye.vision.marker import write_marker_yaml
    from irhandeye.vision.rig import write_rig_yaml
    from irhandeye.formats.robot_csv import write_robot_csv
    from irhandeye.formats.frames_csv import write_frames_csv
    from irhandeye.formats.session_yaml import write_session_yaml
    from irhandeye.formats.truth_csv import write_truth_blobs_csv, write_truth_frames_csv
    from irhandeye.formats.truth_yaml import write_truth_yaml

    config = config or RenderConfig()
    rig = default_rig() if rig is None else rig
    marker = default_marker() if marker is None else marker
    if mode not in ("stopgo", "continuous", "approach"):
        raise HandeyeError(f"mode must be stopgo, continuous or approach, got {mode!r}")
    X = as_transform(cam2gripper, "cam2gripper")
    M = as_transform(marker2base, "marker2base")
    Q = np.asarray(gripper2base_path, dtype=float)
    t = np.asarray(t, dtype=float).reshape(-1)
    if Q.ndim != 3 or Q.shape[1:] != (4, 4) or len(Q) != len(t) or len(t) < 1:
        raise HandeyeError(f"gripper2base_path: expected (n, 4, 4) with n = len(t) >= 1, got {Q.shape} and {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise HandeyeError("t: robot times must be finite and non-decreasing")
    for i in range(len(Q)):
        as_transform(Q[i], f"gripper2base_path[{i}]")
    same_times = frame_t is None
    if same_times and mode == "continuous":
        raise HandeyeError("continuous mode needs frame_t (the camera times)")
    ft = t.copy() if same_times else np.asarray(frame_t, dtype=float).reshape(-1)
    if len(ft) < 1 or not np.all(np.isfinite(ft)) or np.any(np.diff(ft) <= 0):
        raise HandeyeError("frame times must be finite and increase")
    offset = float(time_offset_s)
    if not np.isfinite(offset):
        raise HandeyeError(f"time_offset_s: expected a finite number of seconds, got {time_offset_s!r}")
    if offset != 0.0 and mode != "continuous":
        raise HandeyeError(f"time_offset_s: a camera-robot time offset needs the continuous mode "
                           f"(a {mode} session pairs each frame with the robot row of its own t), got {offset!r}")
    if frame_gripper2base is None:
        FQ = Q.copy() if same_times else _interpolate(t, Q, ft)
    else:
        FQ = np.asarray(frame_gripper2base, dtype=float)
        if FQ.shape != (len(ft), 4, 4):
            raise HandeyeError(f"frame_gripper2base: expected ({len(ft)}, 4, 4), got {FQ.shape}")
    if setup == "eye-in-hand":
        cam2marker = invert(M) @ FQ @ X  # cam2marker = base2marker @ gripper2base @ cam2gripper
    elif setup == "eye-to-hand":
        # X is marker2gripper (Z), M is cam2base (Y): cam2marker = gripper2marker @ base2gripper @ cam2base
        cam2marker = invert(X) @ invert(FQ) @ M
    else:
        raise HandeyeError(f"setup: expected eye-in-hand or eye-to-hand, got {setup!r}")

    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    w, h = rig.image_size
    points = np.asarray(marker.points, dtype=float)
    scene = _make_scene(np.random.default_rng([int(seed), 1]), points, config)
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(config.png_compression),
              cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]

    frame_rows, blob_rows = [], []
    # the camera's stamps: robot_t = frame_t - offset (the same floats as ft when offset is 0)
    stamps = ft + offset if offset != 0.0 else ft
    for k, (tk, P) in enumerate(zip(stamps, cam2marker)):
        rng = np.random.default_rng([int(seed), 2, k])
        left, right, blobs = render_views(rig, points, P, rng, config=config, rectified=rectified, scene=scene)
        names = (f"frames/{k:06d}_left.png", f"frames/{k:06d}_right.png")
        for name, img in zip(names, (left, right)):
            ok, buf = cv2.imencode(".png", img, params)
            if not ok:
                raise OSError(f"{out / name}: cannot encode the image")
            with atomic_write(out / name, "session file", mode="wb", fsync=False) as fh:
                fh.write(buf.tobytes())
        frame_rows.append((tk, *names))
        for cam, led, stray, u, v, vis in blobs:
            blob_rows.append((tk, ("left", "right")[cam], led, stray, u, v, vis))
        if progress is not None and (k + 1) % 25 == 0:
            progress(f"rendered {k + 1}/{len(ft)} frames")

    robot_q = Q
    if robot_noise_mm > 0 or robot_noise_deg > 0:
        robot_q = _robot_noise(np.random.default_rng([int(seed), 3]), Q, robot_noise_mm, robot_noise_deg)

    write_rig_yaml(out / "rig.yaml", image_size=(w, h), K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2, R=rig.R,
                   T=rig.T, **({"R1": rig.R1, "P1": rig.P1, "P2": rig.P2} if rectified else {}))
    write_marker_yaml(out / "marker.yaml", marker)
    write_robot_csv(out / "robot.csv", t, robot_q)
    write_frames_csv(out / "frames.csv", frame_rows)
    truth = {"cam2gripper": X, "marker2base": M} if setup == "eye-in-hand" else {"marker2gripper": X, "cam2base": M}
    write_truth_yaml(out / "truth.yaml", **truth, time_offset_s=offset if offset != 0.0 else None)
    write_truth_frames_csv(out / "truth_frames.csv", stamps, cam2marker)
    write_truth_blobs_csv(out / "truth_blobs.csv", blob_rows)
    settings = {
        "generator": "irhandeye.vision.render.render_session",
        "mode": mode,
        "seed": int(seed),
        "rectified": bool(rectified),
        "image_size": [int(w), int(h)],
        "frames": len(ft),
        "robot_samples": len(t),
        "robot_noise_mm": float(robot_noise_mm),
        "robot_noise_deg": float(robot_noise_deg),
        "setup": setup,
        **({"time_offset_s": offset} if offset != 0.0 else {}),
        # (the spot model only when not the default: the bundled fixtures' render.yaml stays as it was)
        "config": {k: (float(v) if isinstance(v, float) else v) for k, v in asdict(config).items()
                   if k != "spot" or v != RenderConfig.spot},
    }
    write_text_atomic(out / "render.yaml", yaml.safe_dump(settings, sort_keys=False), "render.yaml")
    write_session_yaml(out, rectified=rectified, setup=setup, description=description or
                       f"synthetic {mode} session rendered by handeye render (seed {int(seed)})")
    return out
