"""A tiled arena's cameras as one picture (docs/tiles.md): each tile's camera frame warped onto the floor through
its camera's floor homography, the cells side by side, the seams drawn, in the mosaic frame's orientation (x right,
y down the picture: floor metres from its corner, as fuse's markers are) at a scale a page can show. What the live
view and Foxglove show of a tiled arena, and `export --foxglove` writes. Pure (numpy, OpenCV): no I/O.

Each pixel of a cell comes from that cell's own camera (the seam is where the picture changes camera); the cell
borders are drawn solid (SEAM_BGR), each field's border dashed (FIELD_BGR), so the overlap bands, where a robot is
seen by two cameras and handed over, show as the strips between them. A tile whose frame is missing leaves its
cell black.
"""
from __future__ import annotations

import cv2
import numpy as np

from .tiles import MOSAIC_PX_PER_M, Grid, grid_of_fuse

SEAM_BGR = (0, 220, 255)        # the cells' borders: yellow
FIELD_BGR = (255, 160, 0)       # each field's border (the overlap's far side): blue
DASH_PX = 8


class Mosaic:
    """GRID's cameras (CAM_TO_FLOOR[k]: camera k px -> floor m) as one picture WIDTH_PX wide (the floor's aspect).
    LENSES[k] ({camera_matrix, dist_coeffs}, or None): camera k's lens, when its homography is of pixels undistorted
    by it (swarmlight.tiles.lenses): each cell's pixel is then looked up where the lens put it in the camera's
    image, so the picture's straight lines are the floor's."""

    def __init__(self, grid: Grid, cam_to_floor: list, width_px: int = 1280, lenses: list | None = None):
        if len(cam_to_floor) != grid.count:
            raise ValueError(f"mosaic: {len(cam_to_floor)} camera homographies for {grid.count} tiles")
        self.grid = grid
        self.px_per_m = float(width_px) / grid.floor_w
        self.size = (int(width_px), max(1, int(round(grid.floor_h * self.px_per_m))))
        S = np.diag([self.px_per_m, self.px_per_m, 1.0])
        self.boxes, self.maps = [], []
        for k in range(grid.count):
            x0, y0, x1, y1 = (int(round(v * self.px_per_m)) for v in grid.cell(k))
            x1, y1 = min(x1, self.size[0]), min(y1, self.size[1])
            self.boxes.append((x0, y0, x1, y1))
            # camera k px -> this cell's own pixels (the picture fills the cell alone)
            T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            H = T @ S @ np.asarray(cam_to_floor[k], float).reshape(3, 3)
            self.maps.append(source_map(H, (x1 - x0, y1 - y0), (lenses or [None] * grid.count)[k]))

    @property
    def scale(self) -> float:
        """Picture px per mosaic-frame px (fuse's markers, floor mm): what their overlay is scaled by."""
        return self.px_per_m / MOSAIC_PX_PER_M

    def compose(self, images: dict[int, np.ndarray]) -> np.ndarray:
        """Tile k's camera image (IMAGES[k], mono or BGR) in its cell; the seams over them. BGR, self.size."""
        out = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        for k, img in images.items():
            x0, y0, x1, y1 = self.boxes[k]
            if x1 <= x0 or y1 <= y0:
                continue
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            mx, my = self.maps[k]
            out[y0:y1, x0:x1] = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        self.draw_seams(out)
        return out

    def draw_seams(self, img: np.ndarray) -> None:
        for k in range(self.grid.count):
            fx0, fy0, fx1, fy1 = (v * self.px_per_m for v in self.grid.field(k))
            _dashed_rect(img, (fx0, fy0), (fx1 - 1, fy1 - 1), FIELD_BGR)
        for k in range(self.grid.count):
            x0, y0, x1, y1 = self.boxes[k]
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), SEAM_BGR, 2)

    def frame(self, stamp_ns: int, images: dict[int, np.ndarray]) -> dict:
        """The picture as a camera_frame message (bgr8), stamped as the tiles' frames it is made of."""
        img = self.compose(images)
        return {"stamp_ns": int(stamp_ns), "width": self.size[0], "height": self.size[1], "encoding": "bgr8",
                "data": img.tobytes()}

    def overlay(self, detections: dict) -> dict:
        """Fuse's detections (mosaic-frame px) in this picture's px: what the page and Foxglove draw over it."""
        s = self.scale

        def pts(p):
            return (np.asarray(p, float) * s).round(2).tolist()
        def part(d):      # a spot or an LED: its points scaled, whichever it carries
            return d if not d else {**d, **{k: pts(d[k]) for k in ("centre", "outline") if d.get(k) is not None}}
        out = [{**m, "corners": pts(m["corners"]), "centre": pts(m["centre"]), "spot": part(m.get("spot")),
                "led": part(m.get("led"))} for m in detections.get("markers", [])]
        return {**detections, "width": self.size[0], "height": self.size[1], "markers": out}


def source_map(H: np.ndarray, size: tuple[int, int], lens: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of a SIZE (w, h) picture, the camera pixel it shows (cv2.remap's maps): H (camera px ->
    picture px) inverted, then, with a LENS, distorted as the lens does (cv2.projectPoints on the pinhole's ray).
    Rays far outside the lens's field (where its polynomial folds back) map off the image: black."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    q = np.stack([u.ravel(), v.ravel(), np.ones(u.size)]) if w and h else np.zeros((3, 0))
    q = np.linalg.inv(H) @ q
    with np.errstate(divide="ignore", invalid="ignore"):
        px = (q[:2] / q[2]).T
    K = None if lens is None or lens.get("camera_matrix") is None else np.asarray(lens["camera_matrix"], float)
    dist = None if K is None else np.asarray(lens.get("dist_coeffs") or [], float).ravel()
    if K is not None and dist.size and np.any(dist):
        ray = (np.c_[px, np.ones(len(px))] @ np.linalg.inv(K).T)
        reach = 1.5 * np.hypot(K[0, 2] / K[0, 0], K[1, 2] / K[1, 1])    # the image's corner ray, and then some
        out = ~np.isfinite(ray).all(axis=1) | (np.hypot(ray[:, 0], ray[:, 1]) > reach)
        ray[out] = (0.0, 0.0, 1.0)
        px = cv2.projectPoints(ray.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2)
        px[out] = -1.0
    px[~np.isfinite(px).all(axis=1)] = -1.0
    return px[:, 0].reshape(h, w).astype(np.float32), px[:, 1].reshape(h, w).astype(np.float32)


def from_fuse(conf: dict, width_px: int = 1280) -> Mosaic | None:
    """The mosaic of fuse's config (its `fuse` section, as recorded: each camera's floor homography and lens, the
    floor, the layout); None where it names no layout (a recording made before fuse kept it)."""
    grid = grid_of_fuse(conf)
    tiles = (conf.get("fuse") or {}).get("tiles")
    return None if grid is None or not tiles else Mosaic(grid, [t["homography"] for t in tiles], width_px,
                                                         [t if t.get("camera_matrix") else None for t in tiles])


def _dashed_rect(img, p0, p1, colour) -> None:
    (x0, y0), (x1, y1) = p0, p1
    for a, b in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
        n = max(1, int(np.hypot(b[0] - a[0], b[1] - a[1]) // DASH_PX))
        for i in range(0, n, 2):
            t0, t1 = i / n, min(1.0, (i + 1) / n)
            cv2.line(img, (int(round(a[0] + (b[0] - a[0]) * t0)), int(round(a[1] + (b[1] - a[1]) * t0))),
                     (int(round(a[0] + (b[0] - a[0]) * t1)), int(round(a[1] + (b[1] - a[1]) * t1))), colour, 1)
