"""`swarmlight up --sim --tiles 2x2`: a tiled arena as real processes over real zenoh (its own loopback port), in
lockstep: four captures, detects and projects, fuse, protocol, mission, the arena, the recorder and the live view
(its page's pictures pulled as the page pulls them: the cameras as one mosaic); its recording replayed and exported
for Foxglove."""
from __future__ import annotations

import base64
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from swarmlight import recording, tiles, topics
from swarmlight.mosaic import SEAM_BGR
from swarmlight.replaycheck import check_recording
from swarmlight.tilesummary import tile_figures

from conftest import ROOT, Procs, free_port, wait_until
from test_foxglove_schemas import validate_all
from test_view import pictures

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One tiled `up` (16 robots, 3 simulated s) with its live view, recorded: its page's pictures pulled as the page
    pulls them while it runs."""
    tmp = tmp_path_factory.mktemp("tiles")
    ps = Procs(tmp)
    ep, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    rec, summ = tmp / "s.mcap", tmp / "s.json"
    up = ps.swarmlight("up", "--sim", "--tiles", "2x2", "--robots", "16", "--seed", "1", "--listen", ep,
                       "--duration", "3", "--record", str(rec), "--summary", str(summ), "--view-port", str(port),
                       "--logs", str(tmp / "logs"))
    try:
        wait_until(lambda: "up: live view at" in ps.output(up) or up.poll() is not None, 240, 0.5, "up")
        assert up.poll() is None, ps.output(up)
        got = pictures(port, 6)
        assert up.wait(300) == 0, ps.output(up)
        out = ps.output(up)
    finally:
        ps.close()
    cal = tiles.read_calibration({"tiles": {"layout": "2x2", "calibration": str(tmp / "logs" / "tiles.json")}})
    return {"tmp": tmp, "rec": rec, "summary": json.loads(summ.read_text()), "pictures": got, "cal": cal,
            "output": out}


def test_a_tiled_arena_runs_as_processes_and_replays(session):
    rec = session["rec"]
    assert "18 services live" in session["output"], session["output"]       # 17 and the live view
    t = session["summary"]["total"]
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


def test_the_page_shows_the_four_cameras_as_one_mosaic_with_its_seams_and_every_robot(session):
    """The live view of a tiled arena: one mosaic of the four cameras (swarmlight/mosaic.py) with its seams, fuse's
    robots drawn where the picture shows their tags."""
    fw, fh = session["cal"]["floor_m"]
    got = session["pictures"]
    meta, jpeg = next((m, j) for m, j in reversed(got) if m["overlay"])
    (session["tmp"] / "mosaic.jpg").write_bytes(jpeg)
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert (meta["width"], meta["height"]) == (1280, round(fh * 1280 / fw)) == (img.shape[1], img.shape[0])
    # the seams: the cells' borders at half the width and half the height, in the seam colour (yellow: red and green
    # well over blue, as JPEG leaves a 2 px line of it)
    b, g, r = (img[..., i].astype(int) for i in range(3))
    near = (r - b > 60) & (g - b > 50)
    assert SEAM_BGR[2] - SEAM_BGR[0] > 60
    assert near[:, 638:642].any(axis=1).mean() > 0.9 and near[meta["height"] // 2 - 2:meta["height"] // 2 + 2,
                                                               :].any(axis=0).mean() > 0.9
    markers = meta["overlay"]["markers"]
    assert len({m["id"] for m in markers}) >= 14 and (meta["overlay"]["width"], meta["overlay"]["height"]) == \
        (meta["width"], meta["height"])
    # each robot drawn where the picture shows a tag: the picture is dark (a tag's black cells) at its centre's
    # ring and bright (its white quiet zone) round it, far from every other robot
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(int)
    for m in markers:
        c = np.asarray(m["corners"], float)
        x0, y0 = np.floor(c.min(axis=0)).astype(int)
        x1, y1 = np.ceil(c.max(axis=0)).astype(int)
        tag = grey[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1]
        assert tag.size and tag.min() < 80 and tag.max() > 150, (m["id"], tag.min(), tag.max())



def test_its_recording_exported_for_foxglove_has_the_mosaic(session):
    """`export --foxglove` of the tiled recording: the same mosaic a camera frame, fuse's robots annotated on it."""
    tmp_path, rec = session["tmp"], session["rec"]
    meta = next(m for m, _ in reversed(session["pictures"]) if m["overlay"])
    fox = tmp_path / "fox.mcap"
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "export", str(rec), "--foxglove", str(fox)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    with open(fox, "rb") as f:
        out = [(ch.topic, sch.name, json.loads(msg.data)) for sch, ch, msg in make_reader(f).iter_messages()
               if ch.topic.startswith("swarm/mosaic")]
    images = [d for t, _, d in out if t == "swarm/mosaic"]
    notes = [d for t, _, d in out if t == "swarm/mosaic/annotations"]
    # valid by Foxglove's own schemas (npm's @foxglove/schemas), the last of each
    last = {t: (n, d) for t, n, d in out}
    assert set(validate_all(list(last.values()))) == {"foxglove.CompressedImage", "foxglove.ImageAnnotations",
                                                      "foxglove.SceneUpdate"}
    assert len(images) >= 60 and len(notes) >= len(images) - 4
    first = cv2.imdecode(np.frombuffer(base64.b64decode(images[-1]["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert first.shape[:2] == (meta["height"], meta["width"])
    assert all(p["x"] <= meta["width"] and p["y"] <= meta["height"] for n in notes[-3:] for q in n["points"]
               for p in q["points"])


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
