"""A live camera stand-in: an MJPEG stream over HTTP on 127.0.0.1, read by OpenCV's FFmpeg backend.

Frame ``k`` is sent at ``start + k / fps`` (the same slots on every connection,
so two connections are a stereo pair), a uniform grey image whose level says
``k`` (:func:`frame_number`); :attr:`MJPEGStream.sent` holds each frame's
``time.monotonic()`` when its bytes were written.
"""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

__all__ = ["MJPEGStream", "frame_number"]

LEVELS = 40  # frame k has the grey level 40 + 5 * (k % 40): JPEG keeps a uniform level exactly


def frame_number(img: np.ndarray, near: int) -> int:
    """The ``k`` of a frame whose level was read, the one nearest ``near`` (the levels repeat every 40)."""
    r = int(round((float(np.median(img)) - 40.0) / 5.0)) % LEVELS
    return near + ((r - near) % LEVELS + LEVELS // 2) % LEVELS - LEVELS // 2


class MJPEGStream:
    """Serve ``frames`` frames (None: for ever) at ``fps``; ``url`` to open; ``close()``."""

    def __init__(self, fps: float = 20.0, frames: int | None = None, size=(64, 48)) -> None:
        self.fps, self.frames, self.size = float(fps), frames, size
        self.sent: dict[int, float] = {}
        self.start = time.monotonic()
        stream = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                k = int((time.monotonic() - stream.start) * stream.fps) + 1
                try:
                    while not stream._closed and (stream.frames is None or k < stream.frames):
                        delay = stream.start + k / stream.fps - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                        w, h = stream.size
                        ok, buf = cv2.imencode(".jpg", np.full((h, w), 40 + 5 * (k % LEVELS), np.uint8))
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                         + str(len(buf)).encode() + b"\r\n\r\n" + buf.tobytes() + b"\r\n")
                        self.wfile.flush()
                        stream.sent.setdefault(k, time.monotonic())
                        k += 1
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self._closed = False
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/stream.mjpg"

    def close(self) -> None:
        self._closed = True
        self._server.shutdown()
        self._server.server_close()
