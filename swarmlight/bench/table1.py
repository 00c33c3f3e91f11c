"""Table I of the paper, side by side: for 1..8 tags at 640x480, the full message, detection, homography and
pose estimation, mean and standard deviation, for our pipeline and for the paper's (paper_pipeline.py), measured
in the same run, interleaved (two paper bits, then one camera frame and two projector frames of ours), so the
shared machine's noise falls on both alike.

Columns, per pipeline:
- full message (s): a motion8 packet is 12 bits; a bit lasts one loop iteration of the paper's (wall time: its
  loop is the bit clock), one refresh of ours (unless that refresh's work, CPU per projector frame, took
  longer), and never less than a refresh for either: the projector shows nothing faster. So on a fast
  machine both are 0.200 s, and the column shows which pipeline holds the projector's rate.
- detection (ms CPU): the paper, per bit, the whole frame; ours, per camera frame (decode + find the tags;
  tracking, with a full search every detect.full_search_every frames, amortised in the mean).
- homography (ms CPU): the paper's canvas drawn and warped whole, per bit; ours, the spots' points
  transformed (per camera frame, amortised over its refreshes) plus the projector image drawn, per refresh.
- pose (ms CPU): solvePnP per tag; ours also maps the spot outline and LED through each tag's homography.
- cpu per projector frame / per bit (ms): every stage, ours amortised over refreshes.
"""
from __future__ import annotations

import statistics

from .common import (REFRESH_MS, SLOTS, OurPipeline, camera_interval, frames_per_camera_frame, scene, stats)
from .paper_pipeline import PaperPipeline

PAPER_TABLE_I = {  # the paper's own figures (Raspberry Pi), seconds: full message, detection, homography, pose
    1: (2.58, .061, .073, .003), 2: (2.59, .063, .073, .004), 3: (2.59, .064, .073, .007),
    4: (2.60, .065, .073, .009), 5: (2.60, .067, .073, .010), 6: (2.60, .067, .073, .012),
    7: (2.61, .067, .073, .015), 8: (2.78, .066, .073, .020)}
SIZE = (640, 480)
SIDE_PX = 32.0     # the tags of the paper's own frame (srcImg.jpg) are about 31 px across


def measure(cfg: dict, n: int, messages: int, frames: int = 16) -> dict:
    sc = scene(n, SIZE[0], SIZE[1], frames, 1, SIDE_PX)
    paper, ours = PaperPipeline(cfg, sc), OurPipeline(cfg, sc)
    per = frames_per_camera_frame(cfg)
    for _ in range(2):                                   # warm-up
        paper.bit()
        ours.camera_frame()
        ours.projector_frame()
    p: dict[str, list[float]] = {}
    o: dict[str, list[float]] = {}
    bits = messages * SLOTS
    owed = 0.0
    for _ in range(bits // 2):
        for _ in range(2):
            for k, v in paper.bit().items():
                p.setdefault(k, []).append(v)
        owed = camera_interval(ours, o, owed, per)
    # a bit lasts one loop iteration, but never less than a refresh: the projector shows nothing faster
    full_p = [sum(max(REFRESH_MS, w) for w in p["bit_wall"][i:i + SLOTS]) / 1e3
              for i in range(0, len(p["bit_wall"]) - SLOTS + 1, SLOTS)]
    cam_mean = statistics.fmean(o["camera_frame_cpu"])
    spot = statistics.fmean(o["spot_transform"]) / per
    cams = o["camera_frame_cpu"]
    ours_frame = [cams[min(len(cams) - 1, int(i / per))] / per + f for i, f in enumerate(o["projector_frame_cpu"])]
    full_o = [sum(max(REFRESH_MS, w) for w in ours_frame[i:i + SLOTS]) / 1e3
              for i in range(0, len(ours_frame) - SLOTS + 1, SLOTS)]
    ours_cols = {
        "full_message_s": stats(full_o),
        "detection_ms": stats([a + b for a, b in zip(o["decode"], o["detect"])]),
        "homography_ms": stats([r + spot for r in o["render"]]),
        "pose_ms": stats(o["pose"]),
        "cpu_per_frame_ms": stats(ours_frame),
    }
    paper_cols = {
        "full_message_s": stats(full_p),
        "detection_ms": stats([a + b for a, b in zip(p["decode"], p["detect"])]),
        "homography_ms": stats(p["homography"]),
        "pose_ms": stats(p["pose"]),
        "cpu_per_frame_ms": stats(p["bit_cpu"]),
    }
    ratio = {k: round(paper_cols[k]["mean"] / ours_cols[k]["mean"], 2) if ours_cols[k]["mean"] else None
             for k in ours_cols}
    return {"markers": n, "size": list(SIZE), "side_px": SIDE_PX, "bits": len(p["bit_cpu"]),
            "camera_frames": len(o["camera_frame_cpu"]), "found_ours": min(ours.found),
            "found_paper": int(min(p["found"])), "camera_frame_cpu_ms": round(cam_mean, 4),
            "ours": ours_cols, "paper": paper_cols, "ratio": ratio,
            "paper_raspberry_pi_s": dict(zip(("full_message", "detection", "homography", "pose"), PAPER_TABLE_I[n]))}


def run(cfg: dict, markers=range(1, 9), messages: int = 10) -> list[dict]:
    return [measure(cfg, n, messages) for n in markers]


def print_table(rows: list[dict]) -> None:
    print("\nTable I, side by side (640x480, mean ± std; ours | paper pipeline | paper/ours), this machine")
    print(f"{'#':>2} {'full message s':>26} {'detection ms':>26} {'homography ms':>26} {'pose ms':>26} "
          f"{'CPU/frame ms':>26}")
    for r in rows:
        cells = []
        for k in ("full_message_s", "detection_ms", "homography_ms", "pose_ms", "cpu_per_frame_ms"):
            o, p = r["ours"][k], r["paper"][k]
            cells.append(f"{o['mean']:6.3f}±{o['std']:<5.3f}|{p['mean']:6.3f}±{p['std']:<5.3f} {r['ratio'][k]:4.1f}x")
        print(f"{r['markers']:2d} " + " ".join(f"{c:>26}" for c in cells))
