"""The camera image the page shows: the newest frame paired with its detections, as one JPEG made at most once.

The page asks for the next picture after the one it has drawn (`Frames.wait_newer`), so a slow browser gets the
newest picture and never a queue, and no picture is sent to it twice. A frame that is a JPEG already (capture
--jpeg) is passed on as it is; any other is encoded once, when the first browser asks for it.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict

import cv2
import numpy as np

HELD = 4               # frames held for their detections (detect answers within a frame or two)
JPEG_QUALITY = 80


def to_jpeg(frame: dict, quality: int = JPEG_QUALITY) -> bytes:
    """A camera frame's JPEG; a picture made on demand (`render`: a tiled arena's mosaic) rendered first."""
    if "render" in frame:
        return cv2.imencode(".jpg", frame["render"](), [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
    if frame["encoding"] == "jpeg":
        return bytes(frame["data"])
    ch = 1 if frame["encoding"] == "mono8" else 3
    img = np.frombuffer(frame["data"], np.uint8).reshape(frame["height"], frame["width"], ch)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()


class Frames:
    """Thread-safe: zenoh's threads put frames and detections, the web server reads pictures."""

    def __init__(self, on_new=None):
        self._lock = threading.Lock()
        self._encoding = threading.Lock()      # the web server and the Foxglove server share one JPEG a picture
        self._held: OrderedDict[int, dict] = OrderedDict()     # stamp -> camera frame
        self._shown: tuple[int, dict, dict | None] | None = None   # (seq, frame, overlay)
        self._jpeg: tuple[int, bytes] | None = None
        self.seq = 0
        self.encoded = 0
        self.received = 0
        self.encode_s = 0.0                    # CPU seconds spent making JPEGs (the view's telemetry)
        self._unpaired = 0
        self.on_new = on_new or (lambda: None)

    def frame(self, msg: dict) -> None:
        with self._lock:
            self.received += 1
            self._held[int(msg["stamp_ns"])] = msg
            while len(self._held) > HELD:
                self._held.popitem(last=False)
            self._unpaired += 1
            if self._unpaired < HELD:        # its detections will come: show it with them
                return
            self._show(msg, None)            # no detections for a while (detect not running): the frame alone
        self.on_new()

    def detections(self, stamp_ns: int, overlay: dict) -> None:
        with self._lock:
            msg = self._held.get(int(stamp_ns))
            if msg is None:
                return
            self._unpaired = 0
            self._show(msg, overlay)
        self.on_new()

    def _show(self, msg: dict, overlay: dict | None) -> None:
        self.seq += 1
        self._shown = (self.seq, msg, overlay)

    def latest(self) -> tuple[int, dict, bytes] | None:
        """(seq, meta with the overlay, JPEG) of the newest picture; its JPEG made once."""
        with self._lock:
            if self._shown is None:
                return None
            seq, msg, overlay = self._shown
        with self._encoding:
            if self._jpeg is None or self._jpeg[0] != seq:
                t0 = time.thread_time()
                self._jpeg = (seq, to_jpeg(msg))
                self.encode_s += time.thread_time() - t0
                self.encoded += 1
            jpeg = self._jpeg[1]
        meta = {"seq": seq, "stamp_ns": msg["stamp_ns"], "width": msg["width"], "height": msg["height"],
                "overlay": overlay}
        return seq, meta, jpeg
