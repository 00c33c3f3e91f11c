"""The simulated arena with tiles ([tiles] layout "CxR", docs/tiles.md): C x R cameras and projectors over one floor.

Tile k's camera and projector are each aimed at tile k's field (its cell grown by the overlap), each with its own
mount (offset, yaw, tilt) and lens error (focal length) drawn from `[arena] seed` and tile k, each at the lowest
height that sees / lights its whole field with the margin of the single camera's. Everything else is the single
arena's (services/arena/core.py): one floor, one set of robots and firmware, one truth.
- Light: a panel's light is the sum of every projector's on it; each camera sees the floor lit by every
  projector that reaches it (services/arena/render.py ProjectorView, one a projector).
- Lockstep only (video mode): projector frame i is applied once every projector's frame i is in
  (`swarm/tile/<j>/project/frame`, swarmlight.tiles.Join); camera frame m goes out of every camera
  (`swarm/tile/<c>/arena/frame`), then the truth. A projector that gave no frame i showed nothing (dark).
- A tile host that died: the shell's stall tick (`swarm/arena/stall`, services/arena/stall.py, logged) applies the
  frame waiting without its projector, which is then dark until its frames come again. Its camera's frames still
  go out (the floor is still there): a host that comes back finds them.
"""
from __future__ import annotations

import math

import numpy as np

from swarmlight import tiles, topics
from swarmlight.calibration import aruco_dictionary
from swarmlight.frames import encode_frame
from swarmlight.projector_image import render as render_projector

from .core import CAMERA_TOPIC, FRAME_TOPIC, OVEN_TOPIC, TRUTH_TOPIC, ArenaCore
from .geometry import Pinhole, apply_h, mount_height, tag_to_floor
from .render import CameraRenderer

STALL_TOPIC = topics.ARENA_STALL    # a tick: the shell saw no projector frame for stall_s


class TiledArenaError(ValueError):
    pass


def arena_core(config: dict):
    """The arena's core for CONFIG: tiled when [tiles] layout is set, else the single camera's (unchanged)."""
    return TiledArenaCore(config) if tiles.layout_of(config) else ArenaCore(config)


