"""`swarmlight up --sim --tiles 2x2`: a tiled arena as real processes over real zenoh (its own loopback port), in
lockstep: four captures, detects and projects, fuse, protocol, mission, the arena and the recorder."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from swarmlight import recording, tiles, topics
from swarmlight.replaycheck import check_recording
from swarmlight.tilesummary import tile_figures

from conftest import ROOT

pytestmark = pytest.mark.integration


def test_a_tiled_arena_runs_as_processes_and_replays(tmp_path):
    rec, summ = tmp_path / "s.mcap", tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--sim", "--tiles", "2x2", "--robots", "16",
                        "--duration", "2", "--no-view", "--record", str(rec), "--summary", str(summ),
                        "--logs", str(tmp_path / "logs")], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "17 services live" in p.stderr and (tmp_path / "logs" / "tiles.json").is_file()
    t = json.loads(summ.read_text())["total"]
    assert t["robots"] == 16 and t["commands_wrong"] == 0 and t["packets_failed"] == 0 and t["packets_acked"] >= 15
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))]
    names = {tp for tp, _ in msgs}
    assert {topics.tile(k, topics.DETECT_MARKERS) for k in range(4)} <= names and topics.FUSE_MARKERS in names
    truth = next(m for tp, m in msgs if tp == topics.ARENA_TRUTH)
    grid = tiles.Grid(2, 2, *truth["floor_m"], tiles.DEFAULTS["overlap_m"])
    f = tile_figures(msgs, grid)
    assert f["counted_twice"] == 0 and f["commands_on_two_tiles"] == 0 and f["spots_off_their_tile"] == 0
    assert f["spots_shown"] > 50 and f["pose_err_mm"]["max"] < 5.0
    rep = check_recording(str(rec))
    assert rep["ok"] and {"fuse", "detect-3", "project-0", "arena"} <= set(rep["cores"]), rep["cores"]


def test_a_bad_tiling_is_refused_before_anything_starts(tmp_path):
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--sim", "--tiles", "2by2", "--no-view",
                        "--no-record"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--tiles 2by2" in p.stderr and "CxR" in p.stderr


def test_tile_hosts_and_a_pc_make_one_tiled_arena(tmp_path):
    """`up --role pc` (the arena, fuse, protocol, mission, the recorder) and four `up --role tile:K`, each its own
    router, joined over loopback TCP as hosts are: the same loop as one `up`."""
    from swarmlight.procs import free_port
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec, summ = tmp_path / "pc.mcap", tmp_path / "pc.json"
    common = [sys.executable, "-m", "swarmlight.cli", "up", "--sim", "--tiles", "2x2", "--robots", "16",
              "--duration", "2", "--no-view"]
    pc = subprocess.Popen([*common, "--role", "pc", "--listen", ep, "--record", str(rec), "--summary", str(summ),
                           "--logs", str(tmp_path / "pc")], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    hosts = [subprocess.Popen([*common, "--role", f"tile:{k}", "--connect", ep, "--no-record",
                               "--logs", str(tmp_path / f"tile{k}")], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for k in range(4)]
    try:
        out = pc.communicate(timeout=300)[0]
        assert pc.returncode == 0, out
        for h in hosts:
            assert h.wait(timeout=60) == 0, h.communicate()[0]
    finally:
        for p in [pc, *hosts]:
            if p.poll() is None:
                p.kill()
    t = json.loads(summ.read_text())["total"]
    assert t["robots"] == 16 and t["commands_wrong"] == 0 and t["packets_acked"] >= 15
    sources = {m.message().get("source") for m in recording.read(str(rec)) if m.topic.startswith(topics.TILE_PREFIX)}
    assert {"detect-0", "detect-3", "project-2", "capture-1"} <= sources
