"""Scaling: the per-frame cost of each stage for 8..1024 tags at 640x480..1920x1080, ours beside the paper
pipeline's, against the two physical deadlines (the camera's 33.3 ms frame period for detection, the
projector's 16.7 ms refresh for the bit schedule and the image), and how each stage grows with tags and pixels.

Serving a swarm of N at the full refresh rate (max_robots_full_rate), as the architecture runs it: every stage is
its own process and must meet its own deadline, at some resolution of the sweep where at least 95% of the tags
are found. Ours: detection (decode, detect, pose, colour, message: the detect service) within the camera's
frame period per camera frame, CPU, with the workers it is given (W workers: W x 33.3 ms a frame each, W cores
assumed free; `detect_workers` measures what W = 2 really sustains over zenoh), and the projector stage (the
bit schedule taken and the projector image drawn, plus the spots taken from each camera frame's detections,
amortised over the refreshes between camera frames: the project service) within one refresh. The paper's
pipeline is one loop whose every iteration is a bit: the loop within one refresh. `ours_one_core` is the
stricter older figure: all our stages on one core, CPU per projector frame within a refresh.

The sweep (FULL, or [bench] markers x sizes) is refined where it matters (`refinements`): wherever one of these
figures, ours or the paper's, is yes at a count and no at the next count of the same size, the count between them
is measured too (both pipelines), until neighbouring counts are within REFINE_TO of each other: the largest swarm
is then resolved to 25% for both pipelines alike, and `interpolated_max` is finer still.
"""
from __future__ import annotations

import itertools
import math
import statistics

import numpy as np

from .common import (CAMERA_PERIOD_MS, REFRESH_MS, OurPipeline, frames_per_camera_frame, ours_per_projector_frame,
                     run_ours, scene, stats)
from .paper_pipeline import PaperPipeline, run_paper

FULL = {"markers": (8, 16, 32, 64, 128, 256, 1024), "sizes": ((640, 480), (1280, 720), (1920, 1080))}   # + refinements
CAMERA_STAGES = ("decode", "detect", "pose", "colour", "message", "spot_transform")
DETECT_STAGES = ("decode", "detect", "pose", "colour", "message")      # the detect service, per camera frame
PROJECTOR_STAGES = ("schedule", "render")
FOUND_MIN = 0.95
# the sweep is refined where a figure steps from yes to no until its neighbouring counts are within this ratio
# (`refinements`), e.g. 512, 640, 768 between 256 and 1024 and 40, 48 between 32 and 64
REFINE_TO = 1.25
REFINE_ROUNDS = 4
REFINED = (("ours", "full_rate"), ("ours", "full_rate_2_workers"), ("ours", "full_rate_one_core"),
           ("paper", "full_rate"))
DEFINITION = ("every stage in its own process meets its own deadline, at a resolution where >= 95% of the tags "
              "are found: ours: detection (decode + detect + pose + colour + message, CPU a camera frame) <= "
              "workers x 33.3 ms, and the projector stage (bit schedule + projector image a refresh, + the spots "
              "of a camera frame amortised over its refreshes) <= 16.7 ms; paper: its loop (one bit) <= 16.7 ms")


def ours_full_rate(row: dict, workers: int = 1) -> bool:
    o = row["ours"]
    return bool(o["found"] >= FOUND_MIN and o["detection_frame_cpu_ms"] <= workers * CAMERA_PERIOD_MS
                and o["projector_stage_ms"] <= REFRESH_MS)


def load(row: dict, who: str, workers: int = 1) -> float:
    """The busiest stage's CPU over its deadline (<= 1: it keeps up)."""
    if who == "paper":
        return row["paper"]["bit_cpu_ms"] / REFRESH_MS
    o = row["ours"]
    return max(o["detection_frame_cpu_ms"] / (workers * CAMERA_PERIOD_MS), o["projector_stage_ms"] / REFRESH_MS)


