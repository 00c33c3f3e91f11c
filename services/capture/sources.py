"""Capture sources (the I/O side): each is an iterator of (image, capture_stamp_ns).

- `camera:N`      cv2.VideoCapture(N) with width, height, fps, exposure; when the camera disappears (open or
                  read fails) it says so and reconnects with exponential back-off.
- `video:PATH`    a video file, paced at its own fps (`realtime`), optionally looped.
- `images:GLOB`   image files in sorted order, paced at `fps`, optionally looped.

Stamps: `stamps="wall"` (default) is time.time_ns() at the grab; `stamps="sim"` is index * 1e9 / fps from 0
(simulated time, so a run from files is reproducible). The lead's `arena` source lives in the capture shell.
"""
from __future__ import annotations

import glob as globmod
import sys
import time
from dataclasses import dataclass
from typing import Callable, Iterator

import cv2
import numpy as np


class SourceError(ValueError):
    pass


def _say(msg: str) -> None:
    print(f"[capture] {msg}", file=sys.stderr, flush=True)


@dataclass
class SourceOptions:
    width: int = 0                 # 0 = the device's default
    height: int = 0
    fps: float = 30.0              # camera request; pace of images; sim stamps
    exposure: float | None = None  # None = automatic; else the driver's CAP_PROP_EXPOSURE value
    loop: bool = False
    realtime: bool = True          # pace files at their fps
    stamps: str = "wall"           # wall | sim
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 8.0
    max_reconnects: int | None = None   # None = forever


class _Clock:
    def __init__(self, opts: SourceOptions, sleep: Callable[[float], None]):
        self.opts, self.sleep, self.n, self.t0 = opts, sleep, 0, None

    def tick(self) -> int:
        """Wait for the next frame's slot (if paced) and return its stamp."""
        o = self.opts
        period = 1.0 / o.fps if o.fps > 0 else 0.0
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        if o.realtime and period:
            due = self.t0 + self.n * period
            if due > now:
                self.sleep(due - now)
        stamp = int(round(self.n * 1e9 * period)) if o.stamps == "sim" else time.time_ns()
        self.n += 1
        return stamp


def camera_source(index: int, opts: SourceOptions, opener: Callable = cv2.VideoCapture,
                  sleep: Callable[[float], None] = time.sleep, say: Callable[[str], None] = _say
                  ) -> Iterator[tuple[np.ndarray, int]]:
    delay, failures, n = opts.reconnect_min_s, 0, 0
    while True:
        cap = opener(index)
        if cap is not None and cap.isOpened():
            if opts.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, opts.width)
            if opts.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, opts.height)
            if opts.fps:
                cap.set(cv2.CAP_PROP_FPS, opts.fps)
            if opts.exposure is not None:
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)      # V4L2: 1 = manual
                cap.set(cv2.CAP_PROP_EXPOSURE, float(opts.exposure))
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            say(f"camera {index} open: {w}x{h} at {cap.get(cv2.CAP_PROP_FPS):g} fps")
            got = False
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    break
                stamp = int(round(n * 1e9 / opts.fps)) if opts.stamps == "sim" else time.time_ns()
                n += 1
                if not got:
                    got, delay, failures = True, opts.reconnect_min_s, 0
                yield img, stamp
            cap.release()
            say(f"camera {index} disappeared (read failed)")
        else:
            if cap is not None:
                cap.release()
            say(f"camera {index} cannot be opened")
        failures += 1
        if opts.max_reconnects is not None and failures > opts.max_reconnects:
            raise SourceError(f"camera {index}: gave up after {failures} attempts")
        say(f"camera {index}: reconnecting in {delay:g} s")
        sleep(delay)
        delay = min(delay * 2.0, opts.reconnect_max_s)


def video_source(path: str, opts: SourceOptions, sleep: Callable[[float], None] = time.sleep
                 ) -> Iterator[tuple[np.ndarray, int]]:
    """Opens the file now (SourceError if it cannot), plays it lazily."""
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise SourceError(f"video {path} cannot be opened")
    return _play_video(cap, path, opts, sleep)


def _play_video(cap, path: str, opts: SourceOptions, sleep) -> Iterator[tuple[np.ndarray, int]]:
    fps = cap.get(cv2.CAP_PROP_FPS) or opts.fps
    clock = _Clock(SourceOptions(**{**opts.__dict__, "fps": fps if fps > 0 else opts.fps}), sleep)
    try:
        frames = 0
        while True:
            ok, img = cap.read()
            if not ok:
                if opts.loop and frames:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    frames = 0
                    continue
                if not frames and opts.loop:
                    raise SourceError(f"video {path}: no frames")
                return
            frames += 1
            yield img, clock.tick()
    finally:
        cap.release()


def images_source(pattern: str, opts: SourceOptions, sleep: Callable[[float], None] = time.sleep
                  ) -> Iterator[tuple[np.ndarray, int]]:
    """Globs now (SourceError if nothing matches), reads lazily."""
    files = sorted(globmod.glob(pattern))
    if not files:
        raise SourceError(f"images {pattern!r}: no file matches")
    return _read_images(files, opts, sleep)


def _read_images(files: list[str], opts: SourceOptions, sleep) -> Iterator[tuple[np.ndarray, int]]:
    clock = _Clock(opts, sleep)
    while True:
        for f in files:
            img = cv2.imread(f, cv2.IMREAD_UNCHANGED)
            if img is None:
                raise SourceError(f"image {f} cannot be read")
            if img.ndim == 3 and img.shape[2] == 4:
                img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
            yield img, clock.tick()
        if not opts.loop:
            return


def open_source(spec: str, opts: SourceOptions | None = None) -> Iterator[tuple[np.ndarray, int]]:
    """'camera:N', 'video:PATH', 'images:GLOB' -> an iterator of (image, capture_stamp_ns)."""
    opts = opts or SourceOptions()
    kind, _, arg = spec.partition(":")
    if kind in ("http", "https", "rtsp"):       # a network camera (an MJPEG stream, swarmlight emulate's camera)
        return camera_source(spec, opts)
    if kind == "camera":
        try:
            return camera_source(int(arg or 0), opts)
        except ValueError:
            raise SourceError(f"source {spec!r}: camera index must be an integer") from None
    if kind == "video" and arg:
        return video_source(arg, opts)
    if kind == "images" and arg:
        return images_source(arg, opts)
    raise SourceError(f"source {spec!r}: expected camera:N, video:PATH or images:GLOB (or arena)")


def options_from_config(cfg: dict) -> SourceOptions:
    """SourceOptions from a full config: [capture] and the camera's width, height, fps."""
    cap, cam = cfg.get("capture") or {}, cfg.get("camera") or {}
    exposure = float(cap.get("exposure", -1.0))
    return SourceOptions(width=int(cam.get("width", 0)), height=int(cam.get("height", 0)),
                         fps=float(cam.get("fps", 30.0)), exposure=None if exposure < 0 else exposure,
                         loop=bool(cap.get("loop", False)), realtime=bool(cap.get("realtime", True)),
                         stamps=str(cap.get("stamps", "wall")),
                         reconnect_min_s=float(cap.get("reconnect_min_s", 0.5)),
                         reconnect_max_s=float(cap.get("reconnect_max_s", 8.0)))
