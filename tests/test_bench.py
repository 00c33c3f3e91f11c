"""`swarmlight bench`: the least of every section runs, and the JSON has the keys the issue names (no timings
are checked: the machine is shared)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from services.detect import synth
from services.detect.core import DetectCore
from swarmlight import config as configmod
from swarmlight.bench import common, paper_pipeline

from conftest import ROOT


def test_bench_smoke_json_shape(tmp_path):
    out = tmp_path / "bench.json"
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "bench", "--smoke", "--json", str(out),
                        "--plot", str(tmp_path / "plots")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    r = json.loads(out.read_text())
    [row] = r["table1"]
    assert row["markers"] == 1
    for who in ("ours", "paper"):
        for col in ("full_message_s", "detection_ms", "homography_ms", "pose_ms", "cpu_per_frame_ms"):
            assert set(row[who][col]) >= {"mean", "std"}
    assert set(r["pipeline_8_640x480"]) >= {"ours_ms", "paper_ms", "ratio"}
    assert r["pipeline_8_640x480"]["ratio"] > 0
    assert set(r["max_robots_full_rate"]) >= {"ours", "paper", "definition", "ours_2_workers"}
    dw = r["detect_workers"]["rows"]
    assert [x["workers"] for x in dw] == [1, 2] and all(x["answered_twice"] == 0 and x["frames_per_s"] > 0 for x in dw)
    s, big = r["scaling"]
    assert s["markers"] == 8 and s["ours"]["found"] == 1.0 and s["paper"]["found"] == 1.0
    assert big["markers"] == 512 and big["size"] == [1920, 1080] and big["camera_frames"] == 12
    assert big["ours"]["found"] >= 0.95
    assert {"decode", "detect", "pose", "colour", "spot_transform", "render", "detection_frame_cpu_ms",
            "projector_stage_ms"} <= set(s["ours"])
    lat = r["bus"]["frame_latency"]
    assert {x["encoding"] for x in lat} == {"bgr8", "jpeg"} and all(x["p50_ms"] is not None for x in lat)
    rec = r["bus"]["recorder"]
    assert rec["dropped"] == 0 and rec["missing_by_seq"] == 0 and rec["written"] == rec["published"] > 0
    [lk] = r["link"]
    assert lk["robots"] == 1 and "data_bps_aggregate" in lk
    assert (tmp_path / "plots" / "fig14_detection.png").stat().st_size > 1000
    d = r["detection"]
    [a] = d["arena"]
    assert a["ours"]["found_rate"] >= a["opencv"]["found_rate"] and {"false", "frames_all_found"} <= set(a["ours"])
    assert {x["perturbation"] for x in d["real"]} >= {"clean", "noise", "jpeg", "defocus", "gamma2.2"}
    assert {"ours", "before", "opencv", "ratio_ours_before"} <= set(d["cost"])
    assert (tmp_path / "plots" / "detection_found.png").stat().st_size > 1000


def test_paper_pipeline_finds_the_tags_and_draws_spots():
    cfg = common.base_config()
    sc = common.Scene(3, (640, 480), frames=2, side=32.0)
    pipe = paper_pipeline.PaperPipeline(cfg, sc)
    t = pipe.bit()
    assert t["found"] == 3 and t["bit_cpu"] > 0


def test_tracking_follows_moving_tags_as_accurately_as_a_full_search():
    cfg = configmod.merge(common.base_config(), {"detect": {"tracking": True, "full_search_every": 100}})
    tags = synth.grid_tags(8, (640, 480), seed=1)
    core = DetectCore(cfg)
    full = DetectCore(configmod.merge(cfg, {"detect": {"tracking": False}}))
    for k in range(12):
        now = synth.moved(tags, k, seed=2)
        img = synth.render_tag_frame(now)
        got = core.detect_image(img, stamp_ns=k + 1)
        assert [m["id"] for m in got] == [m["id"] for m in full.detect_image(img)] == list(range(8))
        truth = {t.id: synth.tag_corners(t) for t in now}
        assert max(np.abs(np.array(m["corners"]) - truth[m["id"]]).max() for m in got) < 0.5
        assert core.last_counters["full_search"] == (k == 0)
    # the same ordered frames give the same detections; a stamp going back means a full search
    again = DetectCore(cfg)
    a = [again.detect_image(synth.render_tag_frame(synth.moved(tags, k, seed=2)), stamp_ns=k + 1) for k in range(3)]
    b = [DetectCore(cfg).detect_image(synth.render_tag_frame(synth.moved(tags, 0, seed=2)), stamp_ns=1)]
    assert a[0] == b[0]
    again.detect_image(synth.render_tag_frame(tags), stamp_ns=1)
    assert again.last_counters["full_search"] == 1


def test_the_sweep_is_refined_where_either_pipelines_largest_swarm_steps(monkeypatch):
    """Between a count served and the next one not (ours or the paper's), the counts between are measured, for
    both pipelines, until neighbours are within 25%; the summary reads the refined sweep."""
    from swarmlight.bench import scaling
    served = {(640, 480): (90, 40), (1920, 1080): (700, 12)}      # the largest count each serves, a size
    measured = []

    def fake(cfg, n, size, camera_frames, paper_bits):
        measured.append((size, n))
        o, p = served[size]
        ours = {"full_rate": n <= o, "full_rate_2_workers": n <= o, "full_rate_one_core": n <= o, "found": 1.0,
                "detection_frame_cpu_ms": 33.3 * n / o, "projector_stage_ms": 1.0}
        return {"markers": n, "size": list(size), "ours": ours,
                "paper": {"full_rate": n <= p, "found": 1.0, "bit_cpu_ms": 16.7 * n / p}}
    monkeypatch.setattr(scaling, "measure", fake)
    rows = scaling.run({}, (8, 16, 32, 64, 128, 256, 1024), ((640, 480), (1920, 1080)))
    assert len(measured) == len(set(measured)) == len(rows)
    counts = {s: [r["markers"] for r in rows if tuple(r["size"]) == s] for s in served}
    assert counts[(640, 480)] == [8, 16, 32, 40, 48, 64, 80, 96, 128, 256, 1024]
    assert counts[(1920, 1080)] == [8, 12, 14, 16, 32, 64, 128, 256, 512, 640, 768, 1024]
    m = scaling.summary(rows)
    assert (m["ours"], m["paper"], m["ratio"]) == (640, 40, 16.0)
    assert m["refined"] == [12, 14, 40, 48, 80, 96, 512, 640, 768]
    assert m["ours_limit"]["next"]["markers"] == 768 and m["paper_limit"]["next"]["markers"] == 48
    assert scaling.run({}, (8, 1024), ((640, 480),), refine_to=None) and scaling.between(640, 768) is None
