"""Per-frame cost of detection, pose and colour sampling on synthetic frames with known tags.

    .venv/bin/python -m services.detect.bench [--tags 1 8 64] [--size 640x480] [--reps 30] [--set detect.K=V]

Prints the median (and 90th percentile) ms per stage over --reps runs of the same frame, after a warm-up.
"""
from __future__ import annotations

import argparse
import statistics

from swarmlight import config as configmod
from swarmlight.calibration import embed_camera_calibration

from . import synth
from .core import DetectCore


def bench(n_tags: int, size: tuple[int, int], reps: int, cfg: dict) -> dict:
    dictionary = "DICT_4X4_50" if n_tags <= 50 else "DICT_4X4_250" if n_tags <= 250 else "DICT_4X4_1000"
    c = configmod.merge(cfg, {"detect": {"dictionary": dictionary}})
    core = DetectCore(c)
    robot = c["robot_types"]["swarmbot"]
    tags = synth.grid_tags(n_tags, size, seed=n_tags)
    img = synth.render_tag_frame(tags, size, dictionary, led_offset=robot["led_offset"], led_radius=robot["led_radius"])
    found = len(core.detect_image(img))
    times: dict[str, list[float]] = {}
    for _ in range(reps):
        core.detect_image(img)
        for k, v in core.last_times_ms.items():
            times.setdefault(k, []).append(v)
    out = {"tags": n_tags, "found": found, "side_px": round(tags[0].side_px, 1)}
    for k, v in times.items():
        v = sorted(v)
        out[k] = (statistics.median(v), v[int(0.9 * (len(v) - 1))])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.detect.bench")
    p.add_argument("--tags", type=int, nargs="+", default=[1, 8, 64])
    p.add_argument("--size", default="640x480")
    p.add_argument("--reps", type=int, default=30)
    configmod.add_config_args(p)
    a = p.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    cfg = embed_camera_calibration(configmod.load(a.config, a.set))
    print(f"{w}x{h}, median / p90 ms over {a.reps} runs; detect config {cfg.get('detect')}")
    print(f"{'tags':>5} {'found':>5} {'side':>5} {'detect':>14} {'pose':>12} {'colour':>12} {'message':>12}")
    for n in a.tags:
        r = bench(n, (w, h), a.reps, cfg)
        cols = " ".join(f"{r[k][0]:6.2f}/{r[k][1]:<6.2f}" for k in ("detect", "pose", "colour", "message"))
        print(f"{r['tags']:5d} {r['found']:5d} {r['side_px']:5.1f} {cols}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
