"""The simulated arena: stands in for the projector, the floor, the robots and the camera.

Input `swarm/project/frame` (what the projector showed, one message per refresh, in order) and `swarm/app/oven`
(the base station switching the charging zone on or off, applied from the next projector frame); outputs
`swarm/arena/frame` (camera frames, bgr8, stamped in simulated time) and `swarm/arena/truth` (true poses,
LED colours and every firmware event); the camera frames are JPEG as a C270's in MJPG mode (`[arena] camera_encoding`,
bgr8 for raw). Simulated time: projector frame k covers [k/refresh, (k+1)/refresh);
camera frame m is taken at m/fps, once the projector frames up to that time have been applied (lockstep).
`initial()` gives camera frame 0 and the truth at t = 0, which start the loop.

Pure and deterministic: every random draw comes from generators seeded by `[arena] seed`. The true lens is
`[camera] intrinsics` (embedded by the shell), else the file `[arena] true_lens` or `[camera] calibration`,
read once when the core is built.
"""
from __future__ import annotations

import math
from collections import Counter
from fractions import Fraction

import cv2
import numpy as np

from swarmlight.calibration import CameraCalibration, aruco_dictionary, load_camera_calibration, scaled_intrinsics
from swarmlight.config import core_sections, resolve_path
from swarmlight.frames import encode_frame
from swarmlight.link import slots_per_refresh
from swarmlight.projector_image import packed_values, plane_bits, render as render_projector, render_planes, \
    time_average
from swarmlight import tiles, topics

from . import motion
from .frontend import FrontEnd
from .geometry import Pinhole, apply_h, mount_height, sunflower, tag_to_floor
from .render import CameraRenderer
from .battery import FLAT, Batteries
from .robots import LedMiss, Robots

FRAME_TOPIC = topics.PROJECT_FRAME
CAMERA_TOPIC = topics.ARENA_FRAME
TRUTH_TOPIC = topics.ARENA_TRUTH
OVEN_TOPIC = topics.APP_OVEN
SHUTTER_TOPIC = topics.ARENA_SHUTTER   # real time: the camera takes its frame now (a tick, never on the bus)
PANEL_SAMPLES = 48


def _section(config: dict, name: str) -> dict:
    try:
        return config[name]
    except KeyError:
        raise KeyError(f"arena: config has no [{name}] section") from None


def _get(sec: dict, key: str, where: str):
    try:
        return sec[key]
    except KeyError:
        raise KeyError(f"arena: config [{where}] lacks key {key!r}") from None


