"""The arena's camera: what the C270 sees of the floor, the projected light, the robots, their tags and LEDs.

Rendered in linear light straight in the camera's own (distorted) image, at the camera's size. What never moves is
made once: the floor's albedo through the lens, where the projector reaches, and the lens map of each camera pixel
onto the projector's image. Per frame: the exposure's projector frames summed on the projector's side, then remapped
through that map only where a lit projector tile reaches (a few spots, not the whole image); the robots drawn where
the true lens puts them (each tag one small cv2.warpPerspective, the lens a homography over a tag); then blur,
exposure and gamma (a table on square-root-encoded 8-bit linear light) and sensor noise (its level-dependent sigma
a table too).
Its cost against the ideal-image pipeline: docs/benchmarks.md "The simulated camera" (tools/render_cost.py).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .geometry import Pinhole, apply_h, distortion_maps

PARAMS = ("floor_albedo", "floor_texture", "surround_albedo", "body_albedo", "panel_bgr", "tag_black",
          "tag_white", "tag_quiet_zone", "led_brightness", "exposure", "gamma", "blur_sigma_px",
          "noise_read", "noise_shot", "camera_ambient")
CIRCLE_POINTS = 28
PROJECTOR_TILE = 64       # px: the projector image's lit parts are found by tiles of this side ...
CAMERA_TILE = 32          # ... and only camera tiles reading them are remapped
BLUR_TAP = 1e-3          # the lens blur's kernel: taps down to this fraction of the centre's weight
TEX_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])   # a tag texture's corners, in its sides


def _meets(a, b) -> bool:
    """Two boxes (x0, y0, x1, y1), ends exclusive, share a pixel."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _circle(cx: float, cy: float, r: float, n: int = CIRCLE_POINTS) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


