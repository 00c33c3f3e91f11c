"""CPU cost of the arena's camera render (services/arena/render.py), a frame and by part: what the simulated arena
in real time and `swarmlight emulate`'s camera pay 30 times a second.

    .venv/bin/python tools/render_cost.py --robots 8 --frames 30
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def cpu_ms(f, n: int) -> float:
    f()
    t = time.process_time()
    for _ in range(n):
        f()
    return (time.process_time() - t) / n * 1e3


def main() -> int:
    from swarmlight import config as configmod, scenes
    from swarmlight.calibration import embed_camera_calibration
    from services.arena.core import ArenaCore
    from services.arena.geometry import tag_to_floor
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=8)
    p.add_argument("--frames", type=int, default=30)
    a = p.parse_args()
    cv2.setNumThreads(1)
    path, sets = scenes.scene_for(a.robots)
    cfg = configmod.load(path, sets + [f"arena.robots={a.robots}"])
    core = ArenaCore({k: embed_camera_calibration(cfg).get(k, {}) for k in
                      ("arena", "projector", "camera", "robot_types", "link")})
    r = core.renderer
    spots = np.zeros(core.proj_size[::-1], np.uint8)        # every robot's panel lit, as in a packet's 1
    for i in range(core.n):
        cv2.fillPoly(spots, [np.round(core.panel_outline_px(i)).astype(np.int32)], 255)
    A = tag_to_floor(core.x, core.y, core.h, core.tag_m)
    leds = [np.array([1.0, 0.3, 0.0]) if i % 2 else None for i in range(core.n)]
    frames = [(0.6, spots), (0.4, np.roll(spots, 3, axis=1))]
    rng = np.random.default_rng(1)
    lit = cv2.multiply(r.floor_albedo, cv2.cvtColor(r.illumination(frames, 0.25), cv2.COLOR_GRAY2BGR))
    parts = {
        "frame (dark projector)": cpu_ms(lambda: r.render([], 0.25, core.ids, A, leds, rng), a.frames),
        "frame (every panel lit)": cpu_ms(lambda: r.render(frames, 0.25, core.ids, A, leds, rng), a.frames),
        "robots": cpu_ms(lambda: r.draw_robots(r.floor_albedo.copy(), [], core.ids, A, leds), a.frames),
        "illumination": cpu_ms(lambda: r.illumination(frames, 0.25), a.frames),
        "blur, gamma, noise": cpu_ms(lambda: r.finish(lit.copy(), rng), a.frames),
    }
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"camera render, {core.n} robots, {r.w}x{r.h}, CPU ms a frame (load {load}):")
    for k, v in parts.items():
        print(f"  {k:26s} {v:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