class ArenaCore:
    name = "arena"
    inputs = (FRAME_TOPIC, OVEN_TOPIC)
    outputs = (CAMERA_TOPIC, TRUTH_TOPIC)

    def __init__(self, config: dict):
        a = _section(config, "arena")
        proj, cam = _section(config, "projector"), _section(config, "camera")
        self.cfg = a
        self.seed = int(_get(a, "seed", "arena"))
        self.n = int(_get(a, "robots", "arena"))
        rtype = _get(a, "robot_type", "arena")
        try:
            self.rt = _section(config, "robot_types")[rtype]
        except KeyError:
            raise KeyError(f"arena: robot_type {rtype!r} has no [robot_types.{rtype}] section") from None
        self.dictionary_name = str(_get(cam, "dictionary", "camera"))
        dictionary = aruco_dictionary(self.dictionary_name)
        if not 0 <= self.n <= dictionary.bytesList.shape[0]:
            raise ValueError(f"arena: robots = {self.n} needs tag ids 0..{self.n - 1}, but {self.dictionary_name} "
                             f"has {dictionary.bytesList.shape[0]} ids; set camera.dictionary to a larger one")
        self.ids = np.arange(self.n)
        self.refresh = Fraction(float(_get(proj, "refresh_hz", "projector"))).limit_denominator(100000)
        self.fps = Fraction(float(_get(cam, "fps", "camera"))).limit_denominator(100000)
        self.proj_size = (int(_get(proj, "width", "projector")), int(_get(proj, "height", "projector")))
        self.cam_size = (int(_get(cam, "width", "camera")), int(_get(cam, "height", "camera")))
        self.tag_m = float(self.rt["tag_size_m"])
        self.body_r_m = float(self.rt["body_radius"]) * self.tag_m
        self.top_m = float(_get(a, "robot_height_m", "arena"))

        self._floor(a)
        self._devices(a, cam)

        link = config.get("link", {})
        # bit-plane mode: each refresh is `planes` sub-frames, slot i lit by the bit plane_order names, for its
        # exposure (docs/projector.md); video: one slot a refresh
        self.planes = slots_per_refresh(proj)
        self.plane_bits = plane_bits(proj["plane_order"]) if self.planes > 1 else None
        self.plane_exposure_ns = int(round(float(proj.get("plane_exposure_us", 0.0)) * 1e3))
        self.robots = Robots(a, link, self.refresh, self.fps, self.n, np.random.default_rng([self.seed, 2]),
                             planes=self.planes)
        self.front = FrontEnd(a, self.n, np.random.default_rng([self.seed, 3]))
        self.led_miss = LedMiss(a, self.seed)
        self.batteries = Batteries(a, self.n, np.random.default_rng([self.seed, 12]))
        oc = [float(v) for v in _get(a, "oven_centre", "arena")]
        self.oven_xy = np.array([oc[0] * self.floor_w, oc[1] * self.floor_h])
        self.oven_r = float(_get(a, "oven_radius_m", "arena"))
        self.oven_w = float(_get(a, "oven_w", "arena"))
        self.oven_on = bool(_get(a, "oven_on", "arena"))
        rng_place = np.random.default_rng([self.seed, 1])
        keep_out = (*self.oven_xy, self.oven_r) if a.get("oven_clear_start", False) else None
        self.x, self.y, self.h = motion.place(self.n, self.floor_w, self.floor_h, self.body_r_m, rng_place, keep_out)
        self.charged_ns = 0              # the batteries are stepped to this time
        self._set_status()
        self.renderer = CameraRenderer(a, self.camera, self.dist, (self.floor_w, self.floor_h), self.H_floor,
                                       self.proj_size, self.rt, self.top_m, dictionary, self.ids, self.seed)
        self.H_top = self.projector.plane_homography(self.top_m)     # panels (robot tops) -> projector px
        po = np.array(self.rt["panel_offset"], float)
        self.panel_pts = sunflower(PANEL_SAMPLES) * float(self.rt["panel_radius"]) + po
        self._panel_cache = None         # (poses, u, v) of _panel_px
        self.exposure_ns = int(round(float(_get(a, "exposure_time_s", "arena")) * 1e9))
        # the camera's frames as a C270 in MJPG mode gives them (JPEG bytes: the recorded input, so a replay is
        # exact), or raw bgr8
        self.camera_encoding = str(a.get("camera_encoding", "bgr8"))
        self.camera_quality = int(a.get("camera_jpeg_quality", 90))
        self.motion_substeps = int(_get(a, "motion_substeps", "arena"))
        self.next_frame = 0              # the projector frame index expected next
        self.next_camera = 1             # the camera frame to render next (frame 0 comes from initial())
        self.history: list = []          # (t0, t1, image) of recent projector frames, for the exposure
        self.events: list[dict] = []     # firmware events since the last truth message
        self.contacts: set = set()       # pairs of robots whose bodies touched since the last truth message
        self.walls: set = set()          # robots pushed back onto the floor since the last truth message
        self.counters: Counter = Counter()
        self.calib_views = 0
        self.defer_camera = False        # True: _apply returns ("camera_state", state) for render_camera to do
        # real time: camera frames due wait for the shutter (a clock reading the shell gives the core, logged as
        # such), which renders the newest and drops the older, as a camera too slow for its rate drops frames
        self.realtime = bool(config.get("realtime", False))
        self.due: list[dict] = []
        end = float(a.get("duration_s", 0) or 0)     # simulated seconds to run; 0 = for ever
        self.end_ns = int(round(end * 1e9)) if end > 0 else None

    # ------------------------------------------------------------------ setup
    def _floor(self, a: dict) -> None:
        fw, fh = float(a["floor_width_m"]), float(a["floor_height_m"])
        if fw <= 0 or fh <= 0:   # auto: bodies cover floor_fill of the floor, in the camera's aspect
            fill = float(a["floor_fill"])
            area = max(self.n, 1) * math.pi * self.body_r_m ** 2 / fill
            aspect = self.cam_size[0] / self.cam_size[1]
            fw = max(math.sqrt(area * aspect), 8 * self.body_r_m)
            fh = fw / aspect
        self.floor_w, self.floor_h = fw, fh

    def _devices(self, a: dict, cam: dict) -> None:
        if a.get("true_lens"):
            calib = load_camera_calibration(resolve_path(str(a["true_lens"])))
        elif cam.get("intrinsics"):      # camera.calibration, embedded by the shell (no file read here)
            calib = CameraCalibration.from_dict(cam["intrinsics"], "[camera] intrinsics")
        elif cam.get("calibration"):
            calib = load_camera_calibration(resolve_path(str(cam["calibration"])))
        else:
            raise KeyError("arena: no true lens: set [arena] true_lens or [camera] calibration")
        cw, ch = self.cam_size
        self.K = scaled_intrinsics(calib.camera_matrix, calib.image_size, (cw, ch))
        self.dist = np.asarray(calib.dist_coeffs, float)
        top = self.top_m
        corners = np.array([[0, 0, 0], [self.floor_w, 0, 0], [self.floor_w, self.floor_h, 0],
                            [0, self.floor_h, 0], [0, 0, top], [self.floor_w, self.floor_h, top]], float)
        mid = np.array([self.floor_w / 2, self.floor_h / 2])
        rad = math.radians
        cxy = mid + np.array(a["camera_offset_m"], float)
        cyaw, ctilt = rad(float(a["camera_yaw_deg"])), rad(float(a["camera_tilt_deg"]))
        hc = float(a["camera_height_m"])
        if hc <= 0:
            hc = mount_height(self.K, cw, ch, cxy, cyaw, ctilt, corners, float(a["camera_margin"]), "camera")
        self.camera = Pinhole.aimed(self.K, cw, ch, cxy, hc, cyaw, ctilt)
        pw, ph = self.proj_size
        f = float(a["projector_throw_ratio"]) * pw
        Kp = np.array([[f, 0, (pw - 1) / 2], [0, f, (ph - 1) / 2], [0, 0, 1]])
        pxy = mid + np.array(a["projector_offset_m"], float)
        pyaw, ptilt = rad(float(a["projector_yaw_deg"])), rad(float(a["projector_tilt_deg"]))
        hp = mount_height(Kp, pw, ph, pxy, pyaw, ptilt, corners, float(a["projector_margin"]), "projector")
        self.projector = Pinhole.aimed(Kp, pw, ph, pxy, hp, pyaw, ptilt)
        self.H_floor = self.projector.floor_homography()     # the TRUE homography floor (m) -> projector px

    # ------------------------------------------------------------------ time
    def frame_start_ns(self, k: int) -> int:
        return -((-k * 10 ** 9 * self.refresh.denominator) // self.refresh.numerator)

    def camera_time_ns(self, m: int) -> int:
        return -((-m * 10 ** 9 * self.fps.denominator) // self.fps.numerator)

    # ------------------------------------------------------------------ the core interface
    def initial(self) -> list[tuple[str, dict]]:
        """Camera frame 0 and the truth at t = 0: the first outputs, which start the lockstep loop."""
        return self._camera_outputs(0)

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == SHUTTER_TOPIC:
            return self.shutter()
        if self.realtime:
            out = []
            for t, m in self._step(topic, msg):
                (self.due.append(m) if t == "camera_state" else out.append((t, m)))
            return out
        return self._step(topic, msg)

    def shutter(self) -> list[tuple[str, dict]]:
        """Real time: the newest camera frame due is rendered; the older ones were not taken in time (dropped and
        counted), their truth still published."""
        due, self.due = self.due, []
        out = []
        for state in due[:-1]:
            self.counters["camera_dropped"] += 1
            out.append((TRUTH_TOPIC, state["truth"]))
        if due:
            self.counters["camera_frames"] += 1
            out += self.render_camera(due[-1])
        return out

    def _step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == OVEN_TOPIC:
            self.oven_on = bool(msg["on"])
            self.counters["oven_switched"] += 1
            return []
        if topic != FRAME_TOPIC:
            self.counters["ignored_topic"] += 1
            return []
        k = self._frame_index(msg)
        if k < self.next_frame:
            self.counters["frames_repeated"] += 1
            return []
        out: list = []
        if k > self.next_frame:      # frames never received: the projector showed nothing (dark)
            self.counters["frames_skipped"] += k - self.next_frame
            dark = np.zeros(self.proj_size[::-1] + ((3,) if self.planes > 1 else ()), np.uint8)
            while self.next_frame < k:
                out += self._apply(self.next_frame, dark)
        self.counters["frames_applied"] += 1
        out += self._apply(k, render_planes(msg) if self.planes > 1 else render_projector(msg))
        return out

    def _frame_index(self, msg: dict) -> int:
        """A projector frame's index, once it is known to be of [projector]'s size."""
        k = int(msg["frame_index"])
        if (int(msg["width"]), int(msg["height"])) != self.proj_size:
            raise ValueError(f"arena: projector_frame {k} is {msg['width']}x{msg['height']}, but [projector] "
                             f"width x height is {self.proj_size[0]}x{self.proj_size[1]}")
        return k

    def show(self, image: np.ndarray, light: np.ndarray | None = None) -> list[tuple[str, dict]]:
        """The projector's light for the next frame, as an image (uint8 HxW, the projector's size; bit-plane mode:
        HxWx3 RGB, its pixels packed slots) rather than a message: what `swarmlight emulate` grabbed from the real
        window. light: panel_light(image) (plane_light in bit-plane mode), when the caller has it already (the
        emulator's judge reads it first). Returns the camera frames and truth due."""
        if image.shape[:2] != self.proj_size[::-1] or (image.ndim == 3) != (self.planes > 1):
            raise ValueError(f"arena: projector image is {image.shape[1]}x{image.shape[0]}"
                             f"{' RGB' if image.ndim == 3 else ''}, expected {self.proj_size[0]}x{self.proj_size[1]}"
                             f"{' RGB (bit-plane mode)' if self.planes > 1 else ''}")
        self.counters["frames_applied"] += 1
        return self._apply(self.next_frame, image, light)

    def render_camera_view(self, projector_image: np.ndarray) -> np.ndarray:
        """The camera's bgr8 image of the bare floor (no robots) lit by one projector image (uint8 HxW,
        the projector's size) plus ambient light, with the lens, blur, exposure and noise of every frame.
        For the calibration of the system; each call draws fresh noise (seeded by the call count)."""
        img, rng = self._calibration_view(projector_image)
        return self.renderer.render([(1.0, img)], self.front.ambient_level(0), [], None, [], rng)

    def _calibration_view(self, projector_image: np.ndarray) -> tuple[np.ndarray, np.random.Generator]:
        """A calibration view's projector image, grey uint8 of [projector]'s size (a ValueError naming both sizes
        where it is not), and the call's own noise (seeded by the count of calibration views)."""
        img = np.asarray(projector_image)
        if img.ndim == 3:
            img = img.mean(axis=2)
        if img.shape != self.proj_size[::-1]:
            raise ValueError(f"arena: projector image is {img.shape[1]}x{img.shape[0]}, expected "
                             f"{self.proj_size[0]}x{self.proj_size[1]}")
        self.calib_views += 1
        return img.astype(np.uint8), np.random.default_rng([self.seed, 7, self.calib_views])

    # ------------------------------------------------------------------ physics
    def _panel_px(self) -> tuple[np.ndarray, np.ndarray]:
        """The projector pixels (u, v: (n, samples) ints) panel_light reads on each robot's panel disc; kept while
        no robot moves (panel_boxes and panel_light read them every refresh, 0.3 ms each computed)."""
        key = (self.x.tobytes(), self.y.tobytes(), self.h.tobytes())
        if self._panel_cache is None or self._panel_cache[0] != key:
            A = tag_to_floor(self.x, self.y, self.h, self.tag_m)
            floor = self.panel_pts @ A[:, :2, :2].transpose(0, 2, 1) + A[:, None, :2, 2]
            px = apply_h(self.H_top, floor)
            self._panel_cache = (key, np.rint(px[..., 0]).astype(np.int64), np.rint(px[..., 1]).astype(np.int64))
        return self._panel_cache[1], self._panel_cache[2]

    def panel_boxes(self) -> list[tuple[int, int, int, int]]:
        """Each robot's (x0, y0, x1, y1), ends exclusive, in projector px: every pixel panel_light reads now,
        clipped to the projector's image (robots whose panel is off it: none)."""
        if self.n == 0:
            return []
        u, v = self._panel_px()
        w, h = self.proj_size
        boxes = []
        for x0, y0, x1, y1 in zip(u.min(axis=1), v.min(axis=1), u.max(axis=1) + 1, v.max(axis=1) + 1):
            x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h)
            if x1 > x0 and y1 > y0:
                boxes.append((x0, y0, x1, y1))
        return boxes

    def light_seen_by_camera(self) -> bool:
        """The next projector frame (show's) lies in a camera exposure: its whole image reaches a camera frame.
        Otherwise only the panels' light (panel_boxes) does anything: `swarmlight emulate` grabs that alone."""
        f0, f1 = self.frame_start_ns(self.next_frame), self.frame_start_ns(self.next_frame + 1)
        return any(self._exposed(f0, f1, self.camera_time_ns(m)) > 0 for m in (self.next_camera, self.next_camera + 1))

    def _exposed(self, f0: int, f1: int, t: int) -> float:
        """The fraction of camera frame t's exposure (the exposure_ns before t) that projector frame [f0, f1) lit."""
        ov = min(f1, t) - max(f0, t - self.exposure_ns)
        return ov / self.exposure_ns if ov > 0 and self.exposure_ns > 0 else 0.0

    def panel_light(self, image: np.ndarray) -> np.ndarray:
        """Mean projector level (0..1) over each robot's panel disc, the panel at the robots' top plane."""
        if self.n == 0:
            return np.zeros(0)
        u, v = self._panel_px()
        h, w = image.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        vals = np.where(inside, image[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)], 0)
        return vals.mean(axis=1) / 255.0

    def plane_light(self, image: np.ndarray) -> np.ndarray:
        """Bit-plane mode: the mean level (0..1) of each slot of the refresh over each robot's panel disc (n, planes),
        from the packed RGB image."""
        if self.n == 0:
            return np.zeros((0, self.planes))
        u, v = self._panel_px()
        h, w = image.shape[:2]
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        vals = np.where(inside, packed_values(image[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)]), 0)
        return ((vals[..., None] >> np.asarray(self.plane_bits)) & 1).mean(axis=1)

    def slot_start_ns(self, k: int, i: int) -> int:
        """Bit-plane mode: the first ns of slot i of refresh k (slot k x planes + i, as LinkTiming counts it)."""
        s = k * self.planes + i
        return -((-s * 10 ** 9 * self.refresh.denominator) // (self.refresh.numerator * self.planes))

    def _front_run(self, k: int, image: np.ndarray, light: np.ndarray | None):
        t0, t1 = self.frame_start_ns(k), self.frame_start_ns(k + 1)
        if self.planes == 1:
            return self.front.run(t0, t1, self.panel_light(image) if light is None else light)
        slots = [self.slot_start_ns(k, i) for i in range(self.planes + 1)]
        return self.front.run_slots(t0, slots, self.plane_exposure_ns, self.plane_light(image) if light is None
                                    else light)

    def camera_image(self, k: int, image: np.ndarray, t: int) -> tuple[float, np.ndarray]:
        """Bit-plane mode: (weight, grey uint8 image) of refresh k as camera frame t's exposure sees it: each plane
        weighted by the part of its exposure inside the camera's."""
        weights = {}
        for i, bit in enumerate(self.plane_bits):
            a = self.slot_start_ns(k, i)
            weights[bit] = self._exposed(a, a + self.plane_exposure_ns, t)
        total = sum(weights.values())
        if total <= 0:
            return 0.0, image[:, :, 0]
        grey = time_average(image, {b: w / total for b, w in weights.items()})
        return total, np.clip(np.rint(grey * 255.0), 0, 255).astype(np.uint8)

    def _apply(self, k: int, image: np.ndarray, light: np.ndarray | None = None) -> list:
        t0, t1 = self.frame_start_ns(k), self.frame_start_ns(k + 1)
        grid, comp, before = self._front_run(k, image, light)
        subs = max(1, self.motion_substeps)
        edges = [t0 + (t1 - t0) * i // subs for i in range(subs + 1)]
        dt = self.front.dt_ns
        j0 = int(grid[0]) // dt if len(grid) else 0
        levels, prev = comp.astype(np.int8).tolist(), before.astype(np.int8).tolist()
        steady = (np.all(comp == before[:, None], axis=1)).tolist()
        changes = [np.flatnonzero(c[1:] != c[:-1]) + 1 for c in comp] if comp.shape[1] else None
        for a, b in zip(edges[:-1], edges[1:]):
            self.events += self.robots.poll(b, j0, dt, levels, prev, steady, changes, t1 if a == t0 else None)
            vl, vr = self.robots.wheel_speeds((a + b) // 2)
            if np.any(vl != 0) or np.any(vr != 0):
                self.x, self.y, self.h = motion.drive(self.x, self.y, self.h, vl, vr, self.robots.wheel_base,
                                                      (b - a) * 1e-9)
                self.contacts |= motion.touching(self.x, self.y, self.body_r_m)
                self.x, self.y = motion.separate(self.x, self.y, self.body_r_m)
                self.walls |= motion.outside(self.x, self.y, self.floor_w, self.floor_h, self.body_r_m)
                self.x, self.y = motion.keep_inside(self.x, self.y, self.floor_w, self.floor_h, self.body_r_m)
        self.history.append((t0, t1, image) if self.planes == 1 else (t0, t1, (k, image)))
        while self.history and self.history[0][1] <= t1 - self.exposure_ns - (t1 - t0):
            self.history.pop(0)
        self.next_frame = k + 1
        out = []
        while self.camera_time_ns(self.next_camera) <= t1 and (
                self.end_ns is None or self.camera_time_ns(self.next_camera) <= self.end_ns):
            out += [("camera_state", self.camera_state(self.next_camera))] if self.defer_camera or self.realtime else \
                self._camera_outputs(self.next_camera)
            self.next_camera += 1
        return out

    def panels_xy(self) -> np.ndarray:
        """Each panel's centre on the floor (m), (n, 2)."""
        A = tag_to_floor(self.x, self.y, self.h, self.tag_m)
        po = np.array(self.rt["panel_offset"], float)
        return A[:, :2, :2] @ po + A[:, :2, 2]

    def under_oven(self) -> np.ndarray:
        return np.hypot(*(self.panels_xy() - self.oven_xy).T) <= self.oven_r if self.n else np.zeros(0, bool)

    def _charge(self, t: int, wheels: np.ndarray, led: list) -> None:
        """The batteries over the camera period up to t (the last camera frame's time): the load now (wheel
        speeds, LED colours), the light on each panel (the projector's after its rise time, ambient, the oven's),
        then each robot's status and power."""
        dt = t - self.charged_ns
        self.charged_ns = t
        if self.n == 0 or dt <= 0:
            return
        b = self.batteries
        light = self.front.projector_light(self.front.light) + self.front.ambient(np.array([t]))[:, 0]
        oven = np.where(self.under_oven(), self.oven_w, 0.0) if self.oven_on else 0.0
        b.step(dt * 1e-9, b.load(wheels, led), b.panel_power(light, oven))
        self._set_status()

    def _set_status(self) -> None:
        self.robots.power(self.batteries.status(), self.batteries.voltage())

    # ------------------------------------------------------------------ outputs
    def _camera_outputs(self, m: int) -> list:
        return self.render_camera(self.camera_state(m))

    def camera_state(self, m: int) -> dict:
        """What camera frame m shows, taken now (cheap): the projector frames in its exposure, the robots' poses
        and LEDs, the truth due with it. render_camera(state) makes the frame from it later, in another thread if
        need be (`swarmlight emulate` renders while the physics goes on)."""
        t = self.camera_time_ns(m)
        e0 = t - self.exposure_ns
        frames = []
        for f0, f1, img in self.history:        # projector frames weighted by their overlap with the exposure
            w = self._exposed(f0, f1, t)
            if w > 0:
                frames.append((w, img) if self.planes == 1 else self.camera_image(*img, t))
        led = self.robots.led_rgb(e0, t)
        if self.led_miss.p > 0:
            led = self.led_miss.apply(m, led, [fw.led((e0 + t) // 2) for fw in self.robots.fw])
        A = tag_to_floor(self.x, self.y, self.h, self.tag_m)
        wheels = self.robots.wheels(t)
        moving = np.any(wheels != 0, axis=1)
        true_led = self.robots.led_now(t)
        self._charge(t, wheels, true_led)
        b = self.batteries
        volts, status, charging = b.voltage(), b.status(), b.charging()
        robots = [{"id": int(i), "x_m": float(self.x[i]), "y_m": float(self.y[i]), "heading_rad": float(self.h[i]),
                   "led_rgb": None if true_led[i] is None else list(true_led[i]), "moving": bool(moving[i]),
                   "battery_v": round(float(volts[i]), 4), "soc": round(float(b.soc[i]), 5),
                   "charging": bool(charging[i]), "flat": status[i] == FLAT, "battery_status": status[i],
                   "power_w": round(float(b.load_w[i]), 5), "charge_w": round(float(b.charge_w[i]), 5)}
                  for i in range(self.n)]
        oven = {"on": self.oven_on, "x_m": float(self.oven_xy[0]), "y_m": float(self.oven_xy[1]),
                "radius_m": self.oven_r}
        truth = {"stamp_ns": t, "sim_time_ns": t, "robots": robots, "events": self.events,
                 "floor_m": [self.floor_w, self.floor_h], "body_radius_m": self.body_r_m,
                 "collisions": sorted(map(list, self.contacts)),
                 "off_floor": sorted(self.walls), "oven": oven}
        self.events, self.contacts, self.walls = [], set(), set()
        return {"m": m, "t": t, "frames": frames, "led": led, "A": A, "ambient": self.front.ambient_level(t),
                "truth": truth}

    def render_camera(self, state: dict) -> list:
        """Camera frame and truth messages of a camera_state (the expensive part: the render)."""
        m, t = state["m"], state["t"]
        rng = np.random.default_rng([self.seed, 5, m])
        image = self.renderer.render(state["frames"], state["ambient"], self.ids, state["A"],
                                     [None if c is None else np.asarray(c) / 255.0 for c in state["led"]], rng)
        frame = encode_frame(image, t, m, self.camera_encoding, self.camera_quality)
        return [(CAMERA_TOPIC, frame), (TRUTH_TOPIC, state["truth"])]

    # ------------------------------------------------------------------ for tests and tools
    def truth_homography(self) -> np.ndarray:
        """The TRUE floor (m) -> projector px homography (what calibration must recover, up to the floor frame)."""
        return self.H_floor.copy()

    def camera_pixels(self, world_xyz) -> np.ndarray:
        """Where world points (..., 3) appear in the camera's (distorted) image: the true camera model."""
        pts = np.asarray(world_xyz, float).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.camera.R)
        uv, _ = cv2.projectPoints(pts, rvec, self.camera.t, self.K, self.dist)
        return uv.reshape(np.shape(world_xyz)[:-1] + (2,))

    def tag_corners_world(self, robot: int) -> np.ndarray:
        """The 4 true corners (ArUco order) of a robot's tag, world xyz (m) on the robots' top plane."""
        A = tag_to_floor(self.x[robot:robot + 1], self.y[robot:robot + 1], self.h[robot:robot + 1], self.tag_m)[0]
        c = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
        xy = c @ A[:2, :2].T + A[:2, 2]
        return np.column_stack([xy, np.full(4, self.top_m)])

    def panel_outline_px(self, robot: int, n: int = 24) -> np.ndarray:
        """Robot `robot`'s true panel disc outline in projector px (for tests: a spot exactly on the panel)."""
        A = tag_to_floor(self.x[robot:robot + 1], self.y[robot:robot + 1], self.h[robot:robot + 1], self.tag_m)[0]
        a = np.linspace(0, 2 * math.pi, n, endpoint=False)
        r = float(self.rt["panel_radius"])
        po = np.array(self.rt["panel_offset"], float)
        pts = np.stack([po[0] + r * np.cos(a), po[1] + r * np.sin(a)], axis=1)
        floor = pts @ A[:2, :2].T + A[:2, 2]
        return apply_h(self.H_top, floor)


def core_config(cfg: dict, robots: int | None = None, seed: int | None = None, realtime: bool = False) -> dict:
    """The core's config from the whole configuration (the camera calibration embedded) and the shell's options:
    --robots and --seed over [arena], --realtime."""
    conf = core_sections(cfg, ("arena", "projector", "camera", "robot_types", "link") +
                         (("tiles",) if tiles.layout_of(cfg) else ()))      # [tiles] only where it changes anything
    conf["arena"] = dict(conf["arena"])
    if robots is not None:
        conf["arena"]["robots"] = robots
    if seed is not None:
        conf["arena"]["seed"] = seed
    if realtime:
        conf["realtime"] = True      # recorded with the config: a checked replay drives the core as live
    return conf
