"""What every benchmark section shares: synthetic scenes of moving tags, our pipeline stage by stage, CPU timers
and summary statistics.

CPU time is this thread's (time.thread_time); OpenCV runs single-threaded in the benchmark (cv2.setNumThreads(1),
set by `swarmlight bench`), so a stage's CPU time is all the CPU it used. Wall time is beside it: on a shared
machine wall time is CPU time plus waiting for a core.
"""
from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from swarmlight.frames import decode_frame, encode_frame
from services.detect import synth
from services.detect.core import DetectCore
from services.project.core import ProjectCore
from swarmlight import config as configmod
from swarmlight.calibration import dictionary_for, embed_camera_calibration
from swarmlight.projector_image import render
from .. import topics

CAMERA_PERIOD_MS = 1000.0 / 30.0       # the camera's frame period at 30 fps
REFRESH_MS = 1000.0 / 60.0             # the projector's refresh: the bit clock
SLOTS = 12                             # a motion8 packet: header 2, data 8, parity, ACK
# The authors' homography, projector px -> camera px at 640x480 (../shared/data/swarmbot-2017/README.md)
AUTHORS_H_PROJ_TO_CAM = np.array([[0.350, -0.007, 157.8], [-0.019, 0.333, 68.7], [-5.7e-6, -7.6e-5, 1.0]])


def base_config(sets: list[str] | None = None) -> dict:
    return embed_camera_calibration(configmod.load(None, sets or []))


def bench_section(cfg: dict) -> dict:
    return dict(cfg.get("bench") or {})


def cam_to_proj(size: tuple[int, int]) -> np.ndarray:
    """Camera px -> projector px for a camera of this size: the authors' calibration, rescaled."""
    s = np.diag([640.0 / size[0], 480.0 / size[1], 1.0])
    return np.linalg.inv(AUTHORS_H_PROJ_TO_CAM) @ s


class Clock:
    """Wall and CPU time of a block: `with Clock() as c: ...; c.cpu_ms, c.wall_ms`."""

    def __enter__(self) -> "Clock":
        self._w, self._c = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall_ms = (time.perf_counter() - self._w) * 1e3
        self.cpu_ms = (time.thread_time() - self._c) * 1e3


def stats(xs: list[float]) -> dict:
    """mean, std, median, p90 of a list of ms (rounded to µs)."""
    if not xs:
        return {"mean": None, "std": None, "median": None, "p90": None, "n": 0}
    s = sorted(xs)
    return {"mean": round(statistics.fmean(s), 4), "std": round(statistics.pstdev(s), 4),
            "median": round(statistics.median(s), 4), "p90": round(s[int(0.9 * (len(s) - 1))], 4), "n": len(s)}


# ---------------------------------------------------------------------------------------------- scenes
@dataclass
class Scene:
    """n tags on a jittered grid of a size x size camera frame, moving (services.detect.synth.moved), as
    `frames` encoded camera frames (bgr8) looped with ever-increasing stamps."""
    n: int
    size: tuple[int, int]
    seed: int = 1
    frames: int = 16
    side: float | None = None            # tag side in px (None: from the grid)
    dictionary: str = field(init=False)
    side_px: float = field(init=False)

    def __post_init__(self):
        self.dictionary = dictionary_for(self.n)
        w, h = self.size
        cols = max(1, math.ceil(math.sqrt(self.n * w / h)))
        cell = min(w / cols, h / max(1, math.ceil(self.n / cols)))
        # the grid's own size (a third of a cell), but at least 20 px where a cell has room for it
        self.side_px = self.side or max(0.32 * cell, min(20.0, 0.5 * cell))
        self.tags = synth.grid_tags(self.n, self.size, side_px=self.side_px, seed=self.seed)
        self.messages = [encode_frame(img, 0, k) for k, img in enumerate(self.images())]

    def images(self):
        robot = {"led_offset": (0.0, 1.1), "led_radius": 0.12}
        for k in range(self.frames):
            yield synth.render_tag_frame(synth.moved(self.tags, k, seed=self.seed + 1), self.size, self.dictionary,
                                         led_offset=robot["led_offset"], led_radius=robot["led_radius"])

    def frame(self, k: int) -> dict:
        """Camera frame k (k = 0, 1, 2, ... for as long as needed): stamps at 30 fps."""
        m = self.messages[k % self.frames]
        return {**m, "stamp_ns": int(round(k * 1e9 / 30.0)), "frame_index": k, "seq": k}


@lru_cache(maxsize=4)
def scene(n: int, w: int, h: int, frames: int = 16, seed: int = 1, side: float | None = None) -> Scene:
    return Scene(n, (w, h), seed, frames, side)


