"""Detection section: tags found per frame against their size in pixels a cell, ours beside OpenCV's defaults
in the same run, on the arena's camera model (services/arena: its lens, blur, exposure, gamma and sensor noise)
and on perturbed real frames (the authors' srcImg.jpg).

A scene of the arena's camera model: `scene(n, px_per_cell, seed)` is the arena of n robots whose camera's
resolution is scaled so that its tags are px_per_cell pixels a cell at the floor's centre; each frame moves
every robot a little (a few mm, a few degrees) and draws fresh sensor noise and ambient light. A found tag is
one with a true robot's id whose corners lie within a cell of that robot's true corners; any other detection
is a false identity.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from services.arena.core import ArenaCore
from services.arena.geometry import tag_to_floor
from services.detect.core import DetectCore
from swarmlight.calibration import aruco_dictionary

from .common import base_config

CELLS = 6                     # cells across a 4x4 tag: the bits and the black border


def dictionary_for(n: int) -> str:
    return "DICT_4X4_50" if n <= 50 else "DICT_4X4_100" if n <= 100 else "DICT_4X4_250" if n <= 250 \
        else "DICT_4X4_1000"


class Scene:
    """The arena's camera model of n robots, its resolution scaled to tags of px_per_cell pixels a cell."""

    def __init__(self, n: int, px_per_cell: float, seed: int, sets: list[str] | None = None, base: int = 640):
        probe = ArenaCore(base_config([f"arena.robots={n}", f"arena.seed={seed}",
                                       f"camera.dictionary=\"{dictionary_for(n)}\"", *(sets or [])]))
        s = px_per_cell / self._ppc(probe)
        w = int(round(base * s / 2)) * 2
        h = int(round(w * 3 / 4 / 2)) * 2
        self.cfg = base_config([f"arena.robots={n}", f"arena.seed={seed}", f"camera.width={w}",
                                f"camera.height={h}", f"camera.dictionary=\"{dictionary_for(n)}\"",
                                f"arena.floor_width_m={probe.floor_w}", f"arena.floor_height_m={probe.floor_h}",
                                *(sets or [])])
        self.arena = ArenaCore(self.cfg)
        self.px_per_cell = self._ppc(self.arena)
        self.size = (w, h)
        self.rng = np.random.default_rng([seed, 99])
        self.k = 0

    @staticmethod
    def _ppc(a: ArenaCore) -> float:
        c = np.array([a.camera_pixels(a.tag_corners_world(i)) for i in range(a.n)])
        return float(np.median(np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2).mean(axis=1))) / CELLS

    def true_corners(self) -> np.ndarray:
        return np.array([self.arena.camera_pixels(self.arena.tag_corners_world(i)) for i in range(self.arena.n)])

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The next frame (bgr8) and the true corners (n,4,2) of every robot's tag in it."""
        a, r = self.arena, self.rng
        if self.k:
            step = 0.1 * a.tag_m
            a.x = np.clip(a.x + r.normal(0, step, a.n), a.body_r_m, a.floor_w - a.body_r_m)
            a.y = np.clip(a.y + r.normal(0, step, a.n), a.body_r_m, a.floor_h - a.body_r_m)
            a.h = a.h + r.normal(0, 0.05, a.n)
        self.k += 1
        A = tag_to_floor(a.x, a.y, a.h, a.tag_m)
        amb = a.front.ambient_level(int(self.k * 33e6)) * float(r.uniform(0.8, 1.2))
        led = [None] * a.n
        img = a.renderer.render([], amb, a.ids, A, led, np.random.default_rng([a.seed, 5, self.k]))
        return img, self.true_corners()


def score(ids: np.ndarray, corners: np.ndarray, truth: np.ndarray) -> tuple[int, int]:
    """(tags found, false identities): a detection is right when its id is a robot's and its corners are within
    a cell of that robot's true corners."""
    found = false = 0
    side = np.linalg.norm(truth - np.roll(truth, -1, axis=1), axis=2).mean(axis=1)
    seen = set()
    for i, c in zip(np.asarray(ids).tolist(), np.asarray(corners).reshape(-1, 4, 2)):
        if 0 <= i < len(truth) and np.abs(c - truth[i]).max() < side[i] / CELLS and i not in seen:
            found += 1
            seen.add(i)
        else:
            false += 1
    return found, false


class OpenCVDefaults:
    """OpenCV's ArucoDetector with its default parameters."""
    name = "opencv"

    def __init__(self, dictionary: str):
        self.det = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), cv2.aruco.DetectorParameters())

    def __call__(self, img, stamp):
        corners, ids, _ = self.det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        if ids is None:
            return np.zeros(0, int), np.zeros((0, 4, 2))
        return ids.ravel(), np.asarray(corners).reshape(-1, 4, 2)


class Ours:
    """DetectCore's tags (tracking as configured)."""
    name = "ours"

    def __init__(self, cfg: dict):
        self.core = DetectCore(cfg)

    def __call__(self, img, stamp):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if self.core.tracking:
            return self.core.track_tags(gray, stamp)
        return self.core.find_tags(gray)


def sweep(ppcs, n: int = 16, seeds=(1,), frames: int = 10, sets: list[str] | None = None,
          detectors=("ours", "opencv")) -> list[dict]:
    rows = []
    for ppc in ppcs:
        for seed in seeds:
            sc = Scene(n, ppc, seed, sets)
            dets = {}
            for d in detectors:
                dets[d] = Ours(sc.cfg) if d == "ours" else OpenCVDefaults(dictionary_for(n))
            tot = {d: [0, 0] for d in dets}
            for k in range(frames):
                img, truth = sc.frame()
                for d, f in dets.items():
                    fo, fa = score(*f(img, (k + 1) * 33_333_333), truth)
                    tot[d][0] += fo
                    tot[d][1] += fa
            rows.append({"px_per_cell": round(sc.px_per_cell, 2), "size": sc.size, "seed": seed, "tags": n,
                         "frames": frames, **{d: {"found_rate": round(v[0] / (n * frames), 4), "false": v[1]}
                                              for d, v in tot.items()}})
    return rows


if __name__ == "__main__":
    import sys
    ppcs = [float(v) for v in sys.argv[1:]] or [2.5, 3, 3.5, 4, 5, 6, 8]
    for r in sweep(ppcs, frames=5):
        print(r)
