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
    """A bgr8 frame (h, w, 3) of the tags (rendered at supersample x resolution, then area-averaged).

    Each tag is warped into its own bounding box only (the same pixels as a whole-frame warp, far cheaper),
    so frames of a thousand tags at 1920x1080 render in a second or so."""
    w, h = size
    ss = supersample
    big = np.full((h * ss, w * ss, 3), background, np.uint8)
    d = aruco_dictionary(dictionary)
    cells = d.markerSize + 2          # the bits + a one-cell black border
    res = cells * 8
    pad = int(round((quiet - 1.0) / 2 * res))
    tiles: dict[int, np.ndarray] = {}
    for t in tags:
        if t.id not in tiles:
            marker = cv2.aruco.generateImageMarker(d, t.id, res, borderBits=1)
            tiles[t.id] = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        tile = tiles[t.id]
        n = tile.shape[0]
        src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32) - 0.5
        dst = (tag_corners(t, scale=n / res) + 0.5) * ss - 0.5
        x0, y0 = (int(max(0, np.floor(dst[:, k].min()) - 2)) for k in (0, 1))
        x1, y1 = int(min(w * ss, np.ceil(dst[:, 0].max()) + 3)), int(min(h * ss, np.ceil(dst[:, 1].max()) + 3))
        if x1 <= x0 or y1 <= y0:
            continue
        m = cv2.getPerspectiveTransform(src, (dst - (x0, y0)).astype(np.float32))
        box = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(tile, m, box, flags=cv2.INTER_LINEAR, borderValue=0)
        mask = cv2.warpPerspective(np.full_like(tile, 255), m, box, flags=cv2.INTER_NEAREST)
        roi = big[y0:y1, x0:x1]
        roi[mask > 0] = warped[mask > 0][:, None]
        if t.led_bgr is not None:
            p = (tag_point(t, led_offset) + 0.5) * ss - 0.5
            r = max(1, int(round(led_radius * t.side_px * ss * 1.6)))
            cv2.circle(big, (int(round(p[0])), int(round(p[1]))), r, tuple(int(v) for v in t.led_bgr), -1, cv2.LINE_AA)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def moved(tags: list[SynthTag], k: int, step_px: float = 1.5, turn_rad: float = 0.02, seed: int = 0) -> list[SynthTag]:
    """The tags k camera frames later: each drives along its own seeded direction at step_px a frame and turns
    turn_rad a frame, back and forth over a period of 16 frames (so a looped sequence has no jumps)."""
    rng = np.random.default_rng(seed)
    dirs = rng.uniform(-math.pi, math.pi, len(tags))
    phase = k % 16
    s = phase if phase <= 8 else 16 - phase          # 0..8..0
    out = []
    for t, a in zip(tags, dirs):
        out.append(SynthTag(t.id, (t.centre[0] + s * step_px * math.cos(a), t.centre[1] + s * step_px * math.sin(a)),
                            t.side_px, t.angle_rad + s * turn_rad, t.led_bgr))
    return out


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