# ---------------------------------------------------------------------------------------------- our pipeline
class OurPipeline:
    """Our stages in one thread, as the services run them: per camera frame decode + DetectCore (detect, pose,
    colour sample, message) + ProjectCore taking the spots (spot transform, camera -> projector points); per
    projector refresh the bit schedule (ProjectCore.frame) and the projector image (render)."""

    def __init__(self, cfg: dict, sc: Scene, detect_over: dict | None = None):
        over = {"detect": {"dictionary": sc.dictionary, **(detect_over or {})}}
        self.cfg = configmod.merge(cfg, over)
        self.scene = sc
        self.detect = DetectCore({k: self.cfg.get(k, {}) for k in ("camera", "detect", "robot_types")})
        self.project = ProjectCore({"projector": self.cfg["projector"], "lockstep": False,
                                    "homography_cam_to_proj": cam_to_proj(sc.size).tolist()})
        self.camera_k = 0
        self.proj_k = 0
        self.found: list[int] = []

    def camera_frame(self) -> dict:
        """One camera frame through decode, detection and the spot transform: CPU ms per stage."""
        msg = self.scene.frame(self.camera_k)
        self.camera_k += 1
        with Clock() as c_dec:
            image = decode_frame(msg)
        with Clock() as c_det:
            det = self.detect.detections(image, msg["stamp_ns"], msg["frame_index"])
        with Clock() as c_sp:
            self.project.step(topics.DETECT_MARKERS, det)
        cpu = self.detect.last_cpu_ms
        self.found.append(len(det["markers"]))
        return {"decode": c_dec.cpu_ms, "detect": cpu["detect"], "pose": cpu["pose"], "colour": cpu["colour"],
                "message": cpu["message"], "spot_transform": c_sp.cpu_ms,
                "camera_frame_cpu": c_dec.cpu_ms + c_det.cpu_ms + c_sp.cpu_ms,
                "camera_frame_wall": c_dec.wall_ms + c_det.wall_ms + c_sp.wall_ms,
                "full_search": self.detect.last_counters.get("full_search", 1)}

    def projector_frame(self) -> dict:
        """One refresh: every robot's spot lit (the worst case for the image), the frame taken off the bit
        schedule and drawn."""
        k = self.proj_k
        self.proj_k += 1
        robots = sorted(self.project.spots)
        with Clock() as c_s:
            if k % SLOTS == 0:     # a packet's worth of bits for every robot, once a packet
                entries = [{"robot": r, "first_frame": k, "frames_per_bit": 1, "bits": [1] * SLOTS,
                            "kind": "packet", "command_id": f"{r}:{k}"} for r in robots]
                self.project.step(topics.PROTOCOL_SCHEDULE, {"stamp_ns": 0, "based_on_stamp_ns": 0,
                                                             "horizon_frame": k + SLOTS, "entries": entries})
            frame = self.project.frame(k)
        with Clock() as c_r:
            render(frame)
        return {"schedule": c_s.cpu_ms, "render": c_r.cpu_ms, "projector_frame_cpu": c_s.cpu_ms + c_r.cpu_ms,
                "projector_frame_wall": c_s.wall_ms + c_r.wall_ms, "spots": len(frame["spots"])}


def frames_per_camera_frame(cfg: dict) -> float:
    """Projector refreshes per camera frame (60 Hz / 30 fps = 2): detection is amortised over them."""
    return float(cfg["projector"]["refresh_hz"]) / float(cfg["camera"]["fps"])


def camera_interval(pipe: OurPipeline, out: dict[str, list[float]], owed: float, per: float) -> float:
    """One camera frame and the projector frames it owes (`per` a camera frame, fractions carried in `owed`),
    their CPU ms appended to `out` by stage; returns what is still owed."""
    for k, v in pipe.camera_frame().items():
        out.setdefault(k, []).append(v)
    owed += per
    while owed >= 1.0:
        owed -= 1.0
        for k, v in pipe.projector_frame().items():
            out.setdefault(k, []).append(v)
    return owed


def run_ours(pipe: OurPipeline, camera_frames: int) -> dict:
    """camera_frames camera frames and the projector frames between them; lists of CPU ms per stage."""
    per = frames_per_camera_frame(pipe.cfg)
    out: dict[str, list[float]] = {}
    owed = 0.0
    for _ in range(camera_frames):
        owed = camera_interval(pipe, out, owed, per)
    return out


def ours_per_projector_frame(t: dict, per: float) -> float:
    """CPU ms per projector frame, all stages: the camera-frame stages amortised over `per` refreshes."""
    return statistics.fmean(t["camera_frame_cpu"]) / per + statistics.fmean(t["projector_frame_cpu"])


def warm(n_frames: int = 1) -> None:
    """Touch OpenCV once so first-call costs stay out of the figures."""
    img = np.zeros((64, 64), np.uint8)
    for _ in range(n_frames):
        cv2.GaussianBlur(img, (3, 3), 0)
