"""A tiled session's own figures (docs/tiles.md, issue 30's "done when"), from its messages and the arena's truth:
how far the fused poses are from the truth (in the overlaps too), robots counted twice, tracks lost in an overlap,
packets sent to robots in an overlap and how many of their commands were acked, commands whose entries went to
two tiles. Pure: messages in, a dict out."""
from __future__ import annotations

import bisect
import math
from collections import defaultdict

from . import topics
from .summary import summarise
from .tiles import Grid, edge_distance, grid_of_fuse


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

    err, err_overlap, twice = [], [], 0
    seen_ever: set[int] = set()
    missed = {True: [0, 0], False: [0, 0]}      # in an overlap or not: [robot-frames, of them unseen]
    for m in (m for t, m in msgs if t == topics.FUSE_MARKERS):
        ids = [x["id"] for x in m["markers"]]
        twice += len(ids) - len(set(ids))
        tr = truth.get(m["stamp_ns"], {})
        for rid in seen_ever & set(tr):         # a camera's miss, for a frame: in an overlap, and elsewhere
            n = missed[grid.in_overlap(tr[rid]["x_m"], tr[rid]["y_m"])]
            n[0] += 1
            n[1] += rid not in ids
        seen_ever |= set(ids)
        for x in m["markers"]:
            r = tr.get(x["id"])
            if r is not None and x.get("pose"):
                e = math.hypot(x["pose"]["x_m"] - r["x_m"], x["pose"]["y_m"] - r["y_m"])
                err.append(e)
                if grid.in_overlap(r["x_m"], r["y_m"]):
                    err_overlap.append(e)
    lost = set()        # a track lost: a robot in an overlap the protocol reported lost (unseen for its while)
    for t, m in msgs:
        if t == topics.PROTOCOL_STATUS:
            tr = truth_at(m["stamp_ns"])
            lost |= {r["robot"] for r in m["robots"] if r.get("lost") and r["robot"] in tr
                     and grid.in_overlap(tr[r["robot"]]["x_m"], tr[r["robot"]]["y_m"])}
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
            "counted_twice": twice, "tracks_lost_in_overlap": len(lost),
            "missed_in_overlap": {"robot_frames": missed[True][0], "unseen": missed[True][1]},
            "missed_elsewhere": {"robot_frames": missed[False][0], "unseen": missed[False][1]},
            "commands_sent_in_overlap": len(sent_in_overlap),
            "commands_sent_in_overlap_acked": len(sent_in_overlap & acked),
            "commands_on_two_tiles": sum(1 for v in tiles_of.values() if len(v) > 1),
            **dict(zip(("spots_shown", "spots_off_their_tile"), spots_off_their_tile(msgs)))}


def outages(msgs: list[tuple[str, dict]]) -> list[dict]:
    """Each stretch of fused frames with a tile absent (its host died, docs/tiles.md): the tiles, its first and last
    stamp and frames; the robots it took out of sight (seen in the frame before it, in none of its frames); how many
    of those the protocol reported lost during it (swarm/protocol/status), were seen again after it, and got a
    command acked after it; the commands acked during it (the rest still served)."""
    fused = [m for t, m in msgs if t == topics.FUSE_MARKERS]
    acked = [(m["stamp_ns"], m["robot"]) for t, m in msgs if t == topics.PROTOCOL_LINK and m["event"] == "acked"]
    ids = [{x["id"] for x in m["markers"]} for m in fused]
    reported = [(m["stamp_ns"], {r["robot"] for r in m["robots"] if r.get("lost")}) for t, m in msgs
                if t == topics.PROTOCOL_STATUS]
    out, i = [], 0
    while i < len(fused):
        if not fused[i].get("tiles_absent"):
            i += 1
            continue
        j = i
        while j < len(fused) and fused[j].get("tiles_absent"):
            j += 1
        t0, t1 = fused[i]["stamp_ns"], fused[j - 1]["stamp_ns"]
        gone = (ids[i - 1] if i else set()) - set().union(*ids[i:j])
        after = set().union(*ids[j:]) if j < len(fused) else set()
        out.append({"tiles": sorted({k for m in fused[i:j] for k in m["tiles_absent"]}), "from_ns": t0, "to_ns": t1,
                    "frames": j - i, "robots_lost": len(gone), "robots_seen_again": len(gone & after),
                    "robots_acked_again": len(gone & {r for s, r in acked if s > t1}),
                    "robots_reported_lost": len(gone & set().union(*(r for s, r in reported if t0 <= s <= t1))),
                    "acked_during": sum(1 for s, _ in acked if t0 <= s <= t1),
                    "robots_acked_during": len({r for s, r in acked if t0 <= s <= t1})})
        i = j
    return out


def session_figures(msgs: list[tuple[str, dict]]) -> dict | None:
    """A tiled session's figures from its recording (`swarmlight inspect --tiles`): the seams' (tile_figures), each
    tile's outages, and the commands acked per robot (the issue's "every robot >= 30 acked"); None: not tiled."""
    conf = next((m.get("config") or {} for t, m in msgs if t == topics.config("fuse")), None)
    grid = grid_of_fuse(conf) if conf is not None else None
    if grid is None:
        return None
    link = summarise(msgs)          # the packets acked per robot, as every session's summary counts them
    acked = {int(r): d["packets_acked"] for r, d in link["robots"].items()}
    decided = link["total"]["packets_acked"] + link["total"]["packets_failed"]
    seen = {x["id"] for t, m in msgs if t == topics.FUSE_MARKERS for x in m["markers"]}
    per = [acked.get(r, 0) for r in sorted(seen)]
    return {"layout": f"{grid.cols}x{grid.rows}", "robots_seen": len(seen),
            "acked_per_robot": {"least": min(per) if per else 0, "median": sorted(per)[len(per) // 2] if per else 0,
                                "robots_30_or_more": sum(a >= 30 for a in per)},
            "acked_of_decided": round(link["total"]["packets_acked"] / decided, 4) if decided else None,
            **tile_figures(msgs, grid), "outages": outages(msgs)}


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
                    worst = (e, x["id"], m["stamp_ns"], edge_distance(x["centre"], w, h))
        errs.sort()
        out.append({"tile": k, "views": len(errs), "median_mm": _q(errs, 0.5), "max_mm": _q(errs, 1.0),
                    "worst": None if worst is None else {"robot": worst[1], "stamp_ns": worst[2],
                                                         "edge_px": round(float(worst[3]), 1)}})
    return out
