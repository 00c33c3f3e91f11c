"""The tiled loop in one process, lockstep (swarmlight/tileloop.py), on the scene `up --sim --tiles CxR --robots N`
runs: `python tools/tiles_run.py --robots 1024 --tiles 2x2 --seed 5 --duration 3 [--profile out.prof]`.
Prints robots seen (fused at least once), served (>= 1 packet acked), the link's figures, the tiles' figures and
the wall time of the calibration and of the run."""
from __future__ import annotations

import argparse
import cProfile
import json
import time

from swarmlight import tileloop
from swarmlight.bench.tiled import scene_config
from swarmlight.inprocess import run
from swarmlight import topics
from swarmlight.summary import summarise
from swarmlight.tilesummary import tile_figures, view_pose_errors


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--robots", type=int, default=1024)
    p.add_argument("--tiles", default="2x2")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--profile", metavar="PATH")
    p.add_argument("--set", action="append", default=[])
    a = p.parse_args()
    t0 = time.perf_counter()
    cfg = scene_config(a.robots, a.tiles, a.seed, a.set)
    calib = tileloop.calibrate(cfg)
    cores = tileloop.build_cores(tileloop.core_configs(cfg, calib))
    t1 = time.perf_counter()
    prof = cProfile.Profile() if a.profile else None
    if prof:
        prof.enable()
    msgs = list(run(cores, a.duration))
    if prof:
        prof.disable()
        prof.dump_stats(a.profile)
    t2 = time.perf_counter()
    s = summarise(msgs, 60.0)
    seen = {m["id"] for t, x in msgs if t == topics.FUSE_MARKERS for m in x["markers"]}
    served = sum(1 for r in s["robots"].values() if r.get("packets_acked", 0) >= 1)
    tot = s["total"]
    out = {"robots": a.robots, "tiles": a.tiles, "seed": a.seed, "duration_s": a.duration,
           "camera": [cfg["camera"]["width"], cfg["camera"]["height"]], "dictionary": cfg["camera"]["dictionary"],
           "calibration_tags": calib["tags"], "robots_seen": len(seen), "robots_served": served,
           **{k: tot.get(k) for k in ("packets_sent", "packets_acked", "packets_in_flight", "packets_retried",
                                      "packets_failed", "commands_wrong")},
           "tiles_figures": tile_figures(msgs, cores["arena"].grid),
           "views_in_overlaps": view_pose_errors(msgs, cores["arena"].grid,
                                                 [lambda p, f=f: f.to_floor([p])[0] for f in cores["fuse"].frames]),
           "never_served": sorted(set(range(a.robots)) - {int(r) for r, d in s["robots"].items()
                                                          if d.get("packets_acked", 0) >= 1})[:60],
           "never_seen": sorted(set(range(a.robots)) - seen),
           "wall_s": {"setup": round(t1 - t0, 1), "run": round(t2 - t1, 1)}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
