"""Which tile's projector shows each robot's bits (docs/tiles.md "The handoff rule"): the protocol's part of a
tiled arena. Its detections are fuse's, in the mosaic frame (swarmlight.tiles.MOSAIC_PX_PER_M); a robot's place
is its panel spot's centre. The owner changes only between exchanges (swarmlight.tiles.hand_over): never while a
packet, its checksum wait or its ACK is under way, nor while an entry planned for it is not yet final, so a link
frame starts and ends on one projector. Every schedule entry then names its tile (`tile`). A tile fuse reports
absent (`tiles_absent`: its host died) owns nobody: its robots pass to a live tile that lights them."""
from __future__ import annotations

from collections import Counter

from swarmlight import tiles


class Owners:
    def __init__(self, config: dict):
        self.layout = tiles.layout_of(config)
        self.overlap_m = float(tiles.section(config)["overlap_m"])
        self.grid: tiles.Grid | None = None
        self.owner: dict[int, int] = {}
        self.planned_until: dict[int, int] = {}     # robot -> the frame after its last planned entry
        self.counters: Counter = Counter()

    @property
    def on(self) -> bool:
        return self.layout is not None

    def update(self, msg: dict, horizon: int, busy) -> None:
        """Each robot of a detections message (mosaic frame) its owner; busy(robot): its link has an exchange."""
        if not self.on:
            return
        if self.grid is None:       # the floor is the mosaic's (the overlap was checked where the tiles were made)
            s = tiles.MOSAIC_PX_PER_M
            self.grid = tiles.Grid(*self.layout, float(msg["width"]) / s, float(msg["height"]) / s, self.overlap_m)
        absent = frozenset(int(k) for k in msg.get("tiles_absent") or ())
        for m in msg.get("markers", []):
            rid = int(m["id"])
            c = (m.get("spot") or {}).get("centre") or m["centre"]
            free = not busy(rid) and self.planned_until.get(rid, -1) <= horizon
            before = self.owner.get(rid)
            now, forced = tiles.hand_over(self.grid, before, c[0] / tiles.MOSAIC_PX_PER_M,
                                          c[1] / tiles.MOSAIC_PX_PER_M, free, absent)
            if before is not None and now != before:
                self.counters["forced_handoffs" if forced else "handoffs"] += 1
            self.owner[rid] = now

    def tag(self, entries: list[dict]) -> list[dict]:
        """The entries, each with its robot's tile (untiled: as they are)."""
        if not self.on:
            return entries
        for e in entries:
            r = int(e["robot"])
            e["tile"] = self.owner.get(r, 0)
            end = int(e["first_frame"]) + len(e["bits"]) * int(e.get("frames_per_bit", 1))
            self.planned_until[r] = max(self.planned_until.get(r, -1), end)
        return entries
