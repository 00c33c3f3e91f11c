"""The live view of a tiled arena: `up --sim --tiles 2x2` as real processes, its page's pictures pulled as the page
pulls them: one mosaic of the four cameras (swarmlight/mosaic.py) with its seams, fuse's robots drawn where the
picture shows their tags; and its recording exported for Foxglove with the same mosaic."""
from __future__ import annotations

import base64
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mcap.reader import make_reader

from swarmlight import tiles
from swarmlight.mosaic import SEAM_BGR

from conftest import ROOT, Procs, free_port, wait_until
from test_foxglove_schemas import validate_all
from test_view import pictures

pytestmark = pytest.mark.integration


def test_the_page_shows_the_four_cameras_as_one_mosaic_with_its_seams_and_every_robot(tmp_path):
    ps = Procs(tmp_path)
    ep, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    rec = tmp_path / "tiles.mcap"
    up = ps.swarmlight("up", "--sim", "--tiles", "2x2", "--robots", "16", "--seed", "1", "--listen", ep,
                       "--duration", "3", "--record", str(rec), "--view-port", str(port), "--logs",
                       str(tmp_path / "logs"))
    try:
        wait_until(lambda: "up: live view at" in ps.output(up) or up.poll() is not None, 240, 0.5, "up")
        assert up.poll() is None, ps.output(up)
        cal = tiles.read_calibration({"tiles": {"layout": "2x2", "calibration": str(tmp_path / "logs" /
                                                                                       "tiles.json")}})
        fw, fh = cal["floor_m"]
        got = pictures(port, 6)
        assert up.wait(300) == 0, ps.output(up)
    finally:
        ps.close()
    meta, jpeg = next((m, j) for m, j in reversed(got) if m["overlay"])
    (tmp_path / "mosaic.jpg").write_bytes(jpeg)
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

    # the recording for Foxglove: the same mosaic a camera frame, fuse's robots annotated on it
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
