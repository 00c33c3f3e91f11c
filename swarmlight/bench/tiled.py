"""Tiled detect section (issue 30: "each tile's detect within its camera period, one core a tile"): the scene
`up --sim --tiles CxR --robots N` runs (swarmlight/scenes.py tiled_scene_for), each tile's camera frames of it as
the tiled arena renders them (services/arena/tiled.py: its own mount and lens), the robots moving between frames as
the detection section's scene moves them. Each tile's own DetectCore (as on its own host; tracking as configured)
times its frames (DetectCore.detections: the whole stage, as the detect service runs it), pinned to one core
(os.sched_setaffinity), against the camera period (1000 / camera.fps). Beside each tile's figures: that core's load
and steal over its frames from /proc/stat (a shared machine's other work shows there), the tags whole in its view
and the ones found (within a cell of the truth: detection.score). The tiles are timed one after another on the same
core: each tile's figure is what one core a tile gives it.
"""
from __future__ import annotations

import os
import statistics

import numpy as np

from services.arena import motion
from services.arena.geometry import tag_to_floor
from services.arena.tiled import TiledArenaCore
from services.detect.core import DetectCore, core_config as detect_cc
from swarmlight import config as configmod, scenes
from swarmlight.calibration import embed_camera_calibration

from .common import Clock
from .detection import score


def cpu_times(core: int) -> tuple[int, int, int]:
    """(total, idle + iowait, steal) jiffies of CPU `core` from /proc/stat; zeros where there is none."""
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(f"cpu{core} "):
                    v = [int(x) for x in line.split()[1:]]
                    return sum(v[:8]), v[3] + v[4], v[7]
    except OSError:
        pass
    return 0, 0, 0


def load_between(a: tuple[int, int, int], b: tuple[int, int, int]) -> dict:
    """The core's busy and stolen fractions between two cpu_times readings (None where /proc/stat gave none)."""
    total = b[0] - a[0]
    if total <= 0:
        return {"load": None, "steal": None}
    return {"load": round(1 - (b[1] - a[1]) / total, 3), "steal": round((b[2] - a[2]) / total, 3)}


def scene_config(robots: int, layout: str, seed: int, sets: list[str] | None = None) -> dict:
    count = int(layout.lower().split("x")[0]) * int(layout.lower().split("x")[1])
    path, scene_sets = scenes.tiled_scene_for(robots, count)
    return embed_camera_calibration(configmod.load(path, [*scene_sets, f'tiles.layout="{layout}"',
                                                          f"arena.robots={robots}", f"arena.seed={seed}",
                                                          *(sets or [])]))


def frames(arena: TiledArenaCore, count: int, seed: int):
    """count rounds of (every tile's bgr8 frame, every tile's true corners (n, 4, 2) in its pixels); the robots
    drive on between rounds (each its own speed up to 0.12 tag sides a frame, three in ten standing still)."""
    rng = np.random.default_rng([seed, 99])
    speed = rng.uniform(0, 0.12 * arena.tag_m, arena.n) * (rng.random(arena.n) < 0.7)
    turn = rng.uniform(-0.04, 0.04, arena.n)
    for k in range(count):
        if k:
            x, y = motion.separate(arena.x + speed * np.cos(arena.h), arena.y + speed * np.sin(arena.h),
                                   arena.body_r_m)
            arena.x, arena.y = motion.keep_inside(x, y, arena.floor_w, arena.floor_h, arena.body_r_m)
            arena.h = arena.h + turn
        A = tag_to_floor(arena.x, arena.y, arena.h, arena.tag_m)
        amb = arena.front.ambient_level(int(k * 33e6))
        world = np.array([arena.tag_corners_world(i) for i in range(arena.n)])
        out = []
        for c, r in enumerate(arena.renderers):
            img = r.render([], amb, arena.ids, A, [None] * arena.n, np.random.default_rng([seed, 5, k, c]))
            out.append((img, arena.tile_camera_pixels(c, world)))
        yield out


