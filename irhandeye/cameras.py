"""Stereo cameras for live capture: two sources read as one pair.

A source is a device index (``0``), an image-sequence pattern
(``frames/%06d_left.png``), or anything else ``cv2.VideoCapture`` opens (a
video file, a GStreamer pipeline). Colour frames are converted to grey.

Image sequences
    :class:`ImageSequence` reads image ``pattern % k`` for k = 0, 1, ... (from
    1 when there is no image 0, as OpenCV's ``CAP_IMAGES`` does) with
    ``cv2.imdecode(..., IMREAD_UNCHANGED)``: 8-bit and 16-bit PNGs come back
    bit for bit (checked by ``tests/irhandeye/test_record.py``). The sequence
    ends at the first missing image. An image that is there but cannot be
    used (truncated or not an image, a FIFO or other non-regular file, more
    than ``vision.track.MAX_FILE_BYTES``, not 8/16-bit) is a *damaged frame*: the pair
    is skipped and counted (:attr:`StereoCameras.frames_damaged`), the reader
    says which image and why (:class:`DamagedFrame`), and the sequence goes on
    with the next image. ``CAP_IMAGES`` would instead end the sequence there.

Device settings
    A device or a stream is asked for the rig's image size
    (``CAP_PROP_FRAME_WIDTH``/``HEIGHT``, from ``rig.yaml``) and for the
    settings given as ``NAME=VALUE`` (:data:`CAMERA_SETTINGS`; ``record``'s and
    ``calibrate``'s ``--camera-set``): an IR rig wants a fixed short exposure,
    no auto exposure and no gain. ``fourcc`` is set first, then the size, then
    the rest in their order. Each value is read back; one the backend refuses or
    reads back otherwise is a line in :attr:`StereoCameras.notes` (the values are
    the backend's: V4L2 passes the driver's own, ``auto_exposure=1`` is manual there). An
    image sequence or a video file takes no settings (an error names it).

Devices and videos
    Both cameras are ``grab()``-ed before either is ``retrieve()``-d, which
    keeps the two exposures as close as the drivers allow; hardware-triggered
    cameras are better still. A failed ``grab`` ends the source (end of the
    video, device unplugged); a grab whose ``retrieve`` gives no image is a
    damaged frame. After :data:`MAX_DAMAGED_IN_A_ROW` damaged frames in a row
    the cameras end (a source that only gives damaged frames would otherwise
    loop for ever).

Live cameras: grabber threads
    When both sources are devices or streams, a thread per camera grabs its
    frames as they come, from the opening on, and stamps each when it is
    grabbed (each thread keeps its own backend's buffer empty); ``read`` hands
    out the newest frame of each, both newer than the last pair, stamped with
    the later of the two times. A consumer that holds the loop up (a slow
    disk, tracking each frame) then misses the frames of that time instead of
    receiving them later from a driver's buffer, stamped on arrival, so late.
    ``read(flush=True)`` (a stop-and-go capture) takes a pair grabbed after
    the call, after ``discard`` more. A source that gives no frame for
    :data:`LIVE_SILENCE_S` seconds ends the cameras.
"""

from __future__ import annotations

import os
import threading
import time

import cv2
import numpy as np

from irhandeye.calib.errors import HandeyeError

__all__ = ["CAMERA_SETTINGS", "DamagedFrame", "ImageSequence", "MAX_DAMAGED_IN_A_ROW", "StereoCameras",
           "apply_settings", "open_camera", "parse_camera_settings"]