class TiledArenaCore(ArenaCore):
    log_inputs = True           # when a projector drops out or comes back depends on arrival: replay feeds the log

    def __init__(self, config: dict):
        self.layout = tiles.layout_of(config)
        self.tcfg = tiles.section(config)
        if config.get("realtime"):
            raise TiledArenaError("arena: a tiled arena runs in lockstep only (for now): drop --realtime")
        if str(config.get("projector", {}).get("mode", "video")) != "video":
            raise TiledArenaError("arena: a tiled arena runs in video mode only (for now): projector.mode = video")
        super().__init__(config)
        P = self.grid.count
        self.inputs = tuple(topics.tile(j, FRAME_TOPIC) for j in range(P)) + (OVEN_TOPIC,)
        self.tile_of = {t: j for j, t in enumerate(self.inputs[:-1])}
        self.outputs = tuple(topics.tile(c, CAMERA_TOPIC) for c in range(P)) + (TRUTH_TOPIC,)
        a, rt = self.cfg, self.rt
        hs = [p.floor_homography() for p in self.projectors]
        self.renderers = [CameraRenderer(a, cam, self.dist, (self.floor_w, self.floor_h), hs, self.proj_size, rt,
                                         self.top_m, aruco_dictionary(self.dictionary_name), self.ids, self.seed)
                          for cam in self.cameras]
        self.H_tops = [p.plane_homography(self.top_m) for p in self.projectors]
        self._tile_panel_cache: dict[int, tuple] = {}
        self.join = tiles.Join(P)                               # projector frame index -> projector -> its frame

    # ------------------------------------------------------------------ setup
    def _floor(self, a: dict) -> None:
        C, R = self.layout
        fw, fh = float(a["floor_width_m"]), float(a["floor_height_m"])
        if fw <= 0 or fh <= 0:   # auto: bodies cover floor_fill of the floor, in the mosaic's aspect
            area = max(self.n, 1) * math.pi * self.body_r_m ** 2 / float(a["floor_fill"])
            aspect = C * self.cam_size[0] / (R * self.cam_size[1])
            fw = max(math.sqrt(area * aspect), 8 * self.body_r_m * C)
            fh = fw / aspect
        self.floor_w, self.floor_h = fw, fh
        self.grid = tiles.Grid(C, R, fw, fh, float(self.tcfg["overlap_m"])).check(self.body_r_m)

    def _devices(self, a: dict, cam: dict) -> None:
        super()._devices(a, cam)               # the lens (self.K, self.dist) and a whole-floor pair, unused
        rad, t = math.radians, self.tcfg
        cw, ch = self.cam_size
        pw, ph = self.proj_size
        f = float(a["projector_throw_ratio"]) * pw
        Kp0 = np.array([[f, 0, (pw - 1) / 2], [0, f, (ph - 1) / 2], [0, 0, 1]])
        self.cameras, self.projectors, self.camera_K = [], [], []
        for k in range(self.grid.count):
            x0, y0, x1, y1 = self.grid.field(k)
            corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0],
                                [x0, y0, self.top_m], [x1, y1, self.top_m]], float)
            mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            devs = []
            for which, K0, (w, h), margin in (("camera", self.K, (cw, ch), a["camera_margin"]),
                                              ("projector", Kp0, (pw, ph), a["projector_margin"])):
                rng = np.random.default_rng([self.seed, 30 if which == "camera" else 31, k])
                off = rng.uniform(-1, 1, 2) * float(t["mount_offset_m"])
                yaw, tilt = (rad(float(rng.uniform(-1, 1) * float(t[key]))) for key in ("mount_yaw_deg",
                                                                                         "mount_tilt_deg"))
                K = np.array(K0, float)
                if which == "camera":           # the tile's own lens: its focal length off by lens_error
                    K[0, 0] *= 1 + float(rng.uniform(-1, 1)) * float(t["lens_error"])
                    K[1, 1] = K[0, 0] * self.K[1, 1] / self.K[0, 0]
                hgt = mount_height(K, w, h, mid + off, yaw, tilt, corners, float(margin), f"tile {k}'s {which}")
                devs.append((K, Pinhole.aimed(K, w, h, mid + off, hgt, yaw, tilt)))
            self.camera_K.append(devs[0][0])
            self.cameras.append(devs[0][1])
            self.projectors.append(devs[1][1])

    # ------------------------------------------------------------------ the core interface
    @property
    def waiting(self) -> bool:
        """A projector frame some projector has not given yet (what the shell's stall tick is for)."""
        return self.join.waiting

    def _step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == OVEN_TOPIC:
            return super()._step(topic, msg)
        if topic == STALL_TOPIC:
            self.counters["stalls"] += 1
            return self._frames(self.join.stall())
        j = self.tile_of.get(topic)
        if j is None:
            self.counters["ignored_topic"] += 1
            return []
        late = self.join.late
        out = self._frames(self.join.add(j, self._frame_index(msg), msg))
        self.counters["frames_repeated"] += self.join.late - late
        return out

    def _frames(self, done: list) -> list[tuple[str, dict]]:
        """The projector frames out of the join applied in order; a frame no projector gave: every one dark."""
        P, out = self.grid.count, []
        dark = np.zeros(self.proj_size[::-1], np.uint8)
        for k, got in done:
            while self.next_frame < k:
                self.counters["frames_skipped"] += 1
                out += self._apply(self.next_frame, (dark,) * P, np.zeros(self.n))
            images = tuple(render_projector(got[i]) if i in got else dark for i in range(P))
            self.counters["frames_applied"] += 1
            self.counters["frames_without_a_projector"] += len(got) < P
            out += self._apply(k, images, self.tiles_light(images))
        return out

    # ------------------------------------------------------------------ physics
    def _tile_panel_px(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """As ArenaCore._panel_px, in projector j's pixels."""
        key = (self.x.tobytes(), self.y.tobytes(), self.h.tobytes())
        cached = self._tile_panel_cache.get(j)
        if cached is None or cached[0] != key:
            A = tag_to_floor(self.x, self.y, self.h, self.tag_m)
            floor = self.panel_pts @ A[:, :2, :2].transpose(0, 2, 1) + A[:, None, :2, 2]
            px = apply_h(self.H_tops[j], floor)
            cached = (key, np.rint(px[..., 0]).astype(np.int64), np.rint(px[..., 1]).astype(np.int64))
            self._tile_panel_cache[j] = cached
        return cached[1], cached[2]

    def tiles_light(self, images) -> np.ndarray:
        """Each panel's light (0..1 a projector's white): the sum over every projector's image on it."""
        total = np.zeros(self.n)
        for j, image in enumerate(images):
            if self.n == 0 or not image.any():
                continue
            u, v = self._tile_panel_px(j)
            h, w = image.shape
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            total += np.where(inside, image[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)], 0).mean(axis=1) / 255.0
        return total

    # ------------------------------------------------------------------ outputs
    def render_camera(self, state: dict) -> list:
        """Every camera's frame m (tile c's noise its own draw), then the truth."""
        m, t = state["m"], state["t"]
        leds = [None if c is None else np.asarray(c) / 255.0 for c in state["led"]]
        out = []
        for c, r in enumerate(self.renderers):
            rng = np.random.default_rng([self.seed, 5, m, c])
            image = r.render(state["frames"], state["ambient"], self.ids, state["A"], leds, rng)
            out.append((topics.tile(c, CAMERA_TOPIC), encode_frame(image, t, m, self.camera_encoding,
                                                                    self.camera_quality)))
        return out + [(TRUTH_TOPIC, state["truth"])]

    def render_tile_view(self, camera: int, projector: int, projector_image: np.ndarray) -> np.ndarray:
        """Camera CAMERA's bgr8 image of the bare floor lit by projector PROJECTOR's image alone (the others dark):
        a tile's projector calibration, as render_camera_view is the single camera's."""
        img, rng = self._calibration_view(projector_image)
        dark = np.zeros(self.proj_size[::-1], np.uint8)
        imgs = tuple(img if j == projector else dark for j in range(self.grid.count))
        return self.renderers[camera].render([(1.0, imgs)], self.front.ambient_level(0), [], None, [], rng)

    # ------------------------------------------------------------------ for tests and tools
    def tile_homography(self, j: int) -> np.ndarray:
        """The TRUE floor (m) -> projector j px homography."""
        return self.projectors[j].floor_homography()

    def tile_camera_pixels(self, c: int, world_xyz) -> np.ndarray:
        """Where world points (..., 3) appear in camera c's (distorted) image."""
        import cv2
        pts = np.asarray(world_xyz, float).reshape(-1, 3)
        cam = self.cameras[c]
        rvec, _ = cv2.Rodrigues(cam.R)
        uv, _ = cv2.projectPoints(pts, rvec, cam.t, cam.K, self.dist)
        return uv.reshape(np.shape(world_xyz)[:-1] + (2,))
