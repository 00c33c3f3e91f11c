"""Two detect builds side by side on the tiled bench's frames (swarmlight/bench/tiled.py): this tree's DetectCore
and the one of a git revision (its services/detect, `git archive`d into a temporary folder), each tile's frames
through one core of each build in turn, on the same core (pinned; OpenCV on one thread, as in the bench), so a
loaded machine weighs on both alike:
`python tools/detect_compare.py --rev 9d0dcec --robots 1024 --frames 40`. Prints, a tile and a build: CPU ms a
frame (median, p99, max; the first frame, a whole search from nothing, left out as the bench leaves it out), the
frames over the camera period, and the tags found (within a cell of the truth) and false, as the bench scores them."""
from __future__ import annotations

import argparse
import importlib
import io
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time

import cv2
import numpy as np

from services.arena.tiled import TiledArenaCore
from services.detect.core import DetectCore, core_config as detect_cc
from swarmlight.bench import tiled
from swarmlight.bench.detection import score


def core_at(rev: str, into: str):
    """The DetectCore class of services/detect at git revision `rev`, imported as package `detect_<rev>`."""
    tar = subprocess.run(["git", "archive", rev, "services/detect"], check=True, capture_output=True).stdout
    tarfile.open(fileobj=io.BytesIO(tar)).extractall(into)
    name = f"detect_{rev}".replace("-", "_")
    os.rename(os.path.join(into, "services", "detect"), os.path.join(into, name))
    sys.path.insert(0, into)
    return importlib.import_module(f"{name}.core").DetectCore


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rev", required=True, help="the git revision to compare this tree's detect with")
    p.add_argument("--robots", type=int, default=1024)
    p.add_argument("--tiles", default="2x2")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--seed", type=int, default=5)
    a = p.parse_args()
    cv2.setNumThreads(1)        # as the bench: OpenCV's own threads would run on another core, their time uncounted
    cfg = tiled.scene_config(a.robots, a.tiles, a.seed)
    arena = TiledArenaCore(cfg)
    period = 1000.0 / float(cfg["camera"]["fps"])
    with tempfile.TemporaryDirectory() as tmp:
        builds = {a.rev: core_at(a.rev, tmp), "this tree": DetectCore}
        core = sorted(os.sched_getaffinity(0))[-1]
        before = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {core})
        n, (w, h) = arena.grid.count, arena.cam_size
        dets = {b: [cls(detect_cc(cfg)) for _ in range(n)] for b, cls in builds.items()}
        per = {b: [{"cpu": [], "found": 0, "in": 0, "false": 0} for _ in range(n)] for b in builds}
        try:
            for k, views in enumerate(tiled.frames(arena, a.frames, a.seed)):
                stamp = int(round((k + 1) * 1e9 / float(cfg["camera"]["fps"])))
                for t, (img, truth) in enumerate(views):
                    whole = ((truth[..., 0] >= 0) & (truth[..., 0] < w) & (truth[..., 1] >= 0)
                             & (truth[..., 1] < h)).all(axis=1)
                    for b in builds:
                        c0 = time.thread_time()
                        markers = dets[b][t].detections(img, stamp, k)["markers"]
                        ms = (time.thread_time() - c0) * 1e3
                        ids = np.array([m["id"] for m in markers], int)
                        cs = np.array([m["corners"] for m in markers], float).reshape(-1, 4, 2)
                        keep = [i for i, x in enumerate(ids.tolist()) if 0 <= x < arena.n and whole[x]]
                        found, false = score(ids[keep], cs[keep], truth)
                        r = per[b][t]
                        r["false"] += false
                        if k:
                            r["cpu"].append(ms)
                            r["found"] += found
                            r["in"] += int(whole.sum())
        finally:
            os.sched_setaffinity(0, before)
    print(f"{a.robots} robots over {a.tiles}, {w}x{h}, {a.frames} frames (the first left out), camera period "
          f"{period:.1f} ms, core {core}")
    print("  tile  build       CPU ms median    p99     max  over period  found            false")
    for t in range(n):
        for b in builds:
            r = per[b][t]
            c = sorted(r["cpu"])
            print(f"  {t:4d}  {b:10s}  {statistics.median(c):13.1f}  {c[min(len(c) - 1, int(0.99 * len(c)))]:6.1f}  "
                  f"{c[-1]:6.1f}  {sum(x > period for x in c):5d} of {len(c):<3d}  "
                  f"{r['found']}/{r['in']} ({r['found'] / max(1, r['in']):.4f})  {r['false']:5d}")


if __name__ == "__main__":
    main()
