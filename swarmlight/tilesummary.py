"""A tiled session's own figures (docs/tiles.md, issue 30's "done when"), from its messages and the arena's truth:
how far the fused poses are from the truth (in the overlaps too), robots counted twice, tracks lost in an overlap,
packets sent to robots in an overlap and how many of their commands were acked, commands whose entries went to
two tiles. Pure: messages in, a dict out."""
from __future__ import annotations

import bisect
import math
from collections import defaultdict

from . import topics
from .tiles import Grid


def _q(a: list[float], p: float) -> float | None:
    return round(a[min(len(a) - 1, int(p * len(a)))] * 1000, 2) if a else None


def spots_off_their_tile(msgs: list[tuple[str, dict]]) -> tuple[int, int]:
    """(spots shown, of them shown by a projector other than the tile their entry named): each robot's light
    from its owner's projector only."""
    tile_of: dict[tuple[int, int], int] = {}
    for t, m in msgs:
        if t == topics.PROTOCOL_SCHEDULE:
            for e in m["entries"]:
                for i in range(len(e["bits"]) * int(e.get("frames_per_bit", 1))):
                    tile_of[(e["robot"], e["first_frame"] + i)] = e.get("tile")
    shown = off = 0
    for t, m in msgs:
        base = topics.untile(t)
        if base != topics.PROJECT_FRAME or base == t:
            continue
        k = int(t[len(topics.TILE_PREFIX):].split("/", 1)[0])
        for s in m["spots"]:
            shown += 1
            off += tile_of.get((s["robot"], m["frame_index"])) != k
    return shown, off


def tile_figures(msgs: list[tuple[str, dict]], grid: Grid) -> dict:
    truth = {m["stamp_ns"]: {r["id"]: r for r in m["robots"]} for t, m in msgs if t == topics.ARENA_TRUTH}
    stamps = sorted(truth)

    def truth_at(s: int) -> dict:
        return truth[stamps[min(bisect.bisect_left(stamps, s), len(stamps) - 1)]] if stamps else {}

    err, err_overlap, twice, lost = [], [], 0, 0
    seen_last: set[int] = set()
    for m in (m for t, m in msgs if t == topics.FUSE_MARKERS):
        ids = [x["id"] for x in m["markers"]]
        twice += len(ids) - len(set(ids))
        tr = truth.get(m["stamp_ns"], {})
        for x in m["markers"]:
            r = tr.get(x["id"])
            if r is not None and x.get("pose"):
                e = math.hypot(x["pose"]["x_m"] - r["x_m"], x["pose"]["y_m"] - r["y_m"])
                err.append(e)
                if grid.in_overlap(r["x_m"], r["y_m"]):
                    err_overlap.append(e)
        lost += sum(1 for rid in seen_last - set(ids) if rid in tr and grid.in_overlap(tr[rid]["x_m"], tr[rid]["y_m"]))
        seen_last = set(ids)
    sent_in_overlap, acked = set(), set()
    for t, m in msgs:
        if t != topics.PROTOCOL_LINK:
            continue
        if m["event"] == "sent":
            r = truth_at(m["stamp_ns"]).get(m["robot"])
            if r is not None and grid.in_overlap(r["x_m"], r["y_m"]):
                sent_in_overlap.add(m["command_id"])
        elif m["event"] == "acked":
            acked.add(m["command_id"])
    tiles_of = defaultdict(set)
    for t, m in msgs:
        if t == topics.PROTOCOL_SCHEDULE:
            for e in m["entries"]:
                tiles_of[e.get("command_id")].add(e.get("tile"))
    err.sort()
    err_overlap.sort()
    return {"pose_err_mm": {"median": _q(err, 0.5), "p95": _q(err, 0.95), "max": _q(err, 1.0)},
            "overlap_pose_err_mm": {"median": _q(err_overlap, 0.5), "max": _q(err_overlap, 1.0)},
            "counted_twice": twice, "tracks_lost_in_overlap": lost,
            "commands_sent_in_overlap": len(sent_in_overlap),
            "commands_sent_in_overlap_acked": len(sent_in_overlap & acked),
            "commands_on_two_tiles": sum(1 for v in tiles_of.values() if len(v) > 1),
            "spots_shown": spots_off_their_tile(msgs)[0], "spots_off_their_tile": spots_off_their_tile(msgs)[1]}


def view_pose_errors(msgs: list[tuple[str, dict]], grid: Grid, to_floor: list) -> list[dict]:
    """Each camera's own view of the robots in an overlap, against the truth (issue 30: "within 5 mm of the truth in
    both cameras' views"): tile k's detections mapped by to_floor[k] (camera px -> floor m, as fuse maps them), the
    tag's centre against the robot's true x, y. Per tile: how many views, the median and the largest error (mm), and
    the worst one's robot, stamp and distance of its tag from its image's edge (px)."""
    truth = {m["stamp_ns"]: {r["id"]: r for r in m["robots"]} for t, m in msgs if t == topics.ARENA_TRUTH}
    out = []
    for k, f in enumerate(to_floor):
        key = topics.tile(k, topics.DETECT_MARKERS)
        errs, worst = [], None
        for m in (m for t, m in msgs if t == key):
            tr = truth.get(m["stamp_ns"], {})
            w, h = int(m["width"]), int(m["height"])
            for x in m["markers"]:
                r = tr.get(x["id"])
                if r is None or not grid.in_overlap(r["x_m"], r["y_m"]):
                    continue
                p = f(x["centre"])
                e = math.hypot(float(p[0]) - r["x_m"], float(p[1]) - r["y_m"])
                errs.append(e)
                if worst is None or e > worst[0]:
                    c = x["centre"]
                    worst = (e, x["id"], m["stamp_ns"], min(c[0], c[1], w - 1 - c[0], h - 1 - c[1]))
        errs.sort()
        out.append({"tile": k, "views": len(errs), "median_mm": _q(errs, 0.5), "max_mm": _q(errs, 1.0),
                    "worst": None if worst is None else {"robot": worst[1], "stamp_ns": worst[2],
                                                         "edge_px": round(float(worst[3]), 1)}})
    return out
