"""Synthetic camera frames of tags with known geometry, for tests and the detection benchmark.

A camera looking straight down at the arena plane sees it through a similarity, so each tag is drawn in the
image by its centre (px), side (px) and angle (rad: the direction of the tag's +x axis, corner 0 -> 1, in
pixel axes), with a white quiet zone and its LED as a filled disc at the robot type's led_offset.
The robot's heading in the image is then angle - pi/2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from swarmlight.calibration import aruco_dictionary


@dataclass(frozen=True)
class SynthTag:
    id: int
    centre: tuple[float, float]
    side_px: float
    angle_rad: float = 0.0
    led_bgr: tuple[int, int, int] | None = None


def tag_corners(t: SynthTag, scale: float = 1.0) -> np.ndarray:
    """Image corners (4,2) of a square of scale * side around the tag centre, in ArUco corner order."""
    c, s = math.cos(t.angle_rad), math.sin(t.angle_rad)
    ex, ey = np.array([c, s]), np.array([-s, c])
    h = 0.5 * t.side_px * scale
    ctr = np.asarray(t.centre, float)
    return np.array([ctr - h * ex - h * ey, ctr + h * ex - h * ey, ctr + h * ex + h * ey, ctr - h * ex + h * ey])


def tag_point(t: SynthTag, p) -> np.ndarray:
    """A point given in the tag's own frame (tag-side units) in image px."""
    c, s = math.cos(t.angle_rad), math.sin(t.angle_rad)
    return np.asarray(t.centre, float) + t.side_px * (p[0] * np.array([c, s]) + p[1] * np.array([-s, c]))


def render_tag_frame(tags: list[SynthTag], size: tuple[int, int] = (640, 480), dictionary: str = "DICT_4X4_50",
                     background: int = 170, led_offset=(0.0, 1.1), led_radius: float = 0.12, quiet: float = 1.5,
                     supersample: int = 4) -> np.ndarray:
    """A bgr8 frame (h, w, 3) of the tags (rendered at supersample x resolution, then area-averaged)."""
    w, h = size
    ss = supersample
    big = np.full((h * ss, w * ss, 3), background, np.uint8)
    d = aruco_dictionary(dictionary)
    cells = 6          # 4x4 bits + a one-cell black border
    for t in tags:
        res = cells * 8
        marker = cv2.aruco.generateImageMarker(d, t.id, res, borderBits=1)
        pad = int(round((quiet - 1.0) / 2 * res))
        tile = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        n = tile.shape[0]
        src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32) - 0.5
        dst = (tag_corners(t, scale=n / res) + 0.5) * ss - 0.5
        m = cv2.getPerspectiveTransform(src, dst.astype(np.float32))
        warped = cv2.warpPerspective(tile, m, (w * ss, h * ss), flags=cv2.INTER_LINEAR, borderValue=0)
        mask = cv2.warpPerspective(np.full_like(tile, 255), m, (w * ss, h * ss), flags=cv2.INTER_NEAREST)
        big[mask > 0] = warped[mask > 0][:, None]
        if t.led_bgr is not None:
            p = (tag_point(t, led_offset) + 0.5) * ss - 0.5
            r = max(1, int(round(led_radius * t.side_px * ss * 1.6)))
            cv2.circle(big, (int(round(p[0])), int(round(p[1]))), r, tuple(int(v) for v in t.led_bgr), -1, cv2.LINE_AA)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def grid_tags(n: int, size: tuple[int, int] = (640, 480), side_px: float | None = None, seed: int = 0,
              led_bgr=(40, 40, 220)) -> list[SynthTag]:
    """n tags (ids 0..n-1) on a jittered grid over the frame, each at its own seeded angle."""
    rng = np.random.default_rng(seed)
    cols = max(1, math.ceil(math.sqrt(n * size[0] / size[1])))
    rows = max(1, math.ceil(n / cols))
    cw, ch = size[0] / cols, size[1] / rows
    side = side_px or 0.32 * min(cw, ch)
    out = []
    for i in range(n):
        r, c = divmod(i, cols)
        j = rng.uniform(-0.08, 0.08, 2) * (cw, ch)
        out.append(SynthTag(i, ((c + 0.5) * cw + j[0], (r + 0.5) * ch + j[1]), side,
                            float(rng.uniform(-math.pi, math.pi)), led_bgr))
    return out