#: ``--camera-set NAME=VALUE`` names: OpenCV's ``CAP_PROP_*`` of each.
CAMERA_SETTINGS = {
    "fourcc": cv2.CAP_PROP_FOURCC,
    "width": cv2.CAP_PROP_FRAME_WIDTH,
    "height": cv2.CAP_PROP_FRAME_HEIGHT,
    "fps": cv2.CAP_PROP_FPS,
    "exposure": cv2.CAP_PROP_EXPOSURE,
    "auto_exposure": cv2.CAP_PROP_AUTO_EXPOSURE,
    "gain": cv2.CAP_PROP_GAIN,
    "brightness": cv2.CAP_PROP_BRIGHTNESS,
    "contrast": cv2.CAP_PROP_CONTRAST,
    "gamma": cv2.CAP_PROP_GAMMA,
    "sharpness": cv2.CAP_PROP_SHARPNESS,
    "backlight": cv2.CAP_PROP_BACKLIGHT,
    "focus": cv2.CAP_PROP_FOCUS,
    "autofocus": cv2.CAP_PROP_AUTOFOCUS,
    "buffersize": cv2.CAP_PROP_BUFFERSIZE,
    "convert_rgb": cv2.CAP_PROP_CONVERT_RGB,
}
_ORDER = {"fourcc": 0, "width": 1, "height": 1}  # the mode first: a size may exist only in some fourcc


def parse_camera_settings(items, option: str = "--camera-set") -> list[tuple[str, float]]:
    """``NAME=VALUE`` strings as ``[(name, value)]`` in the order they are applied.

    ``fourcc`` takes a four-character code (``MJPG``, ``GREY``, ``Y16 ``), every
    other name a number. A name given twice keeps its last value.

    Raises
    ------
    HandeyeError
        An item that is not ``NAME=VALUE``, an unknown name, or a value of the wrong kind.
    """
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        name = name.strip().lower()
        if not sep or not name:
            raise HandeyeError(f"{option} {item!r}: expected NAME=VALUE, e.g. exposure=-6")
        if name not in CAMERA_SETTINGS:
            raise HandeyeError(f"{option} {item!r}: unknown setting {name!r}; expected one of "
                               f"{', '.join(CAMERA_SETTINGS)}")
        if name == "fourcc":
            if len(value) != 4 or not value.isascii():
                raise HandeyeError(f"{option} {item!r}: expected a four-character code such as MJPG")
            out[name] = float(cv2.VideoWriter_fourcc(*value))
            continue
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not np.isfinite(v):
            raise HandeyeError(f"{option} {item!r}: expected a number, got {value!r}")
        out[name] = v
    return sorted(out.items(), key=lambda kv: _ORDER.get(kv[0], 2))


def _shown(name: str, v: float) -> str:
    if name == "fourcc":
        code = int(v)
        return "".join(chr((code >> (8 * k)) & 0xFF) for k in range(4)) if code > 0 else str(code)
    return f"{v:g}"


def apply_settings(cap, settings, where: str) -> list[str]:
    """Set ``[(name, value)]`` on a ``cv2.VideoCapture``; return a line for each one not taken.

    A setting is taken when ``set`` succeeds and ``get`` reads the value back
    (within 1e-6 of it; ``fps`` within 1 %: drivers round it)."""
    notes = []
    for name, v in settings:
        prop = CAMERA_SETTINGS[name]
        ok = bool(cap.set(prop, v))
        got = float(cap.get(prop))
        tol = 0.01 * abs(v) if name == "fps" else 1e-6 * max(1.0, abs(v))
        if not ok or not abs(got - v) <= tol:
            notes.append(f"{where}: {name}={_shown(name, v)} not taken by the backend "
                         f"({'refused' if not ok else 'reads back ' + _shown(name, got)})")
    return notes


#: Damaged frames in a row after which the cameras are taken as ended.
MAX_DAMAGED_IN_A_ROW = 10
#: Live cameras: seconds without a new pair after which they are taken as ended.
LIVE_SILENCE_S = 10.0


class DamagedFrame(Exception):
    """A stereo frame that could not be used; the pair is skipped and counted, the cameras go on.

    Attributes
    ----------
    index : int
        The pair's place in the cameras' stream, from 0 (good and damaged pairs counted).
    reason : str
        Which camera, which image (for a sequence) and why, one line.
    """

    def __init__(self, index: int, reason: str):
        super().__init__(f"damaged frame skipped (camera frame {index + 1}): {reason}")
        self.index = index
        self.reason = reason


class _Unusable(Exception):
    """One camera's image is unusable (the reason is the message)."""