def run(robots: int = 1024, layout: str = "2x2", count: int = 30, seed: int = 5, core: int | None = None,
        sets: list[str] | None = None) -> dict:
    cfg = scene_config(robots, layout, seed, sets)
    arena = TiledArenaCore(cfg)
    period_ms = 1000.0 / float(cfg["camera"]["fps"])
    core = sorted(os.sched_getaffinity(0))[-1] if core is None else core
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    n_tiles = arena.grid.count
    dets = [DetectCore(detect_cc(cfg)) for _ in range(n_tiles)]
    per = [{"cpu_ms": [], "wall_ms": [], "in_view": [], "found": [], "false": 0, "stat": []} for _ in range(n_tiles)]
    w, h = arena.cam_size
    try:
        for k, views in enumerate(frames(arena, count, seed)):
            stamp = int(round((k + 1) * 1e9 / float(cfg["camera"]["fps"])))
            for t, (img, truth) in enumerate(views):
                a = cpu_times(core)
                with Clock() as c:         # the whole stage: tags, poses, LED colours, spots, the message
                    markers = dets[t].detections(img, stamp, k)["markers"]
                ids = np.array([m["id"] for m in markers], int)
                corners = np.array([m["corners"] for m in markers], float).reshape(-1, 4, 2)
                p = per[t]
                p["stat"].append((a, cpu_times(core)))
                whole = ((truth[..., 0] >= 0) & (truth[..., 0] < w) & (truth[..., 1] >= 0)
                         & (truth[..., 1] < h)).all(axis=1)
                kept = [i for i, x in enumerate(np.asarray(ids).tolist()) if 0 <= x < arena.n and whole[x]]
                fo, fa = score(np.asarray(ids)[kept], np.asarray(corners).reshape(-1, 4, 2)[kept], truth)
                p["false"] += fa
                if k:            # the first frame is a whole search from nothing: figures of the steady state
                    p["cpu_ms"].append(c.cpu_ms)
                    p["wall_ms"].append(c.wall_ms)
                p["in_view"].append(int(whole.sum()))
                p["found"].append(fo)
    finally:
        os.sched_setaffinity(0, before)
    rows = []
    for t, p in enumerate(per):
        cpu = sorted(p["cpu_ms"])
        # the core over the tile's steady frames, first to last (a jiffy is 10 ms: one frame's own reading is often 0)
        stat = p["stat"][1:] or p["stat"]
        rows.append({"tile": t, "tags_in_view": round(statistics.mean(p["in_view"]), 1),
                     "found_rate": round(sum(p["found"]) / max(sum(p["in_view"]), 1), 4), "false": p["false"],
                     "cpu_ms": {"median": round(statistics.median(cpu), 2),
                                "p95": round(cpu[min(len(cpu) - 1, int(0.95 * len(cpu)))], 2),
                                "max": round(cpu[-1], 2)} if cpu else None,
                     "wall_ms_median": round(statistics.median(p["wall_ms"]), 2) if p["wall_ms"] else None,
                     "frames_over_period": sum(1 for x in cpu if x > period_ms),
                     **load_between(stat[0][0], stat[-1][1])})
    return {"robots": robots, "layout": layout, "camera": [w, h], "fps": float(cfg["camera"]["fps"]),
            "period_ms": round(period_ms, 3), "dictionary": cfg["camera"]["dictionary"], "frames": count,
            "core": core, "tracking": bool(dets[0].tracking), "tiles": rows}


def print_table(res: dict) -> None:
    print(f"\nTiled detect: {res['robots']} robots over {res['layout']}, {res['camera'][0]}x{res['camera'][1]} a "
          f"camera, {res['dictionary']}, {res['frames']} frames, camera period {res['period_ms']} ms, every tile on "
          f"core {res['core']} (tracking {'on' if res['tracking'] else 'off'}; the first frame left out)")
    print("  tile  tags in view  found   false  CPU ms median  p95     max     over period  core load  steal")
    for r in res["tiles"]:
        c = r["cpu_ms"] or {"median": None, "p95": None, "max": None}
        print(f"  {r['tile']:4d}  {r['tags_in_view']:12.1f}  {r['found_rate']:.4f}  {r['false']:5d}  "
              f"{c['median']!s:>13}  {c['p95']!s:>6}  {c['max']!s:>6}  {r['frames_over_period']:11d}  "
              f"{r['load']!s:>9}  {r['steal']!s:>5}")