class ProjectorView:
    """One projector as one camera sees it: where each camera pixel reads the projector's image on the floor,
    which camera tiles read which projector tiles, and the floor it covers (a fixed part of the renderer)."""

    def __init__(self, projector_h, projector_size, ideal_xy: np.ndarray, g_floor: np.ndarray, w: int, h: int):
        self.w, self.h = w, h
        to_proj = np.asarray(projector_h, float) @ np.linalg.inv(g_floor)   # ideal camera px -> projector px
        pq = apply_h(to_proj, ideal_xy).astype(np.float32)
        self.proj_map = cv2.convertMaps(pq[..., 0], pq[..., 1], cv2.CV_16SC2)
        self.size = tuple(int(v) for v in projector_size)
        self._tiles(pq)
        self.cover = self.from_projector(np.full(self.size[::-1], 255, np.uint8)) * np.float32(1 / 255)

    def _tiles(self, pq: np.ndarray) -> None:
        """Which camera tiles (CAMERA_TILE px) read which projector tiles (PROJECTOR_TILE px): a projector image is
        mostly dark (a few spots), and only the camera tiles that read a lit projector tile are remapped."""
        pw, ph = self.size
        self.prow = np.arange(0, ph, PROJECTOR_TILE)
        self.pcol = np.arange(0, pw, PROJECTOR_TILE)
        self.crow = np.arange(0, self.h, CAMERA_TILE)
        self.ccol = np.arange(0, self.w, CAMERA_TILE)
        yy, xx = np.mgrid[0:self.h, 0:self.w]
        cam_tile = (yy // CAMERA_TILE) * len(self.ccol) + xx // CAMERA_TILE
        reads = np.zeros((len(self.crow) * len(self.ccol), len(self.prow) * len(self.pcol)), bool)
        for dx in (0, 1):            # bilinear: the pixel at floor(x) and the one after it
            for dy in (0, 1):
                u, v = np.floor(pq[..., 0]) + dx, np.floor(pq[..., 1]) + dy
                inside = (u >= 0) & (u < pw) & (v >= 0) & (v < ph)
                pt = ((v[inside] // PROJECTOR_TILE).astype(int) * len(self.pcol)
                      + (u[inside] // PROJECTOR_TILE).astype(int))
                reads[cam_tile[inside], pt] = True
        self.tile_reads = reads.astype(np.float32)

    def from_projector(self, img: np.ndarray, into: np.ndarray | None = None, gain: float = 1.0) -> np.ndarray:
        """A projector image (uint8, the projector's size) as the camera sees it on the floor: a uint8 image, or
        added (times gain) into the float image `into`, only where a lit projector tile reaches."""
        m1, m2 = self.proj_map
        if into is None:
            return cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        th, tw, t = len(self.prow), len(self.pcol), PROJECTOR_TILE
        if img.shape != (th * t, tw * t):        # a projector size that is no multiple of the tile
            img = np.pad(img, ((0, th * t - img.shape[0]), (0, tw * t - img.shape[1])))
        lit = img.reshape(th, t, tw * t).max(axis=1).reshape(th, tw, t).max(axis=2)
        cams = (self.tile_reads @ (lit.ravel() > 0).astype(np.float32)).reshape(len(self.crow), len(self.ccol)) > 0
        edges = np.diff(np.pad(cams.astype(np.int8), ((0, 0), (1, 1))), axis=1)
        for r, c0 in zip(*np.nonzero(edges == 1)):          # runs of lit tiles in a row: one remap each
            c1 = c0 + int(np.argmax(edges[r, c0 + 1:] == -1)) + 1
            y0, y1 = self.crow[r], min(self.crow[r] + CAMERA_TILE, self.h)
            x0, x1 = self.ccol[c0], min(self.ccol[c0] + CAMERA_TILE * (c1 - c0), self.w)
            seen = cv2.remap(img, m1[y0:y1, x0:x1], m2[y0:y1, x0:x1], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            roi = into[y0:y1, x0:x1]
            cv2.scaleAdd(seen.astype(np.float32), gain, roi, dst=roi)
        return into


class CameraRenderer:
    def __init__(self, p: dict, camera: Pinhole, dist: np.ndarray, floor_size, projector_h: np.ndarray,
                 projector_size, robot_type: dict, robot_height_m: float, dictionary, ids, seed: int):
        missing = [k for k in PARAMS if k not in p]
        if missing:
            raise KeyError(f"[arena] config lacks camera-render key(s): {', '.join(missing)}")
        self.p = p
        self.w, self.h = camera.width, camera.height
        self.K, self.dist = np.asarray(camera.K, float), np.asarray(dist, float)
        self.K_inv = np.linalg.inv(self.K)
        ideal = Pinhole(self.K, camera.R, camera.t, self.w, self.h)     # the pinhole the lens distorts
        self.g_top = ideal.plane_homography(robot_height_m)            # robot tops (tags, panels, LEDs) -> ideal px
        g_floor = ideal.floor_homography()
        # once: each camera pixel's ideal (pinhole) position, then where on the floor and the projector image it is
        m1, m2, pad = distortion_maps(self.K, self.dist, self.w, self.h)
        fx, fy = cv2.convertMaps(m1, m2, cv2.CV_32FC1)
        ideal_xy = np.stack([fx - pad, fy - pad], -1).astype(np.float64)
        # one projector (a 3x3 homography) or a tiled arena's several (a list of them, one size): each its own map
        hs = np.asarray(projector_h, float)
        self.single = hs.ndim == 2
        self.views = [ProjectorView(H, projector_size, ideal_xy, g_floor, self.w, self.h)
                      for H in ([hs] if self.single else list(hs))]
        self.proj_size = self.views[0].size
        self.cover = self.views[0].cover
        for v in self.views[1:]:
            self.cover = self.cover + v.cover
        self.floor_albedo = self._floor(g_floor, floor_size, seed, m1, m2, pad)
        ts = float(robot_type["tag_size_m"])
        self.tag_size = ts
        self.body = _circle(0, 0, float(robot_type["body_radius"]))
        po = robot_type["panel_offset"]
        self.panel = _circle(float(po[0]), float(po[1]), float(robot_type["panel_radius"]))
        self.led_offset = np.array(robot_type["led_offset"], float)
        self.led_radius = float(robot_type["led_radius"])
        # camera px per tag side, at the floor's centre: textures are made at 1.5x that
        fw, fh = floor_size
        c = apply_h(self.g_top, np.array([[fw / 2, fh / 2], [fw / 2 + ts, fh / 2]]))
        tag_px = float(np.linalg.norm(c[1] - c[0]))
        self.tags = {int(i): self._tag_texture(dictionary, int(i), 1.5 * tag_px) for i in ids}
        q = float(p["tag_quiet_zone"])
        npx = self.tags[int(ids[0])].shape[0] if len(ids) else 1
        s = q / npx                                                   # texture px -> tag units
        self.tex_to_tag = np.array([[s, 0, -q / 2 + s / 2], [0, s, -q / 2 + s / 2], [0, 0, 1]])
        self._tables()
        self._painted = None        # (albedo with the robots, each robot's (id, pose bytes), its box): the last frame's
        self._buf = None            # the albedo buffer robots_albedo paints into
        self._lit = np.empty_like(self.floor_albedo)
        n = self.w * self.h * 3
        self.noise_pool = np.random.default_rng([seed, 71]).standard_normal(n + 65536, dtype=np.float32)

    # ---- fixed parts
    def _tables(self) -> None:
        """Exposure and gamma as a table on 8-bit square-root-encoded linear light (as fine as the 8-bit gamma
        output it maps to); the sensor noise's sigma (8-bit levels) per output level."""
        p = self.p
        s = np.arange(256, dtype=np.float64) / 255.0                        # sqrt of linear light
        self.gamma_lut = np.clip(np.round(255.0 * (s * s) ** (1.0 / float(p["gamma"]))), 0, 255).astype(np.uint8)
        level = np.arange(256, dtype=np.float64)
        shot2, read2 = float(p["noise_shot"]) ** 2, float(p["noise_read"]) ** 2
        self.sigma_lut = np.sqrt(read2 + shot2 * level).astype(np.float32)
        sig = float(p["blur_sigma_px"])
        # the taps that weigh at least BLUR_TAP of the centre's (the C270's 0.45 px: 3 taps where the 3-sigma rule
        # took 5; the two left out weigh 5e-5 of the centre, under 0.03 of a level at white: 0.9 ms a frame, not 1.9)
        reach = int(sig * math.sqrt(2 * math.log(1 / BLUR_TAP))) if sig > 0 else 0
        self.blur_ksize = 2 * max(1, reach) + 1 if sig > 0 else 0

    def _from_projector(self, img: np.ndarray, into: np.ndarray | None = None, gain: float = 1.0) -> np.ndarray:
        """The (first) projector's image as the camera sees it (ProjectorView.from_projector)."""
        return self.views[0].from_projector(img, into, gain)

    def _floor(self, g_floor, floor_size, seed, m1, m2, pad) -> np.ndarray:
        """The floor's albedo through the lens (made once on the ideal image, a little larger, then remapped)."""
        p = self.p
        iw, ih = self.w + 2 * pad, self.h + 2 * pad
        shift = np.array([[1, 0, pad], [0, 1, pad], [0, 0, 1]], float)
        img = np.full((ih, iw, 3), float(p["surround_albedo"]), np.float32)
        fw, fh = floor_size
        corners = apply_h(shift @ g_floor, np.array([[0, 0], [fw, 0], [fw, fh], [0, fh]], float))
        mask = np.zeros((ih, iw), np.uint8)
        cv2.fillPoly(mask, [np.round(corners * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        rng = np.random.default_rng([seed, 73])
        tex = cv2.resize(rng.standard_normal((24, 32)).astype(np.float32), (iw, ih), interpolation=cv2.INTER_CUBIC)
        floor = float(p["floor_albedo"]) * (1.0 + float(p["floor_texture"]) * tex)
        a = (mask.astype(np.float32) / 255.0)[..., None]
        ideal = img * (1 - a) + floor[..., None] * a
        return cv2.remap(ideal, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _tag_texture(self, dictionary, marker_id: int, texel_per_unit: float) -> np.ndarray:
        """(value, alpha) premultiplied float texture of the marker in its white quiet zone, area-filtered to
        about the camera's own scale (so the per-robot warp does not alias)."""
        p = self.p
        bits = dictionary.markerSize + 2
        side = bits * 24
        m = cv2.aruco.generateImageMarker(dictionary, marker_id, side, borderBits=1)
        q = float(p["tag_quiet_zone"])
        total = int(round(side * q))
        off = (total - side) // 2
        img = np.full((total, total), 255, np.uint8)
        img[off:off + side, off:off + side] = m
        n = int(np.clip(round(q * texel_per_unit), 3 * bits, total))
        img = cv2.resize(img, (n, n), interpolation=cv2.INTER_AREA)
        v = float(p["tag_black"]) + (float(p["tag_white"]) - float(p["tag_black"])) * (img.astype(np.float32) / 255)
        return np.dstack([v, np.ones_like(v)])

    def lens(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal (pinhole) camera px (..., 2) -> where the true lens puts them in the image."""
        pts = np.asarray(ideal_px, np.float64)
        flat = pts.reshape(-1, 2)
        if not len(flat):
            return pts.copy()
        rays = np.column_stack([flat, np.ones(len(flat))]) @ self.K_inv.T
        uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(pts.shape)

    # ---- one frame
    def illumination(self, proj_frames, ambient: float) -> np.ndarray:
        """Light on the floor per camera pixel: ambient + projector (frames: list of (weight, uint8 image))."""
        p = self.p
        inten, black = float(p["projector_intensity"]), float(p["projector_black"])
        illum = cv2.addWeighted(self.cover, inten * black, self.cover, 0.0, ambient * float(p["camera_ambient"]))
        if self.single:
            self._add_light(self.views[0], proj_frames, illum, inten, black)
        else:                    # tiled: each frame an image a projector; their light adds on the floor
            for j, view in enumerate(self.views):
                self._add_light(view, [(wgt, imgs[j]) for wgt, imgs in proj_frames], illum, inten, black)
        return illum

    @staticmethod
    def _add_light(view: ProjectorView, proj_frames, illum: np.ndarray, inten: float, black: float) -> None:
        lit = [(wgt, img) for wgt, img in proj_frames if wgt > 0 and img.any()]
        if len(lit) == 1:
            view.from_projector(lit[0][1], illum, lit[0][0] * inten * (1 - black) / 255.0)
        elif lit:                # the exposure's frames summed on the projector's side first: one remap
            total, mix, acc = lit[0][0], lit[0][1], lit[0][0]
            for wgt, img in lit[1:]:
                total += wgt
                mix = cv2.addWeighted(mix, acc / total, img, wgt / total, 0.0)    # uint8, rounded
                acc = total
            view.from_projector(mix, illum, total * inten * (1 - black) / 255.0)

    def draw_robots(self, albedo: np.ndarray, emissive: list, ids, A: np.ndarray, led_rgb) -> None:
        """Paint bodies, panels and tags into the albedo image; collect LED sprites. A: tag->floor per robot."""
        body, panel, led, tag = self._robot_points(A)
        for i in range(len(ids)):
            self._paint_robot(albedo, int(ids[i]), body[i], panel[i], tag[i])
        self._leds(emissive, body, led, led_rgb)

    def robots_albedo(self, emissive: list, ids, A: np.ndarray, led_rgb) -> np.ndarray:
        """The floor's albedo with the robots painted, as draw_robots paints it (read-only: the next frame starts
        from it), from the last frame's: only the robots that moved since are painted again, with every robot whose
        box meets a box painted over (its pose's bytes the same: the same pixels), in place in one kept buffer (a
        fresh 3.7 MB image a frame, its pages faulted in anew, made a render take 40 ms where 17; a copy of the last
        frame's, 0.5 ms). A frame of eight standing robots cost 7.8 ms of copying and painting; the moving ones
        cost it still."""
        body, panel, led, tag = self._robot_points(A)
        ids = [int(r) for r in ids]
        keys = [(r, A[i].tobytes()) for i, r in enumerate(ids)]
        boxes = [self._box(body[i], panel[i], tag[i]) for i in range(len(ids))]
        last = self._painted
        if last is None or [k[0] for k in last[1]] != ids:
            if self._buf is None:
                self._buf = np.empty_like(self.floor_albedo)
            albedo = self._buf
            np.copyto(albedo, self.floor_albedo)
            todo = list(range(len(ids)))
        else:
            albedo, old_keys, old_boxes = last
            redo = {i for i in range(len(ids)) if keys[i] != old_keys[i]}
            if not redo:
                self._leds(emissive, body, led, led_rgb)
                return albedo
            rects = [b for i in redo for b in (old_boxes[i], boxes[i]) if b is not None]
            grew = True
            while grew:          # a standing robot whose box meets a box to paint over is painted again too
                grew = False
                for j in range(len(ids)):
                    if j not in redo and boxes[j] is not None and any(_meets(boxes[j], r) for r in rects):
                        redo.add(j)
                        rects.append(boxes[j])
                        grew = True
            for x0, y0, x1, y1 in rects:
                albedo[y0:y1, x0:x1] = self.floor_albedo[y0:y1, x0:x1]
            todo = sorted(redo)
        for i in todo:
            if boxes[i] is not None:
                self._paint_robot(albedo, ids[i], body[i], panel[i], tag[i])
        self._painted = (albedo, keys, boxes)
        self._leds(emissive, body, led, led_rgb)
        return albedo

    def _robot_points(self, A: np.ndarray):
        """Every robot's body, panel and tag corners and its LED, in camera px through the lens."""
        H = self.g_top[None] @ A                                    # tag units -> ideal px, per robot
        tex_n = next(iter(self.tags.values())).shape[0] if self.tags else 1
        corners = TEX_CORNERS * tex_n - 0.5
        Ht = H @ self.tex_to_tag                                    # texture px -> ideal px, per robot
        pts = np.concatenate([self._proj(H, self.body), self._proj(H, self.panel), self._proj(H, self.led_offset[None]),
                              self._proj(Ht, corners)], axis=1)
        pts = self.lens(pts)                                        # one call: every point through the lens
        nb, npn = len(self.body), len(self.panel)
        return pts[:, :nb], pts[:, nb:nb + npn], pts[:, nb + npn], pts[:, nb + npn + 1:]

    def _box(self, body, panel, tag) -> tuple[int, int, int, int] | None:
        """The pixels _paint_robot can touch (x0, y0, x1, y1), or None when it paints nothing."""
        if not np.all(np.isfinite(body)):
            return None
        pts = np.concatenate([body, panel, tag if np.all(np.isfinite(tag)) else body])
        x0, y0 = np.floor(pts.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 3
        x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), self.w), min(int(y1), self.h)
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def _paint_robot(self, albedo, rid: int, body, panel, tag) -> None:
        if not np.all(np.isfinite(body)):
            return
        p = self.p
        cv2.fillPoly(albedo, [np.round(body * 16).astype(np.int32)], (float(p["body_albedo"]),) * 3, cv2.LINE_8, 4)
        cv2.fillPoly(albedo, [np.round(panel * 16).astype(np.int32)], tuple(float(v) for v in p["panel_bgr"]),
                     cv2.LINE_8, 4)
        tex_n = self.tags[rid].shape[0]
        self._draw_tag(albedo, self.tags[rid], TEX_CORNERS * tex_n - 0.5, tag)

    def _leds(self, emissive: list, body, led, led_rgb) -> None:
        for i in range(len(body)):
            if np.all(np.isfinite(body[i])) and led_rgb[i] is not None:
                emissive.append((led[i], led_rgb[i]))
        self.led_px = float(np.linalg.norm(body[:, 0] - body[:, CIRCLE_POINTS // 2], axis=1).mean()) \
            * self.led_radius / (2 * float(np.abs(self.body[0, 0]))) if len(body) else 1.0

    @staticmethod
    def _proj(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
        q = pts @ H[:, :, :2].transpose(0, 2, 1) + H[:, None, :, 2]
        return q[..., :2] / q[..., 2:3]

    def _draw_tag(self, albedo, tex, src: np.ndarray, c: np.ndarray) -> None:
        """The tag's texture, its corners `src` (texture px) seen at `c` (camera px, through the lens): over a tag
        the lens is a homography too."""
        if not np.all(np.isfinite(c)):
            return
        x0, y0 = np.floor(c.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 2
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.w), min(y1, self.h)
        if x1 <= x0 or y1 <= y0:
            return
        T = cv2.getPerspectiveTransform(src.astype(np.float32), (c - [x0, y0]).astype(np.float32))
        va = cv2.warpPerspective(tex, T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        roi = albedo[y0:y1, x0:x1]
        v, a = cv2.split(va)
        cv2.multiply(roi, cv2.merge([1 - a] * 3), dst=roi)
        cv2.add(roi, cv2.merge([v] * 3), dst=roi)

    def add_leds(self, lit: np.ndarray, emissive: list, gain: float = 1.0) -> None:
        """Each LED: a small bright disc with a soft halo, its colour (linear RGB 0..1) times led_brightness."""
        if not emissive:
            return
        r = max(self.led_px, 0.6)
        k = int(math.ceil(3 * r + 2))
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1].astype(np.float32)
        gain *= float(self.p["led_brightness"])
        for (u, v), rgb in emissive:
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            cu, cv_ = int(round(u)), int(round(v))
            d2 = (xx - (u - cu)) ** 2 + (yy - (v - cv_)) ** 2
            spr = np.clip(1.2 - np.sqrt(d2) / r, 0, 1) ** 0.7 + 0.25 * np.exp(-d2 / (2 * (1.8 * r) ** 2))
            x0, y0, x1, y1 = cu - k, cv_ - k, cu + k + 1, cv_ + k + 1
            sx0, sy0 = max(0, -x0), max(0, -y0)
            x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, self.w), min(y1, self.h)
            if x1c <= x0c or y1c <= y0c:
                continue
            s = spr[sy0:sy0 + (y1c - y0c), sx0:sx0 + (x1c - x0c)]
            bgr = np.array([rgb[2], rgb[1], rgb[0]], np.float32) * gain
            lit[y0c:y1c, x0c:x1c] += s[..., None] * bgr

    def finish(self, lit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Linear image (the camera's pixels, exposure applied) -> bgr8: blur, gamma, noise."""
        p = self.p
        h, w = lit.shape[:2]
        v = lit.reshape(h, -1)           # one channel: cv2's scalar arithmetic then applies to every value
        cv2.sqrt(cv2.max(v, 0.0, dst=v), dst=v)
        enc = cv2.convertScaleAbs(v, alpha=255.0)                        # sqrt-encoded, rounds, saturates at white
        if self.blur_ksize:
            enc = cv2.GaussianBlur(enc.reshape(h, w, 3), (self.blur_ksize, self.blur_ksize),
                                   float(p["blur_sigma_px"])).reshape(h, -1)
        level = cv2.LUT(enc, self.gamma_lut)                            # gamma-encoded, 8 bit
        off = int(rng.integers(0, len(self.noise_pool) - v.size))
        noise = cv2.LUT(level, self.sigma_lut)                          # sigma, 8-bit levels
        cv2.multiply(noise, self.noise_pool[off:off + v.size].reshape(v.shape), dst=noise)
        return cv2.add(level, noise, dtype=cv2.CV_8U).reshape(h, w, 3)  # rounds, saturates

    def render(self, proj_frames, ambient: float, ids, A, led_rgb, rng) -> np.ndarray:
        emissive: list = []
        albedo = self.robots_albedo(emissive, ids, A, led_rgb) if len(ids) else self.floor_albedo
        illum = self.illumination(proj_frames, ambient)
        lit = cv2.multiply(albedo, cv2.cvtColor(illum, cv2.COLOR_GRAY2BGR), dst=self._lit,
                           scale=float(self.p["exposure"]))
        self.add_leds(lit, emissive, float(self.p["exposure"]))
        return self.finish(lit, rng)
