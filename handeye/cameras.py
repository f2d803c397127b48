"""Stereo cameras for live capture: two sources read as one pair.

A source is a device index (``0``), an image-sequence pattern
(``frames/%06d_left.png``, read with ``cv2.CAP_IMAGES``; OpenCV 5.1 reads
8-bit and 16-bit single-channel PNG sequences unchanged, checked by
``tests/handeye/test_record.py``), or anything else ``cv2.VideoCapture``
opens (a video file, a GStreamer pipeline). Colour frames are converted to
grey. Both cameras are ``grab()``-ed before either is ``retrieve()``-d, which
keeps the two exposures as close as the drivers allow; hardware-triggered
cameras are better still.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

__all__ = ["StereoCameras", "open_camera"]


def open_camera(src: str, name: str = "camera"):
    """Open one camera source as ``cv2.VideoCapture``.

    Parameters
    ----------
    src : str
        Device index (``"0"``), image-sequence pattern with a ``%d``-style
        field, or any source string ``cv2.VideoCapture`` accepts.
    name : str
        Used in the error message (``"left camera"``).

    Raises
    ------
    OSError
        The source cannot be opened.
    """
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    src = str(src)
    if src.isdigit():
        cap = cv2.VideoCapture(int(src))
    elif "%" in src:
        cap = cv2.VideoCapture(src, cv2.CAP_IMAGES)
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    else:
        cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise OSError(f"{name} {src!r}: cannot open (expected a device index, an image "
                      "pattern such as frames/%06d_left.png, or a video source)")
    return cap


def _to_grey(img, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2 or a.dtype not in (np.uint8, np.uint16):
        raise OSError(f"{name}: frame is not a single-channel 8- or 16-bit image "
                      f"(dtype {a.dtype}, shape {a.shape})")
    return np.ascontiguousarray(a)


class StereoCameras:
    """Two ``cv2.VideoCapture`` sources read as one stereo pair.

    Parameters
    ----------
    left, right : str
        Camera sources (see :func:`open_camera`).
    discard : int
        Frames to grab and drop before each stop-and-go capture, so that a
        device's buffer does not hand out a frame taken while moving. Use 0
        for image sequences (every image is a frame to keep).
    """

    def __init__(self, left: str, right: str, *, discard: int = 0) -> None:
        self.left_src, self.right_src = str(left), str(right)
        self.discard = int(discard)
        self._left = open_camera(left, "left camera")
        try:
            self._right = open_camera(right, "right camera")
        except OSError:
            self._left.release()
            raise
        self.frames_read = 0

    def read(self, *, flush: bool = False):
        """Return ``(left, right, received)`` or None when a source has no more frames.

        ``received`` is ``time.monotonic()`` right after both grabs.
        """
        if flush:
            for _ in range(self.discard):
                self._left.grab()
                self._right.grab()
        ok_l = self._left.grab()
        ok_r = self._right.grab()
        received = time.monotonic()
        if not (ok_l and ok_r):
            return None
        ok_l, left = self._left.retrieve()
        ok_r, right = self._right.retrieve()
        if not (ok_l and ok_r) or left is None or right is None:
            return None
        self.frames_read += 1
        return _to_grey(left, "left camera"), _to_grey(right, "right camera"), received

    def close(self) -> None:
        self._left.release()
        self._right.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