def measure(cfg: dict, n: int, size: tuple[int, int], camera_frames: int, paper_bits: int) -> dict:
    sc = scene(n, size[0], size[1])
    per = frames_per_camera_frame(cfg)
    ours = OurPipeline(cfg, sc)
    paper = PaperPipeline(cfg, sc)
    run_ours(ours, 1)
    paper.bit()
    o = run_ours(ours, camera_frames)
    p = run_paper(paper, paper_bits)

    def m(d, k):
        return round(statistics.fmean(d[k]), 4)
    ours_ms = ours_per_projector_frame(o, per)
    found_o = min(ours.found[1:]) / n
    found_p = min(p["found"]) / n
    cam = statistics.fmean(o["camera_frame_cpu"])
    row = {"markers": n, "size": list(size), "side_px": round(sc.side_px, 1), "camera_frames": camera_frames,
           "full_searches": int(sum(o["full_search"])),
           "ours": {**{k: m(o, k) for k in CAMERA_STAGES + PROJECTOR_STAGES},
                    "camera_frame_cpu_ms": round(cam, 4), "camera_frame": stats(o["camera_frame_cpu"]),
                    "camera_frame_wall_ms": m(o, "camera_frame_wall"),
                    "projector_frame_cpu_ms": m(o, "projector_frame_cpu"), "per_projector_frame_ms": round(ours_ms, 4),
                    "found": round(found_o, 4)},
           "paper": {"decode": m(p, "decode"), "detect": m(p, "detect"), "pose": m(p, "pose"),
                     "homography": m(p, "homography"), "bit_cpu_ms": m(p, "bit_cpu"), "bit": stats(p["bit_cpu"]),
                     "bit_wall_ms": m(p, "bit_wall"), "found": round(found_p, 4)}}
    det_cpu = statistics.fmean([sum(v) for v in zip(*(o[k] for k in DETECT_STAGES))])
    row["ours"]["detection_frame_cpu_ms"] = round(det_cpu, 4)
    row["ours"]["projector_stage_ms"] = round(row["ours"]["projector_frame_cpu_ms"]
                                              + statistics.fmean(o["spot_transform"]) / per, 4)
    row["ours"]["keeps_up_camera"] = det_cpu <= CAMERA_PERIOD_MS
    row["ours"]["image_within_refresh"] = row["ours"]["projector_stage_ms"] <= REFRESH_MS
    row["ours"]["full_rate"] = ours_full_rate(row, 1)
    row["ours"]["full_rate_2_workers"] = ours_full_rate(row, 2)
    row["ours"]["full_rate_one_core"] = bool(found_o >= FOUND_MIN and ours_ms <= REFRESH_MS and cam <= CAMERA_PERIOD_MS)
    row["paper"]["full_rate"] = bool(found_p >= FOUND_MIN and row["paper"]["bit_cpu_ms"] <= REFRESH_MS)
    row["ratio_per_frame"] = round(row["paper"]["bit_cpu_ms"] / ours_ms, 2) if ours_ms else None
    return row


