"""Fuse's pure core: every tile's detections of a camera frame -> one set of robots in the mosaic frame.

Inputs `swarm/tile/<k>/detect/markers` (camera k's pixels), output `swarm/fuse/markers`: a `detections` message
whose pixels are the mosaic frame's (arena millimetres from the floor's corner: swarmlight.tiles.MOSAIC_PX_PER_M),
so the protocol, the mission and every projector read it as they read one camera's (docs/tiles.md). Each tile's
points are mapped through its camera's floor frame (swarmlight.floor.FloorFrame: `[fuse] tiles[k].homography`,
camera px -> floor m, fitted from reference points as `calibrate arena` fits one camera's, of pixels undistorted by
`tiles[k].camera_matrix` and `dist_coeffs` where the tile has them).

- Counted once: a tag id seen by several cameras is one robot.
- The better view: the camera whose view has the tag's centre farthest from its image's edge (lens and blur are
  worst there, and a tag cut by the edge is not seen at all); the view of the last frame is kept until another is
  better by `view_margin_px`, so a robot standing in the overlap does not flip between two calibrations.
- Its track across the seam: the id is the track; the fused centre moves only by the calibrations' difference.
Lockstep: the fused message of stamp S goes out once every tile's detections of S are in (swarmlight.tiles.Join;
one output an input stamp, as every lockstep core answers); a stamp seen again is answered as before
(swarmlight.lockstep). A tile host that died: the shell's stall tick (`swarm/fuse/stall`, after [fuse] stall_s
without any input, logged) fuses the stamp waiting without it, and it is left out (`tiles_absent`) until its
detections come again; its robots are then not seen, the rest are served. Logged inputs (`log_inputs`): when a
tile drops out or comes back depends on arrival, so replay feeds exactly what the core took.
- A new id is a robot once it is seen in `confirm_frames` frames running: a false decode (a camera's noise read as
  a tag of an id no robot has, seen in one frame at 256 robots) is never a robot, so the protocol never plans for it
  nor reports it lost. An id once confirmed stays so (a robot missed for a frame is not held again).
Each marker gains `tile` (its view) and `views` (how many cameras saw it); `pose` is the arena frame's.
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np

from swarmlight import topics
from swarmlight.floor import FloorFrame
from swarmlight.lockstep import LatestAnswer
from swarmlight.tiles import MOSAIC_PX_PER_M, Join, edge_distance, section as tiles_section

OUTPUT = topics.FUSE_MARKERS
DEFAULTS = {"view_margin_px": 8.0, "stall_s": 2.0, "confirm_frames": 2}


class FuseConfigError(ValueError):
    pass


class FuseCore:
    name = "fuse"
    outputs = (OUTPUT,)
    log_inputs = True

    def __init__(self, config: dict):
        f = {**DEFAULTS, **(config.get("fuse") or {})}
        views = f.get("tiles") or []
        if not views:
            raise FuseConfigError("fuse: [fuse] tiles is empty: one {homography} a tile's camera (docs/tiles.md)")
        try:
            self.H = [np.asarray(v["homography"], float).reshape(3, 3) for v in views]
        except (KeyError, TypeError, ValueError) as e:
            raise FuseConfigError(f"fuse: [fuse] tiles: each needs a 3x3 homography (camera px -> floor m): {e}") \
                from None
        floor = f.get("floor_m") or []
        if len(floor) != 2 or min(float(v) for v in floor) <= 0:
            raise FuseConfigError(f"fuse: [fuse] floor_m = {floor!r}: the floor's [width, height] in m")
        self.frames = [FloorFrame(H, (0.0, 0.0, *map(float, floor)), v.get("camera_matrix"), v.get("dist_coeffs"))
                       for H, v in zip(self.H, views)]
        self.size = (int(round(float(floor[0]) * MOSAIC_PX_PER_M)), int(round(float(floor[1]) * MOSAIC_PX_PER_M)))
        self.margin = float(f["view_margin_px"])
        self.stall_s = float(f["stall_s"])
        self.inputs = tuple(topics.tile(k, topics.DETECT_MARKERS) for k in range(len(self.H)))
        self.index = {t: k for k, t in enumerate(self.inputs)}
        self.join = Join(len(self.H))                     # stamp -> tile -> its detections
        self.view: dict[int, int] = {}                    # robot -> the tile its last pose came from
        self.confirm = max(1, int(f["confirm_frames"]))
        self.running: dict[int, int] = {}                 # an id not yet confirmed -> the frames running it was seen
        self.confirmed: set[int] = set()
        self.latest = LatestAnswer()
        self.counters: Counter = Counter()

    @property
    def waiting(self) -> bool:
        """A stamp some tile has not answered yet (what the shell's stall tick is for)."""
        return self.join.waiting

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == topics.FUSE_STALL:
            return self._out(self.join.stall(), stalled=True)
        k = self.index.get(topic)
        if k is None:
            self.counters["ignored_topic"] += 1
            return []
        stamp = int(msg["stamp_ns"])
        gave = self.join.latest[k]
        if (again := self.latest.again(stamp)) is not None:
            self.join.add(k, stamp, msg)        # a tile back with a stamp answered already: no longer absent
            return again if gave is not None and gave >= stamp else []    # a re-send, not a tile come back
        return self._out(self.join.add(k, stamp, msg))

    def _out(self, done: list, stalled: bool = False) -> list[tuple[str, dict]]:
        if stalled:
            self.counters["stalls"] += 1
        out = []
        for _, by_tile in done:
            self.counters["frames_without_a_tile"] += len(by_tile) < len(self.H)
            out.append((OUTPUT, self.fuse(by_tile)))
        if done:
            self.latest.answered(done[-1][0], out[-1:])
        return out

    def fuse(self, by_tile: dict[int, dict]) -> dict:
        """One detections message of the mosaic frame from each tile's detections of the same camera frame."""
        seen: dict[int, list[tuple[float, int, dict]]] = {}
        for k in sorted(by_tile):
            d = by_tile[k]
            w, h = int(d["width"]), int(d["height"])
            for m in d.get("markers", []):
                seen.setdefault(int(m["id"]), []).append((edge_distance(m["centre"], w, h), k, m))
        markers = []
        self.running = {rid: self.running.get(rid, 0) + 1 for rid in seen if rid not in self.confirmed}
        for rid in sorted(seen):
            if rid not in self.confirmed:
                if self.running[rid] < self.confirm:
                    self.counters["held_unconfirmed"] += 1
                    continue
                self.confirmed.add(rid)
            views = seen[rid]
            best = max(views, key=lambda v: (v[0], -v[1]))
            last = next((v for v in views if v[1] == self.view.get(rid)), None)
            pick = last if last is not None and last[0] >= best[0] - self.margin else best
            if len(views) > 1:
                self.counters["in_overlap"] += 1
            if rid in self.view and pick[1] != self.view[rid]:
                self.counters["view_switches"] += 1
            self.view[rid] = pick[1]
            markers.append(self._mapped(pick[2], pick[1], len(views)))
        first = by_tile[min(by_tile)]
        return {"stamp_ns": int(first["stamp_ns"]), "frame_stamp_ns": int(first.get("frame_stamp_ns",
                                                                                   first["stamp_ns"])),
                "frame_index": int(first.get("frame_index", 0)), "width": self.size[0], "height": self.size[1],
                "dictionary": first.get("dictionary", ""), "markers": markers,
                "tiles_absent": sorted(k for k in range(len(self.H)) if k not in by_tile)}

    def _mapped(self, m: dict, k: int, views: int) -> dict:
        """A marker of camera k's pixels in the mosaic frame's (floor m x MOSAIC_PX_PER_M)."""
        s = MOSAIC_PX_PER_M
        spot, led = m.get("spot"), m.get("led")
        # every point of the marker through the floor frame at once: corners, centre, [spot centre, outline], [LED]
        pts = [np.asarray(m["corners"], float).reshape(-1, 2), np.asarray(m["centre"], float).reshape(1, 2)]
        if spot:
            pts += [np.asarray(spot["centre"], float).reshape(1, 2), np.asarray(spot["outline"], float).reshape(-1, 2)]
        if led and led.get("centre"):
            pts.append(np.asarray(led["centre"], float).reshape(1, 2))
        mapped = iter(np.split(np.round(self.frames[k].to_floor(np.concatenate(pts)) * s, 3),
                               np.cumsum([len(p) for p in pts])[:-1]))
        corners = next(mapped)
        centre = next(mapped)[0]
        top = (corners[0] + corners[1]) / 2
        heading = math.atan2(float(top[1] - centre[1]), float(top[0] - centre[0]))
        out = {"id": int(m["id"]), "corners": corners.tolist(), "centre": centre.tolist(),
               "heading_rad": round(heading, 6),
               "pose": {"x_m": round(float(centre[0]) / s, 6), "y_m": round(float(centre[1]) / s, 6),
                        "heading_rad": round(heading, 6)},
               "tile": k, "views": views}
        if spot:
            c_cam, o_cam = pts[2][0], pts[3]
            c, o = next(mapped)[0], next(mapped)
            scale = float(np.linalg.norm(o - c, axis=1).mean() / max(np.linalg.norm(o_cam - c_cam, axis=1).mean(),
                                                                     1e-9))
            pr = spot.get("panel_radius")
            out["spot"] = {"centre": c.tolist(), "outline": o.tolist(),
                           "panel_radius": None if pr is None else round(float(pr) * scale, 3)}
        if led:
            out["led"] = {**led, **({"centre": next(mapped)[0].tolist()} if led.get("centre") else {})}
        else:
            out["led"] = led
        return out


def core_config(cfg: dict, homographies: list, floor_m, lenses: list | None = None) -> dict:
    """The core's config: [fuse] with each tile camera's floor homography and lens (the shell's calibration:
    swarmlight.tiles.lenses) and the floor."""
    f = {**DEFAULTS, **(cfg.get("fuse") or {})}
    f["tiles"] = [{"homography": np.asarray(H, float).tolist(), **(lens or {})}
                  for H, lens in zip(homographies, lenses or [None] * len(homographies))]
    f["floor_m"] = [float(v) for v in floor_m]
    # the layout, for what shows the tiles from a recording (swarmlight/mosaic.py from_fuse): fuse itself needs none
    t = tiles_section(cfg)
    f["layout"], f["overlap_m"] = str(t["layout"]), float(t["overlap_m"])
    return {"fuse": f}
