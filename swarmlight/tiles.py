"""Tiled arenas (docs/tiles.md): the layout of C x R tiles over the floor, the owner rule of the handoff, and
the renaming that runs an unchanged core as tile k's. Pure data and arithmetic: no service, no I/O.

Tile k = row * C + column, row 0 at y = 0 (the floor frame: metres from its corner, x right, y up). Its cell is
its share of the floor; its field is the cell grown by `overlap_m` on every side it shares with a neighbour:
where its camera sees and its projector lights.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from . import topics

MOSAIC_PX_PER_M = 1000.0      # the mosaic frame: arena millimetres as pixels, what fuse gives and protocol plans in
LAYOUT = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")
DEFAULTS = {"layout": "", "overlap_m": 0.2, "mount_offset_m": 0.02, "mount_yaw_deg": 2.0, "mount_tilt_deg": 3.0,
            "lens_error": 0.03, "calibration": ""}


class TileConfigError(ValueError):
    pass


def parse_layout(layout: str) -> tuple[int, int] | None:
    """"CxR" -> (C, R); "" -> None (one camera and one projector)."""
    if layout is None or str(layout).strip() == "":
        return None
    m = LAYOUT.match(str(layout))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise TileConfigError(f"[tiles] layout = {layout!r}: expected \"CxR\" (columns x rows, each >= 1, e.g. "
                              f"\"2x2\") or \"\" for one camera")
    return int(m.group(1)), int(m.group(2))


def section(cfg: dict) -> dict:
    """[tiles] with its defaults."""
    return {**DEFAULTS, **(cfg.get("tiles") or {})}


def layout_of(cfg: dict) -> tuple[int, int] | None:
    return parse_layout(section(cfg)["layout"])


@dataclass(frozen=True)
class Grid:
    cols: int
    rows: int
    floor_w: float
    floor_h: float
    overlap_m: float

    @property
    def count(self) -> int:
        return self.cols * self.rows

    def check(self, body_radius_m: float) -> "Grid":
        """The grid, or a TileConfigError naming what cannot work."""
        cw, ch = self.floor_w / self.cols, self.floor_h / self.rows
        if self.overlap_m < 0:
            raise TileConfigError(f"[tiles] overlap_m = {self.overlap_m}: negative, neighbouring tiles would leave "
                                  f"a gap of {-self.overlap_m:.3f} m of floor that no camera sees")
        if self.count > 1 and self.overlap_m < 2 * body_radius_m:
            raise TileConfigError(f"[tiles] overlap_m = {self.overlap_m}: under a robot's body "
                                  f"({2 * body_radius_m:.3f} m across): a robot crossing a seam would never be "
                                  f"seen and lit whole by one tile, so it could not be handed over")
        if self.overlap_m >= min(cw if self.cols > 1 else float("inf"), ch if self.rows > 1 else float("inf")):
            raise TileConfigError(f"[tiles] overlap_m = {self.overlap_m}: not less than a cell "
                                  f"({cw:.3f} x {ch:.3f} m): a tile's field would swallow its neighbour's cell")
        return self

    def cell(self, k: int) -> tuple[float, float, float, float]:
        """Tile k's share of the floor (x0, y0, x1, y1), m."""
        if not 0 <= k < self.count:
            raise TileConfigError(f"tile {k}: the layout {self.cols}x{self.rows} has tiles 0..{self.count - 1}")
        c, r = k % self.cols, k // self.cols
        cw, ch = self.floor_w / self.cols, self.floor_h / self.rows
        return c * cw, r * ch, (c + 1) * cw, (r + 1) * ch

    def field(self, k: int) -> tuple[float, float, float, float]:
        """Tile k's cell grown by the overlap towards its neighbours (never past the floor's edge)."""
        x0, y0, x1, y1 = self.cell(k)
        o = self.overlap_m
        return max(x0 - o, 0.0), max(y0 - o, 0.0), min(x1 + o, self.floor_w), min(y1 + o, self.floor_h)

    def tile_at(self, x: float, y: float) -> int:
        """The tile whose cell holds (x, y); a point off the floor counts for the nearest cell."""
        c = min(max(int(x / (self.floor_w / self.cols)), 0), self.cols - 1)
        r = min(max(int(y / (self.floor_h / self.rows)), 0), self.rows - 1)
        return r * self.cols + c

    def in_field(self, k: int, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.field(k)
        return x0 <= x <= x1 and y0 <= y <= y1

    def in_overlap(self, x: float, y: float) -> bool:
        """(x, y) lies in more than one tile's field."""
        return sum(self.in_field(k, x, y) for k in range(self.count)) > 1


def grid_from_config(cfg: dict, floor_w: float, floor_h: float, body_radius_m: float) -> Grid | None:
    """The grid of [tiles] over a floor of floor_w x floor_h m (None: untiled), checked."""
    lay = layout_of(cfg)
    if lay is None:
        return None
    return Grid(lay[0], lay[1], float(floor_w), float(floor_h), float(section(cfg)["overlap_m"])).check(body_radius_m)


def edge_distance(centre, width: int, height: int) -> float:
    """Pixels from a point to the nearest edge of a width x height image (negative outside it): of two cameras'
    views of one tag, the one farther from its image's edge is the better (fuse), and the worst view is said so."""
    x, y = float(centre[0]), float(centre[1])
    return min(x, y, width - 1 - x, height - 1 - y)


def grid_of_fuse(conf: dict) -> Grid | None:
    """The grid fuse's recorded config names (its `fuse` section: layout, overlap_m, floor_m); None where it names
    none (a recording made before fuse kept them)."""
    f = conf.get("fuse") or {}
    lay = parse_layout(f.get("layout") or "")
    if lay is None or not f.get("floor_m"):
        return None
    return Grid(lay[0], lay[1], float(f["floor_m"][0]), float(f["floor_m"][1]), float(f.get("overlap_m", 0.0)))


def hand_over(grid: Grid, owner: int | None, x: float, y: float, free: bool,
              absent: frozenset | set = frozenset()) -> tuple[int, bool]:
    """The owner rule (docs/tiles.md): (owner now, forced). A robot with no owner yet takes the tile whose cell
    holds it. An owner is kept while the robot is in its cell, and while its link is busy (not `free`) and it is
    in the owner's field (the overlap); a free robot out of its owner's cell passes to the cell it is in. Only a
    busy robot that left its owner's field is handed over at once: forced (its exchange is lost and retried).
    ABSENT: tiles whose host died (fuse's `tiles_absent`): a robot they own passes at once (forced if busy) to the
    tile whose cell holds it, or else to the first live tile whose field holds it; none: it stays (unlit)."""
    here = grid.tile_at(x, y)
    live = here if here not in absent else next((j for j in range(grid.count)
                                                 if j not in absent and grid.in_field(j, x, y)), None)
    if owner is None:
        return (here if live is None else live), False
    if owner in absent:
        return (owner, False) if live is None else (live, not free)
    if owner == here:
        return here, False
    target = owner if here in absent and grid.in_field(owner, x, y) else live
    if free or not grid.in_field(owner, x, y):
        return (owner, False) if target is None else (target, not free and target != owner)
    return owner, False


class Join:
    """Each tile's message of a key in (a camera frame's stamp, a projector frame's index); the keys out in order,
    each once every tile not absent has given it or a later one (a tile that skipped a key has nothing of it: fuse
    has no view of it there, the arena's projector was dark). A tile is absent from a stall until it gives a
    message again: `stall()` marks absent every tile that lacks the oldest key waiting, so a dead host holds the
    rest for one stall only, and its robots come back with its first message. `held`: at most this many keys wait
    (a live picture), older ones go out as at a stall. Pure: what goes out depends on the calls' order only."""

    def __init__(self, count: int, held: int | None = None):
        self.count, self.held = int(count), held
        self.pending: dict[int, dict[int, dict]] = {}
        self.latest: list[int | None] = [None] * self.count    # the last key each tile gave
        self.absent: set[int] = set()
        self.done: int | None = None                            # the last key out
        self.partial = 0                                        # keys out without every tile's message
        self.late = 0                                           # messages of a key already out

    def add(self, k: int, key: int, msg: dict) -> list[tuple[int, dict[int, dict]]]:
        """Tile k's message of KEY; returns the keys now out, oldest first, each with its tiles' messages."""
        k, key = int(k), int(key)
        self.absent.discard(k)
        self.latest[k] = key if self.latest[k] is None else max(self.latest[k], key)
        if self.done is not None and key <= self.done:
            self.late += 1
            return []
        self.pending.setdefault(key, {})[k] = msg
        out = self._ready()
        while self.held is not None and len(self.pending) > self.held:
            out += self.stall()
        return out

    def stall(self) -> list[tuple[int, dict[int, dict]]]:
        """Nothing came for a while: the tiles that lack the oldest key waiting are absent; the keys now out."""
        if not self.pending:
            return []
        oldest = min(self.pending)
        self.absent |= {j for j in range(self.count) if self.latest[j] is None or self.latest[j] < oldest}
        return self._ready()

    def ready(self, key: int) -> bool:
        return all(j in self.absent or (self.latest[j] is not None and self.latest[j] >= key)
                   for j in range(self.count))

    @property
    def waiting(self) -> bool:
        return bool(self.pending)

    def _ready(self) -> list[tuple[int, dict[int, dict]]]:
        out = []
        while self.pending and self.ready(key := min(self.pending)):
            got = self.pending.pop(key)
            self.partial += len(got) < self.count
            self.done = key
            out.append((key, got))
        return out


class Retopic:
    """A core run under other topic names: inputs renamed to the core's own before a step, outputs after it.
    How tile k's capture, detect and project run the unchanged cores on `swarm/tile/<k>/...` (docs/tiles.md).
    `rename` maps outside -> inside for inputs and inside -> outside for outputs (one map: a core's input and
    output topics never coincide). Its inputs are logged in lockstep too (`log_inputs`): a tile's host may die and
    come back, and which inputs a service started again took is not in the recording otherwise."""

    log_inputs = True

    def __init__(self, core, rename: dict[str, str], name: str | None = None):
        self.core = core
        self.name = name or core.name
        self.to_inside = {o: i for o, i in rename.items() if i in core.inputs}
        self.to_outside = {i: o for o, i in rename.items() if i in core.outputs}
        outside = {i: o for o, i in self.to_inside.items()}
        self.inputs = tuple(outside.get(t, t) for t in core.inputs)
        self.outputs = tuple(self.to_outside.get(t, t) for t in core.outputs)

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        out = self.core.step(self.to_inside.get(topic, topic), msg)
        return [(self.to_outside.get(t, t), m) for t, m in out]

    @property
    def early(self):
        """The core's early step (real time: detect's LEDs), renamed as `step` is; none where the core has none."""
        first = self.core.early
        return lambda topic, msg: [(self.to_outside.get(t, t), m) for t, m in first(self.to_inside.get(topic, topic),
                                                                                     msg)]

    @property
    def clock(self):
        """The core's clock readings (topic, the inputs they come before), those inputs by their outside names."""
        c = getattr(self.core, "clock", None)
        if c is None:
            return None
        outside = {i: o for o, i in self.to_inside.items()}
        return c[0], tuple(outside.get(t, t) for t in c[1])

    def __getattr__(self, name):          # everything else (counters, initial, shell_fields ...) is the core's
        return getattr(self.core, name)


def tile_rename(k: int, keys: tuple[str, ...], shared: dict[str, str] | None = None) -> dict[str, str]:
    """The rename map of tile k's core: each of KEYS as tile k's stream, plus SHARED (outside -> inside)."""
    return {**{topics.tile(k, key): key for key in keys}, **(shared or {})}


# the cores that read detections read fuse's in a tiled arena (outside -> inside)
FUSED = {topics.FUSE_MARKERS: topics.DETECT_MARKERS}
# each tile's own streams, by the core that runs once a tile
TILE_KEYS = {"capture": (topics.ARENA_FRAME, topics.CAPTURE_FRAME),
             "detect": (topics.CAPTURE_FRAME, topics.DETECT_MARKERS, topics.DETECT_LEDS),
             "project": (topics.PROJECT_FRAME,)}


def instance(service: str, k: int) -> str:
    """Tile k's instance of a service: its name on the bus (liveliness, telemetry, config) and in `up`."""
    return f"{service}-{int(k)}"


def parse_instance(name: str) -> tuple[str, int | None]:
    """"detect-2" -> ("detect", 2); "protocol" -> ("protocol", None)."""
    base, _, k = name.rpartition("-")
    return (base, int(k)) if base and k.isdigit() else (name, None)


def as_tile(core_cls, conf: dict, k: int | None):
    """(core, its config): tile k's instance of a per-tile core (CORE_CLS built from CONF) under tile k's topics,
    its config with the rename and, for a projector, its tile (replay rebuilds it from that); k None: untiled."""
    if k is None:
        return core_cls(conf), conf
    name = core_cls.name
    rename = tile_rename(k, TILE_KEYS[name], FUSED if name == "project" else None)
    conf = {**conf, "rename": rename, **({"tile": int(k)} if name == "project" else {})}
    return Retopic(core_cls(conf), rename, instance(name, k)), conf


def reading_fused(core_cls, conf: dict, cfg: dict):
    """(core, its config): in a tiled arena a core that reads detections reads fuse's; untiled: as they are."""
    if layout_of(cfg) is None:
        return core_cls(conf), conf
    conf = {**conf, "rename": dict(FUSED)}
    return Retopic(core_cls(conf), dict(FUSED)), conf


def mosaic_to_projector(cam_to_proj, cam_to_floor) -> np.ndarray:
    """Mosaic px (floor mm) -> projector px, through the tile's camera: what its project service maps spots by."""
    s = 1.0 / MOSAIC_PX_PER_M
    H = np.asarray(cam_to_proj, float) @ np.linalg.inv(np.asarray(cam_to_floor, float)) @ np.diag([s, s, 1.0])
    return H / H[2, 2]


def lenses(calib: dict) -> list[dict | None]:
    """Each tile camera's lens of a calibration ({camera_matrix, dist_coeffs}, None where it has none): its
    cam_to_floor and cam_to_proj are homographies of pixels undistorted by it (swarmlight/tileloop.py)."""
    n = len(calib["cam_to_floor"])
    Ks, ds = calib.get("camera_matrix") or [None] * n, calib.get("dist_coeffs") or [None] * n
    return [None if K is None else {"camera_matrix": K, "dist_coeffs": d or []} for K, d in zip(Ks, ds)]


def read_calibration(cfg: dict) -> dict:
    """The tiles' calibration ([tiles] calibration: `up` writes it, swarmlight/tileloop.py fits it): each tile's
    cam_to_proj and cam_to_floor homographies and the floor; a missing or broken one is a TileConfigError."""
    import json
    from .config import resolve_path
    path = str(section(cfg).get("calibration") or "")
    if not path:
        raise TileConfigError("[tiles] calibration is not set: `swarmlight up --tiles CxR` fits one and sets it")
    try:
        with open(resolve_path(path)) as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise TileConfigError(f"[tiles] calibration {path}: {e}") from None
    lay = layout_of(cfg)
    n = lay[0] * lay[1] if lay else 0
    for key in ("cam_to_proj", "cam_to_floor"):
        if len(d.get(key) or []) != n:
            raise TileConfigError(f"[tiles] calibration {path}: {key} has {len(d.get(key) or [])} tiles, the layout "
                                  f"{section(cfg)['layout']!r} {n}")
    return d