class ImageSequence:
    """One camera read from an image-sequence pattern; see the module docstring.

    The interface is the part of ``cv2.VideoCapture`` that :class:`StereoCameras`
    uses: ``grab() -> bool`` (False: no image ``pattern % k``, the sequence has
    ended), ``retrieve()`` (the decoded image; raises for a damaged one),
    ``release()``, plus ``where``: the image that was grabbed last.

    Raises
    ------
    OSError
        A pattern that does not format an index, or no image 0 nor 1.
    """

    def __init__(self, pattern: str, name: str = "camera"):
        self.pattern = str(pattern)
        self.name = name
        try:
            first = [self.pattern % k for k in (0, 1)]
        except (TypeError, ValueError):
            raise OSError(f"{name} {self.pattern!r}: not an image-sequence pattern "
                          "(expected one %d-style field, such as frames/%06d_left.png)") from None
        if os.path.lexists(first[0]):
            self.index = 0
        elif os.path.lexists(first[1]):
            self.index = 1
        else:
            raise OSError(f"{name} {self.pattern!r}: cannot open: no image {first[0]} (nor {first[1]})")
        self.where = ""
        self.live = False  # every image is a frame to keep, read when asked

    def grab(self) -> bool:
        path = self.pattern % self.index
        if not os.path.lexists(path):
            self.where = path
            return False
        self.where = path
        self.index += 1
        return True

    def retrieve(self) -> np.ndarray:
        from irhandeye.vision.track import read_image_bytes

        path = self.where
        try:
            raw = read_image_bytes(path)  # a FIFO cannot hang it, an oversized file is refused
        except HandeyeError as exc:
            raise _Unusable(str(exc)) from None
        try:
            img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:  # e.g. a header announcing more pixels than OpenCV decodes
            text = " ".join(str(exc).split())
            raise _Unusable(f"{path}: OpenCV cannot decode it ({text[-120:]})") from None
        if img is None:
            raise _Unusable(f"{path}: not a decodable image (truncated or damaged)")
        return img

    def release(self) -> None:
        pass


class _Capture:
    """A ``cv2.VideoCapture`` (device, video) behind the same interface as :class:`ImageSequence`."""

    def __init__(self, cap, src: str):
        self._cap = cap
        self.where = src
        self._src = src
        #: a device or a stream (not a video file): its frames come at their own pace, the driver keeps a few
        self.live = src.isdigit() or not os.path.isfile(src)

    def grab(self) -> bool:
        return bool(self._cap.grab())

    def retrieve(self) -> np.ndarray:
        ok, img = self._cap.retrieve()
        if not ok or img is None:
            raise _Unusable(f"{self._src}: the driver gave no image for a grabbed frame")
        return img

    def release(self) -> None:
        self._cap.release()


def open_camera(src: str, name: str = "camera"):
    """Open one camera source.

    Parameters
    ----------
    src : str
        Device index (``"0"``), image-sequence pattern with a ``%d``-style
        field (an :class:`ImageSequence`), or any source string
        ``cv2.VideoCapture`` accepts.
    name : str
        Used in the error message (``"left camera"``).

    Returns
    -------
    An object with ``grab() -> bool``, ``retrieve() -> ndarray``, ``release()`` and ``where``.

    Raises
    ------
    OSError
        The source cannot be opened.
    """
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    src = str(src)
    if "%" in src and not src.isdigit():
        return ImageSequence(src, name)
    cap = cv2.VideoCapture(int(src)) if src.isdigit() else cv2.VideoCapture(src)
    if not cap.isOpened():
        raise OSError(f"{name} {src!r}: cannot open (expected a device index, an image "
                      "pattern such as frames/%06d_left.png, or a video source)")
    return _Capture(cap, src)