def run(cfg: dict, markers=FULL["markers"], sizes=FULL["sizes"], camera_frames: int = 60,
        paper_bits: int = 12, refine_to: float | None = REFINE_TO) -> list[dict]:
    """The sweep: every count at every size, then refined (`refine_to`, None: not) where a figure of
    max_robots_full_rate steps from yes to no (`refinements`); rows by size, then count."""
    sizes = [tuple(s) for s in sizes]

    def point(n: int, size: tuple[int, int], refined: bool) -> dict:
        bits = paper_bits if n <= 256 else max(4, paper_bits // 3)
        return {**measure(cfg, n, size, camera_frames, bits), "refined": refined}

    rows = [point(n, size, False) for size in sizes for n in markers]
    for _ in range(REFINE_ROUNDS if refine_to else 0):
        todo = refinements(rows, refine_to)
        if not todo:
            break
        rows += [point(n, size, True) for size, n in todo]
    return sorted(rows, key=lambda r: (sizes.index(tuple(r["size"])), r["markers"]))


def between(n0: int, n1: int) -> int | None:
    """A count between n0 and n1: their geometric mean rounded to a quarter of its power of two (..., 40, 48, 56,
    64, 80, 96, 112, 128, ..., 512, 640, 768, 896, ...), or None if none lies strictly between."""
    g = math.sqrt(n0 * n1)
    step = 2 ** max(0, math.floor(math.log2(g)) - 2)
    m = int(round(g / step) * step)
    return m if n0 < m < n1 else None


def refinements(rows: list[dict], refine_to: float) -> list[tuple[tuple[int, int], int]]:
    """The points to add so that the sweep resolves each figure to `refine_to`: at each size, between two
    neighbouring counts where one of REFINED (ours or the paper's, the same for both) is yes at the smaller and
    no at the larger and the larger is more than refine_to times the smaller. Both pipelines are measured at
    every point, so the sweep stays the same for both."""
    todo = set()
    for size in {tuple(r["size"]) for r in rows}:
        pts = sorted((r for r in rows if tuple(r["size"]) == size), key=lambda r: r["markers"])
        have = {r["markers"] for r in pts}
        for a, b in itertools.pairwise(pts):
            if b["markers"] <= refine_to * a["markers"]:
                continue
            if any(a[who][key] and not b[who][key] for who, key in REFINED):
                m = between(a["markers"], b["markers"])
                if m is not None and m not in have:
                    todo.add((size, m))
    return sorted(todo)


def max_full_rate(rows: list[dict], who: str, key: str = "full_rate") -> int:
    return max([r["markers"] for r in rows if r[who][key]], default=0)


def interpolated_max(rows: list[dict], who: str, workers: int = 1, found_min: float = FOUND_MIN) -> float | None:
    """Where the busiest stage's load (CPU over its deadline, `load`) crosses 1, log-log between the sweep's
    counts (at each resolution where the tags are found), the best over resolutions: finer than the sweep.
    found_min = 0: CPU alone, whether or not the detector finds the tags at that count."""
    best = None
    for size in {tuple(r["size"]) for r in rows}:
        pts = sorted((r["markers"], load(r, who, workers)) for r in rows
                     if tuple(r["size"]) == size and r[who]["found"] >= found_min)
        for (n0, c0), (n1, c1) in zip(pts, pts[1:]):
            if c0 <= 1.0 < c1:
                f = -math.log(c0) / (math.log(c1) - math.log(c0))
                est = math.exp(math.log(n0) + f * (math.log(n1) - math.log(n0)))
                best = max(best or 0, est)
        if pts and pts[-1][1] <= 1.0:
            best = max(best or 0, pts[-1][0])
    return round(best, 1) if best else None


def summary(rows: list[dict]) -> dict:
    """max_robots_full_rate: the largest swarm each serves at the full refresh rate, from the same sweep."""
    m = {"definition": DEFINITION, "ours": max_full_rate(rows, "ours"), "paper": max_full_rate(rows, "paper"),
         "ours_2_workers": max_full_rate(rows, "ours", "full_rate_2_workers"),
         "ours_one_core": max_full_rate(rows, "ours", "full_rate_one_core"),
         "ours_interpolated": interpolated_max(rows, "ours"), "paper_interpolated": interpolated_max(rows, "paper"),
         "ours_2_workers_interpolated": interpolated_max(rows, "ours", 2),
         # the busiest stage's CPU over its deadline at the largest count found, each resolution (< 1: room)
         "ours_load_at_largest_found": {f"{w}x{h}": round(load(r, "ours"), 3) for r in rows
                                        for (w, h) in [tuple(r["size"])]
                                        if r["markers"] == max([q["markers"] for q in rows if q["size"] == r["size"]
                                                                and q["ours"]["found"] >= FOUND_MIN], default=-1)},
         "sweep": sorted({r["markers"] for r in rows}),
         "refined": sorted({r["markers"] for r in rows if r.get("refined")}),
         # what bounds each figure: the largest count served (at its least loaded size) and the next count of the
         # sweep at that size, with their found fraction and busiest stage's load
         "ours_limit": limit(rows, "ours"), "paper_limit": limit(rows, "paper")}
    m["ratio"] = round(m["ours"] / m["paper"], 2) if m["paper"] else None
    oi, pi = m["ours_interpolated"], m["paper_interpolated"]
    m["ratio_interpolated"] = round(oi / pi, 2) if oi and pi else None
    return m


def limit(rows: list[dict], who: str) -> dict | None:
    ok = [r for r in rows if r[who]["full_rate"]]
    if not ok:
        return None
    best = max(ok, key=lambda r: (r["markers"], -load(r, who)))
    nxt = min((r for r in rows if r["size"] == best["size"] and r["markers"] > best["markers"]),
              key=lambda r: r["markers"], default=None)

    def at(r):
        return {"markers": r["markers"], "size": f"{r['size'][0]}x{r['size'][1]}", "found": r[who]["found"],
                "load": round(load(r, who), 3)}
    return {"served": at(best), "next": at(nxt) if nxt else None}


def growth(rows: list[dict]) -> dict:
    """cost ~ markers^a x pixels^b per stage (least squares in logs over the sweep): the exponents."""
    out = {}
    stages = [("ours", s) for s in CAMERA_STAGES + PROJECTOR_STAGES] + \
             [("paper", s) for s in ("detect", "pose", "homography")]
    for who, s in stages:
        pts = [(r["markers"], r["size"][0] * r["size"][1], r[who][s]) for r in rows if r[who][s] > 0]
        if len(pts) < 3 or len({p[0] for p in pts}) < 2:
            continue
        a = np.array([[1.0, math.log(n), math.log(px)] for n, px, _ in pts])
        y = np.array([math.log(c) for _, _, c in pts])
        if len({p[1] for p in pts}) < 2:
            a = a[:, :2]
        coef = np.linalg.lstsq(a, y, rcond=None)[0]
        out[f"{who}.{s}"] = {"markers_exp": round(float(coef[1]), 2),
                             "pixels_exp": round(float(coef[2]), 2) if len(coef) > 2 else None}
    return out


def _yes_no(b) -> str:
    return "yes" if b else "no"


def print_table(rows: list[dict], grow: dict) -> None:
    print("\nScaling: CPU ms a frame per stage (ours: camera-frame stages per camera frame, schedule + render per "
          "refresh; paper: per bit). det = the detect process a camera frame (deadline 33.3 ms a worker), proj = "
          "the project process a refresh (16.7 ms), 1 core = all of ours on one core a refresh")
    print(f"{'tags':>5} {'size':>9} {'side':>5} {'found':>6} | {'decode':>6} {'detect':>7} {'pose':>6} {'colour':>6} "
          f"{'msg':>6} {'spots':>6} {'sched':>6} {'render':>6} | {'det/33':>7} {'proj/16.7':>9} {'1 core':>7} | "
          f"{'paper':>7} {'found':>5} | ratio  full rate (ours 1 worker, 2 workers, paper)")
    for r in rows:
        o, p = r["ours"], r["paper"]
        star = "*" if r.get("refined") else " "
        print(f"{r['markers']:4d}{star} {r['size'][0]:4d}x{r['size'][1]:<4d} {r['side_px']:5.1f} {o['found']:6.2f} | "
              f"{o['decode']:6.2f} {o['detect']:7.2f} {o['pose']:6.2f} {o['colour']:6.2f} {o['message']:6.2f} "
              f"{o['spot_transform']:6.2f} {o['schedule']:6.2f} {o['render']:6.2f} | "
              f"{o['detection_frame_cpu_ms']:7.2f} {o['projector_stage_ms']:9.2f} {o['per_projector_frame_ms']:7.2f} | "
              f"{p['bit_cpu_ms']:7.2f} {p['found']:5.2f} | {r['ratio_per_frame']:5.1f}  {_yes_no(o['full_rate']):>3} "
              f"{_yes_no(o['full_rate_2_workers']):>3} {_yes_no(p['full_rate']):>3}")
    if any(r.get("refined") for r in rows):
        print("* a count the sweep was refined with (scaling.refinements)")
    print("growth, cost ~ markers^a pixels^b: " + ", ".join(
        f"{k} a={v['markers_exp']} b={v['pixels_exp']}" for k, v in grow.items()))
