"""The arena's camera: what the C270 sees of the floor, the projected light, the robots, their tags and LEDs.

Rendered in linear light on an ideal pinhole image (a little larger than the sensor), then through the true
lens (distortion, cv2.remap with maps made once), blur, exposure, gamma and sensor noise, to bgr8.
Robots are drawn per robot in small regions (the tag is one small cv2.warpPerspective), so the cost grows
slowly with the number of robots; only the projected light is a whole-image warp.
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


def _circle(cx: float, cy: float, r: float, n: int = CIRCLE_POINTS) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


class CameraRenderer:
    def __init__(self, p: dict, camera: Pinhole, dist: np.ndarray, floor_size, projector_h: np.ndarray,
                 projector_size, robot_type: dict, robot_height_m: float, dictionary, ids, seed: int):
        missing = [k for k in PARAMS if k not in p]
        if missing:
            raise KeyError(f"[arena] config lacks camera-render key(s): {', '.join(missing)}")
        self.p = p
        self.w, self.h = camera.width, camera.height
        self.m1, self.m2, pad = distortion_maps(camera.K, dist, self.w, self.h)
        self.iw, self.ih = self.w + 2 * pad, self.h + 2 * pad
        K = camera.K.copy()
        K[0, 2] += pad
        K[1, 2] += pad
        ideal = Pinhole(K, camera.R, camera.t, self.iw, self.ih)
        self.g_top = ideal.plane_homography(robot_height_m)        # robot tops (tags, panels, LEDs)
        g_floor = ideal.floor_homography()
        self.proj_to_ideal = g_floor @ np.linalg.inv(projector_h)   # projector px -> ideal camera px
        self.proj_size = tuple(int(v) for v in projector_size)
        cover = cv2.warpPerspective(np.full(self.proj_size[::-1], 255, np.uint8), self.proj_to_ideal,
                                    (self.iw, self.ih), flags=cv2.INTER_LINEAR)
        self.cover = cover.astype(np.float32) / 255.0                # where the projector reaches
        self.floor_albedo = self._floor(g_floor, floor_size, seed)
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
        n = self.w * self.h * 3
        self.noise_pool = np.random.default_rng([seed, 71]).standard_normal(n + 65536, dtype=np.float32)

    # ---- fixed textures
    def _floor(self, g_floor, floor_size, seed) -> np.ndarray:
        p = self.p
        img = np.full((self.ih, self.iw, 3), float(p["surround_albedo"]), np.float32)
        fw, fh = floor_size
        corners = apply_h(g_floor, np.array([[0, 0], [fw, 0], [fw, fh], [0, fh]], float))
        mask = np.zeros((self.ih, self.iw), np.uint8)
        cv2.fillPoly(mask, [np.round(corners * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        rng = np.random.default_rng([seed, 73])
        tex = cv2.resize(rng.standard_normal((24, 32)).astype(np.float32), (self.iw, self.ih),
                         interpolation=cv2.INTER_CUBIC)
        floor = float(p["floor_albedo"]) * (1.0 + float(p["floor_texture"]) * tex)
        a = (mask.astype(np.float32) / 255.0)[..., None]
        return img * (1 - a) + floor[..., None] * a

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

    # ---- one frame
    def illumination(self, proj_frames, ambient: float) -> np.ndarray:
        """Light on the floor per ideal pixel: ambient + projector (frames: list of (weight, uint8 image))."""
        p = self.p
        inten, black = float(p["projector_intensity"]), float(p["projector_black"])
        illum = cv2.addWeighted(self.cover, inten * black, self.cover, 0.0, ambient * float(p["camera_ambient"]))
        for wgt, img in proj_frames:
            if wgt <= 0 or not img.any():
                continue
            warped = cv2.warpPerspective(img, self.proj_to_ideal, (self.iw, self.ih), flags=cv2.INTER_LINEAR)
            cv2.scaleAdd(warped.astype(np.float32), wgt * inten * (1 - black) / 255.0, illum, dst=illum)
        return illum

    def draw_robots(self, albedo: np.ndarray, emissive: list, ids, A: np.ndarray, led_rgb) -> None:
        """Paint bodies, panels and tags into the albedo image; collect LED sprites. A: tag->floor per robot."""
        p = self.p
        H = self.g_top[None] @ A                                    # tag units -> ideal px, per robot
        body = self._proj(H, self.body)
        panel = self._proj(H, self.panel)
        led = self._proj(H, self.led_offset[None])[:, 0]
        body_c = (float(p["body_albedo"]),) * 3
        panel_c = tuple(float(v) for v in p["panel_bgr"])
        for i, rid in enumerate(ids):
            if not np.all(np.isfinite(body[i])):
                continue
            cv2.fillPoly(albedo, [np.round(body[i] * 16).astype(np.int32)], body_c, cv2.LINE_8, 4)
            cv2.fillPoly(albedo, [np.round(panel[i] * 16).astype(np.int32)], panel_c, cv2.LINE_8, 4)
            self._draw_tag(albedo, self.tags[int(rid)], H[i] @ self.tex_to_tag)
            if led_rgb[i] is not None:
                emissive.append((led[i], led_rgb[i]))
        self.led_px = float(np.linalg.norm(body[:, 0] - body[:, CIRCLE_POINTS // 2], axis=1).mean()) \
            * self.led_radius / (2 * float(np.abs(self.body[0, 0]))) if len(ids) else 1.0

    @staticmethod
    def _proj(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
        q = np.einsum("nij,pj->npi", H[:, :, :2], pts) + H[:, None, :, 2]
        return q[..., :2] / q[..., 2:3]

    def _draw_tag(self, albedo, tex, Ht) -> None:
        n = tex.shape[0]
        c = apply_h(Ht, np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]]))
        x0, y0 = np.floor(c.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 2
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.iw), min(y1, self.ih)
        if x1 <= x0 or y1 <= y0:
            return
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], float) @ Ht
        va = cv2.warpPerspective(tex, T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        roi = albedo[y0:y1, x0:x1]
        a = va[..., 1:2]
        roi *= 1 - a
        roi += va[..., 0:1]

    def add_leds(self, lit: np.ndarray, emissive: list) -> None:
        """Each LED: a small bright disc with a soft halo, its colour (linear RGB 0..1) times led_brightness."""
        if not emissive:
            return
        r = max(self.led_px, 0.6)
        k = int(math.ceil(3 * r + 2))
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1].astype(np.float32)
        gain = float(self.p["led_brightness"])
        for (u, v), rgb in emissive:
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            cu, cv_ = int(round(u)), int(round(v))
            d2 = (xx - (u - cu)) ** 2 + (yy - (v - cv_)) ** 2
            spr = np.clip(1.2 - np.sqrt(d2) / r, 0, 1) ** 0.7 + 0.25 * np.exp(-d2 / (2 * (1.8 * r) ** 2))
            x0, y0, x1, y1 = cu - k, cv_ - k, cu + k + 1, cv_ + k + 1
            sx0, sy0 = max(0, -x0), max(0, -y0)
            x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, self.iw), min(y1, self.ih)
            if x1c <= x0c or y1c <= y0c:
                continue
            s = spr[sy0:sy0 + (y1c - y0c), sx0:sx0 + (x1c - x0c)]
            bgr = np.array([rgb[2], rgb[1], rgb[0]], np.float32) * gain
            lit[y0c:y1c, x0c:x1c] += s[..., None] * bgr

    def finish(self, lit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Ideal linear image -> the camera's bgr8: lens distortion, blur, exposure, gamma, noise."""
        p = self.p
        img = cv2.remap(lit, self.m1, self.m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        sig = float(p["blur_sigma_px"])
        if sig > 0:
            img = cv2.GaussianBlur(img, (0, 0), sig)
        h, w = img.shape[:2]
        v = img.reshape(h, -1)           # one channel: cv2's scalar arithmetic then applies to every value
        cv2.multiply(v, float(p["exposure"]), dst=v)
        cv2.min(v, 1.0, dst=v)
        cv2.pow(v, 1.0 / float(p["gamma"]), dst=v)                      # gamma-encoded, 0..1
        shot2, read2 = float(p["noise_shot"]) ** 2, float(p["noise_read"]) ** 2
        sigma = cv2.addWeighted(v, 255.0 * shot2, v, 0.0, read2)        # variance, in 8-bit levels^2
        cv2.sqrt(sigma, dst=sigma)
        off = int(rng.integers(0, len(self.noise_pool) - v.size))
        cv2.multiply(sigma, self.noise_pool[off:off + v.size].reshape(v.shape), dst=sigma)
        out = cv2.scaleAdd(v, 255.0, sigma)
        return cv2.convertScaleAbs(out).reshape(h, w, 3)   # rounds, saturates (|x| for the rare x < 0)

    def render(self, proj_frames, ambient: float, ids, A, led_rgb, rng) -> np.ndarray:
        albedo = self.floor_albedo.copy()
        emissive: list = []
        if len(ids):
            self.draw_robots(albedo, emissive, ids, A, led_rgb)
        lit = albedo
        np.multiply(albedo, self.illumination(proj_frames, ambient)[..., None], out=lit)
        self.add_leds(lit, emissive)
        return self.finish(lit, rng)
