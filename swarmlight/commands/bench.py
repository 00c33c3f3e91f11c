"""`swarmlight bench [--quick] [--json PATH] [--plot DIR] [--sections ...]`: benchmarks, not tests.

Sections (swarmlight/bench/): table1 (the paper's Table I, ours beside the paper pipeline), scaling (8..1024
tags at 640x480..1920x1080 against the camera period and the refresh, refined where either pipeline's largest
swarm steps from served to not), bus (zenoh frame latency, recorder throughput), link (lockstep simulations of
1..256 robots), detection (tags found against px a cell, ours beside OpenCV's defaults; its cost at 256 tags),
bitplanes (the project service's CPU a refresh in bit-plane mode, 16..256 robots, against the 16.7 ms refresh),
tiles (each tile camera's detect of 1,024 robots over 2x2 against its camera period, pinned to one core).
--quick runs a subset of each in under two minutes.
Every ratio is measured side by side in the same run; OpenCV runs single-threaded so CPU time is all the CPU.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

from .. import config as configmod, topics

SECTIONS = ("table1", "scaling", "bus", "link", "detection", "bitplanes", "tiles")


def plan(quick: bool, cfg: dict, smoke: bool = False) -> dict:
    b = dict(cfg.get("bench") or {})
    if smoke:     # the least of every section (tests/test_bench.py): the JSON's shape, not its figures
        return {"table1": {"markers": [1], "messages": 1},
                # 512 tags at 1920x1080 over 12 frames: a scene whose tracked tags cross the image's edge (every
                # frame from the 10th raised in the tracker before tests/test_detect_edges.py's fix)
                "scaling": {"camera_frames": 12, "paper_bits": 2, "only": [[8, 640, 480], [512, 1920, 1080]],
                            "workers": {"counts": [1, 2], "markers": 8, "size": [640, 480], "frames": 6}},
                "bus": {"frames": 12, "sizes": [[640, 480]], "session_robots": 1, "session_s": 0.5},
                "link": {"robots": [1], "seconds": 1.0},
                "detection": {"ppcs": [3.0], "tags": 4, "seeds": [1], "frames": 1, "false_frames": 0,
                              "cost_frames": 1, "cost_tags": 8, "cost_size": [640, 480]},
                "tiles": {"robots": 16, "layout": "2x2", "frames": 2}}
    if quick:
        return {"table1": {"markers": [1, 8], "messages": int(b.get("quick_messages", 4))},
                # the points either pipeline's largest swarm is decided at in the full run, unrefined
                "scaling": {"camera_frames": 30, "paper_bits": 4,
                            "only": [[8, 640, 480], [16, 640, 480], [32, 640, 480], [48, 640, 480], [64, 640, 480],
                                     [256, 1920, 1080], [512, 1920, 1080], [640, 1920, 1080], [768, 1920, 1080]],
                            "workers": {"counts": [1, 2], "markers": 256, "size": [1920, 1080], "frames": 20}},
                "bus": {"frames": 40, "sizes": [[640, 480]], "session_robots": 8, "session_s": 2.0},
                "link": {"robots": [1, 8], "seconds": 4.0},
                "detection": {"ppcs": [2.5, 3.0, 4.0, 6.0], "tags": 16, "seeds": [1], "frames": 3,
                              "false_frames": 0, "cost_frames": 10, "cost_tags": 256, "cost_size": [1920, 1080]},
                "tiles": {"robots": 1024, "layout": "2x2", "frames": 10}}
    return {"table1": {"markers": list(range(1, 9)), "messages": int(b.get("messages", 10))},
            "scaling": {"markers": list(b.get("markers", [8, 16, 32, 64, 128, 256, 1024])),
                        "sizes": list(b.get("sizes", [[640, 480], [1280, 720], [1920, 1080]])),
                        "camera_frames": int(b.get("camera_frames", 60)), "paper_bits": int(b.get("paper_bits", 12)),
                        "refine_to": b.get("refine_to", 1.25),    # scaling.REFINE_TO; false: the counts alone
                        "workers": {"counts": list(b.get("workers", [1, 2])), "markers": 256, "size": [1920, 1080],
                                    "frames": int(b.get("worker_frames", 90))}},
            "bus": {"frames": int(b.get("bus_frames", 200)), "sizes": [[640, 480], [1920, 1080]],
                    "session_robots": 64, "session_s": float(b.get("session_s", 4.0))},
            "link": {"robots": list(b.get("link_robots", [1, 8, 64, 256])), "seconds": None},
            "detection": {"ppcs": list(b.get("detection_ppcs", [2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0])), "tags": 16,
                          "seeds": [1, 2, 3], "frames": int(b.get("detection_frames", 20)),
                          "false_frames": int(b.get("false_identity_frames", 10000)),
                          "cost_frames": int(b.get("camera_frames", 60)), "cost_tags": 256,
                          "cost_size": [1920, 1080]},
            "tiles": {"robots": int(b.get("tiles_robots", 1024)), "layout": str(b.get("tiles_layout", "2x2")),
                      "frames": int(b.get("tiles_frames", 60))}}


def run(a) -> int:
    import cv2
    cv2.setNumThreads(1)
    from ..bench import busbench, common, link, scaling, table1, workers
    sets = list(a.set)
    # the detection pipeline is timed with tracking on unless the command line says otherwise
    pipe_sets = (["detect.tracking=true"] if not any(x.startswith("detect.tracking") for x in sets) else []) + sets
    cfg = common.base_config(pipe_sets)
    p = plan(a.quick, cfg, getattr(a, "smoke", False))
    sections = a.sections or list(SECTIONS)
    for s in sections:
        if s not in SECTIONS:
            raise ValueError(f"bench --sections: no section {s!r} (sections: {', '.join(SECTIONS)})")
    t_start = time.perf_counter()
    res: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "opencv": cv2.__version__,
                             "platform": platform.platform(), "processor": platform.processor()},
                 "command": "swarmlight bench " + " ".join(sys.argv[2:] if sys.argv[1:2] == ["bench"] else []),
                 "quick": bool(a.quick), "detect_config": cfg.get("detect"),
                 "deadlines_ms": {"camera_period": round(common.CAMERA_PERIOD_MS, 3),
                                  "refresh": round(common.REFRESH_MS, 3)}}
    if "table1" in sections:
        rows = table1.run(cfg, p["table1"]["markers"], p["table1"]["messages"])
        table1.print_table(rows)
        res["table1"] = rows
        r8 = next((r for r in rows if r["markers"] == 8), rows[-1])
        res["pipeline_8_640x480"] = {"markers": r8["markers"], "ours_ms": r8["ours"]["cpu_per_frame_ms"]["mean"],
                                     "paper_ms": r8["paper"]["cpu_per_frame_ms"]["mean"],
                                     "ratio": r8["ratio"]["cpu_per_frame_ms"]}
        print(f"pipeline, {r8['markers']} markers at 640x480: ours {res['pipeline_8_640x480']['ours_ms']:.3f} ms CPU "
              f"a projector frame, paper {res['pipeline_8_640x480']['paper_ms']:.3f} ms a bit: "
              f"{res['pipeline_8_640x480']['ratio']:.1f}x")
    if "scaling" in sections:
        sp = p["scaling"]
        if "only" in sp:
            rows = [scaling.measure(cfg, n, (w, h), sp["camera_frames"], sp["paper_bits"]) for n, w, h in sp["only"]]
        else:
            rows = scaling.run(cfg, sp["markers"], sp["sizes"], sp["camera_frames"], sp["paper_bits"],
                               float(sp["refine_to"]) if sp.get("refine_to") else None)
        g = scaling.growth(rows)
        scaling.print_table(rows, g)
        res["scaling"] = rows
        res["growth"] = g
        res["max_robots_full_rate"] = m = scaling.summary(rows)
        print(f"largest swarm at the full refresh rate (sweep {m['sweep']}; {m['definition']}): ours {m['ours']} "
              f"(2 workers: {m['ours_2_workers']}; all on one core: {m['ours_one_core']}), paper {m['paper']}, "
              f"ratio {m['ratio']} (interpolated where the busiest stage crosses its deadline: ours "
              f"{m['ours_interpolated']}, 2 workers {m['ours_2_workers_interpolated']}, paper "
              f"{m['paper_interpolated']}: ratio {m['ratio_interpolated']}); refined at {m['refined']}")
        for who in ("ours", "paper"):
            lim = m[f"{who}_limit"]
            if lim:
                sv, nx = lim["served"], lim["next"]
                print(f"  {who}: {sv['markers']} served at {sv['size']} (found {sv['found']}, load {sv['load']})"
                      + (f"; next {nx['markers']}: found {nx['found']}, load {nx['load']}" if nx else ""))
        print(f"  ours' load at the largest count found, each size: {m['ours_load_at_largest_found']}")
        if sp.get("workers"):
            wp = sp["workers"]
            w = workers.run(wp["counts"], wp["markers"], tuple(wp["size"]), wp["frames"], sets=sets)
            workers.print_table(w)
            res["detect_workers"] = w
    if "bus" in sections:
        bp = p["bus"]
        lat = [busbench.frame_latency(tuple(s), enc, bp["frames"]) for s in bp["sizes"] for enc in ("bgr8", "jpeg")]
        summ, msgs, _ = link.session(sets, bp["session_robots"], bp["session_s"], keep=True)
        msgs = [(t, m) for t, m in msgs if not t.startswith(topics.TELEMETRY_PREFIX)]
        thr = busbench.recorder_throughput(msgs)
        res["bus"] = {"frame_latency": lat, "recorder": {**thr, "session_robots": bp["session_robots"],
                                                         "session_s": bp["session_s"]}}
        print("\nBus: frame latency between two processes (ms)")
        for r in lat:
            print(f"  {r['size'][0]}x{r['size'][1]} {r['encoding']:5s} {r['bytes'] or 0:>8d} B  p50 {r['p50_ms']} "
                  f"p99 {r['p99_ms']} max {r['max_ms']}  ({r['frames']} frames)")
        print(f"recorder, a {bp['session_robots']}-robot session ({len(thr['topics'])} topics): published "
              f"{thr['published']}, written {thr['written']}, dropped {thr['dropped']}, missing by seq "
              f"{thr['missing_by_seq']}; {thr['msgs_per_s']} msg/s, {thr['mb_per_s']} MB/s")
    if "link" in sections:
        lp = p["link"]
        lk = link.run(sets, lp["robots"], lp["seconds"])
        link.print_table(lk)
        res["link"] = lk["rows"]
        res["link_summary"] = {k: v for k, v in lk.items() if k != "rows"}
    if "detection" in sections:
        from ..bench import detection
        res["detection"] = detection.run(p["detection"], pipe_sets)
        detection.print_table(res["detection"])
    if "bitplanes" in sections:
        from ..bench import bitplanes
        res["bitplanes_project"] = bitplanes.run((16, 256) if a.quick else (16, 64, 256), 20 if a.quick else 120)
        bitplanes.print_table(res["bitplanes_project"])
    if "tiles" in sections:
        from ..bench import tiled
        tp = p["tiles"]
        res["tiles_detect"] = tiled.run(tp["robots"], tp["layout"], tp["frames"], sets=sets)
        tiled.print_table(res["tiles_detect"])
    res["seconds"] = round(time.perf_counter() - t_start, 1)
    print(f"\nbench: {res['seconds']} s")
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
        print(f"wrote {a.json}")
    if a.plot:
        from ..bench import plots
        for f in plots.write(res, a.plot):
            print(f"wrote {f}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: Table I beside the paper pipeline, scaling, bus, link")
    p.add_argument("--quick", action="store_true", help="a subset of every section, in under two minutes")
    p.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--json", metavar="PATH", help="write every figure as JSON")
    p.add_argument("--plot", metavar="DIR", help="write PNG plots (Figs. 13-16 and the scaling sweep)")
    p.add_argument("--sections", nargs="+", metavar="NAME", help=f"only these ({', '.join(SECTIONS)})")
    configmod.add_config_args(p)
    p.set_defaults(func=run)