def _to_grey(img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2 or a.dtype not in (np.uint8, np.uint16):
        raise _Unusable(f"not a single-channel 8- or 16-bit image (dtype {a.dtype}, shape {a.shape})")
    return np.ascontiguousarray(a)


def _retrieve_grey(cam, name: str):
    """``(image, "")`` of a grabbed frame, or ``(None, why)`` when it cannot be used."""
    try:
        return _to_grey(cam.retrieve()), ""
    except _Unusable as exc:
        where = "" if str(exc).startswith(cam.where) else f"{cam.where}: "
        return None, f"{name} camera: {where}{exc}"


class _Grabber:
    """A grabber thread per live source: the newest frame of each, stamped when it was grabbed.

    One thread per camera: each drains its own backend's buffer as frames come
    (two sources opened one after the other buffer different numbers of frames,
    and one thread grabbing both in turn would keep that lag for ever)."""

    def __init__(self, left, right) -> None:
        self._cams = (left, right)
        self._cond = threading.Condition()
        self._newest = [None, None]  # per camera: (seq, image or None, received, why damaged)
        self._ended = ""
        self._stop = False
        self._threads = [threading.Thread(target=self._run, args=(k,), name=f"camera-grabber-{k}", daemon=True)
                         for k in (0, 1)]
        for t in self._threads:
            t.start()

    def _run(self, k: int) -> None:
        cam, name, seq = self._cams[k], ("left", "right")[k], 0
        while not self._stop:
            ok = cam.grab()
            received = time.monotonic()
            if not ok:
                with self._cond:
                    self._ended = self._ended or (f"{name} camera {cam.where}: no frame (end of the stream or "
                                                  "the device stopped)")
                    self._cond.notify_all()
                return
            img, why = _retrieve_grey(cam, name)
            seq += 1
            with self._cond:
                self._newest[k] = (seq, img, received, why)
                self._cond.notify_all()

    def take(self, after, timeout: float):
        """The newest frame of each camera, both newer than ``after`` (their seqs):
        ``((seq_l, seq_r), left, right, earlier stamp, later stamp, why damaged)``, or
        ``(None, why ended)`` once a source ended or was silent for ``timeout`` s."""
        def ready():
            return all(n is not None and n[0] > a for n, a in zip(self._newest, after))

        with self._cond:
            if not self._cond.wait_for(lambda: self._ended or ready(), timeout):
                return None, f"no frame for {timeout:g} s"
            if not ready():
                return None, self._ended
            (sl, il, rl, wl), (sr, ir, rr, wr) = self._newest
            return (sl, sr), il, ir, min(rl, rr), max(rl, rr), "; ".join(w for w in (wl, wr) if w)

    def stop(self) -> bool:
        """Stop grabbing; True once the threads have ended (a grab may block a frame period)."""
        self._stop = True
        for t in self._threads:
            t.join(2.0)
        return not any(t.is_alive() for t in self._threads)


class StereoCameras:
    """Two camera sources read as one stereo pair; see the module docstring.

    Parameters
    ----------
    left, right : str
        Camera sources (see :func:`open_camera`).
    discard : int
        Frames to grab and drop before each stop-and-go capture, so that a
        device's buffer does not hand out a frame taken while moving. Use 0
        for image sequences (every image is a frame to keep).
    size : (int, int), optional
        ``(width, height)`` to ask of a device or a stream (the rig's), unless
        ``settings`` give ``width``/``height``.
    settings : list of (name, value)
        From :func:`parse_camera_settings`; for devices and streams only.

    Attributes
    ----------
    frames_read, frames_damaged : int
        Pairs returned, pairs skipped as damaged.
    damaged : list of str
        One line per damaged pair (:class:`DamagedFrame`'s message).
    end_reason : str
        Why the cameras ended (empty while they go on).
    notes : list of str
        The settings a device did not take (:func:`apply_settings`).
    live : bool
        A camera is a device or a stream (its frames come at their own pace,
        and the driver keeps those not read yet), not an image sequence or a
        video file.
    """

    def __init__(self, left: str, right: str, *, discard: int = 0, size=None, settings=()) -> None:
        self.left_src, self.right_src = str(left), str(right)
        self.discard = int(discard)
        self.notes: list[str] = []
        self._left = open_camera(left, "left camera")
        try:
            self._right = open_camera(right, "right camera")
            for name, cam in (("left", self._left), ("right", self._right)):
                self._configure(cam, f"{name} camera", size, list(settings))
        except BaseException:
            self._left.release()
            if hasattr(self, "_right"):
                self._right.release()
            raise
        self.live = bool(getattr(self._left, "live", True) or getattr(self._right, "live", True))
        #: both are devices or streams: a grabber thread stamps each pair when it is grabbed
        self.grabbing = all(isinstance(c, _Capture) and c.live for c in (self._left, self._right))
        # started now: it drains what a stream's backend buffered while it opened
        self._grabber = _Grabber(self._left, self._right) if self.grabbing else None
        self._taken = (0, 0)
        self.frames_read = 0
        self.frames_damaged = 0
        self.damaged: list[str] = []
        self.end_reason = ""
        self._damaged_in_a_row = 0

    def _configure(self, cam, name: str, size, settings) -> None:
        if not isinstance(cam, _Capture) or not cam.live:
            if settings:
                kind = "an image sequence" if isinstance(cam, ImageSequence) else "a video file"
                raise HandeyeError(f"--camera-set: {name} {cam.where!r} is {kind}: settings are for "
                                   "devices and streams")
            return
        if size is not None and not {"width", "height"} & {n for n, _ in settings}:
            w, h = (int(v) for v in size)
            # asked only where it differs (a stream, most often, takes no size), after a fourcc
            if (cam._cap.get(cv2.CAP_PROP_FRAME_WIDTH), cam._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) != (w, h):
                k = next((i for i, (n, _) in enumerate(settings) if n != "fourcc"), len(settings))
                settings[k:k] = [("width", float(w)), ("height", float(h))]
        self.notes += apply_settings(cam._cap, settings, f"{name} {cam.where}")

    def read(self, *, flush: bool = False):
        """Return ``(left, right, received)``, or None when a source has no more frames.

        ``received`` is ``time.monotonic()`` right after both grabs (live cameras: the later of
        the two grabs' stamps). When None is returned, :attr:`end_reason` says which camera
        ended where.

        Raises
        ------
        DamagedFrame
            This pair could not be used (counted; the next read goes on).
        """
        if self.end_reason:
            return None
        if self.grabbing:
            got = self._take_grabbed(flush)
            if got is None:
                return None
            images, received, why = got
        else:
            if flush:
                for _ in range(self.discard):
                    self._left.grab()
                    self._right.grab()
            ok_l = self._left.grab()
            ok_r = self._right.grab()
            received = time.monotonic()
            if not (ok_l and ok_r):
                ended = [(name, cam) for name, cam, ok in (("left", self._left, ok_l), ("right", self._right, ok_r))
                         if not ok]
                what = "; ".join(f"{name} camera: no image {cam.where}" if isinstance(cam, ImageSequence)
                                 else f"{name} camera {cam.where}: no frame (end of the video or the device stopped)"
                                 for name, cam in ended)
                self.end_reason = f"{what} after {self.frames_read} frames"
                return None
            got = [_retrieve_grey(cam, name) for name, cam in (("left", self._left), ("right", self._right))]
            images, why = [g[0] for g in got], [g[1] for g in got if g[1]]
        if why:
            index = self.frames_read + self.frames_damaged
            self.frames_damaged += 1
            self._damaged_in_a_row += 1
            err = DamagedFrame(index, "; ".join(why))
            self.damaged.append(str(err))
            if self._damaged_in_a_row >= MAX_DAMAGED_IN_A_ROW:
                self.end_reason = (f"{MAX_DAMAGED_IN_A_ROW} damaged frames in a row after {self.frames_read} "
                                   f"frames (last: {err})")
            raise err
        self._damaged_in_a_row = 0
        self.frames_read += 1
        return images[0], images[1], received

    def _take_grabbed(self, flush: bool):
        """``(images, received, why damaged)`` from the grabber thread, or None (``end_reason`` set)."""
        asked = time.monotonic()
        skip = self.discard if flush else 0
        while True:
            got = self._grabber.take(self._taken, LIVE_SILENCE_S)
            if got[0] is None:
                self.end_reason = f"{got[1]} after {self.frames_read} frames"
                return None
            seq, left, right, first, received, why = got
            self._taken = seq
            if flush and first <= asked:
                continue  # a camera's frame grabbed before the capture was asked for (the robot may have moved)
            if skip > 0:
                skip -= 1
                continue
            return [left, right], received, [why] if why else []

    def close(self) -> None:
        if self._grabber is not None and not self._grabber.stop():
            return  # a grab still blocks: the process's exit releases the devices
        self._left.release()
        self._right.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
