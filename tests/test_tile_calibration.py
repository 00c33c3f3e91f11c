"""`calibrate arena --tiles`'s fit (swarmlight/app/tileframe.py) on the simulated tiled arena's first frame: reference
tags where camera 0 alone sees them, every other camera fitted through the seams, every view within 5 mm of the
truth; a camera no chain reaches is named."""
from __future__ import annotations

import numpy as np
import pytest

from services.arena.tiled import TiledArenaCore
from services.detect.core import DetectCore, core_config as detect_cc
from swarmlight import calibration as cal, config as configmod, topics
from swarmlight.app.errors import NoArenaFrame
from swarmlight.app.swarm import camera_intrinsics
from swarmlight.app.tileframe import fit_tiles
from swarmlight.frames import decode_frame
from swarmlight.tileloop import arena_config


@pytest.fixture(scope="module")
def scene():
    cfg = configmod.load(None, ["tiles.layout=2x2", "arena.robots=16"])
    arena = TiledArenaCore(arena_config(cfg))
    first = dict(arena.initial())
    full = cal.embed_camera_calibration(cfg)
    dets = [[DetectCore(detect_cc(full)).detections(decode_frame(first[topics.tile(k, topics.ARENA_FRAME)]))]
            for k in range(4)]
    truth = first[topics.ARENA_TRUTH]
    return cfg, dets, {r["id"]: (r["x_m"], r["y_m"]) for r in truth["robots"]}, truth["floor_m"]


def test_cameras_that_see_no_reference_tag_are_fitted_through_the_seams_within_5_mm(scene):
    cfg, dets, truth, floor = scene
    seen = [{m["id"] for m in d[0]["markers"]} for d in dets]
    ref = {t: truth[t] for t in sorted(seen[0] - seen[3])[:5]}      # camera 3 sees none of them
    assert len(ref) == 5 and not set(ref) & seen[3]
    fit = fit_tiles(dets, ref, *camera_intrinsics(cfg), floor)
    assert fit.via[0] == "reference" and "camera" in fit.via[3]
    for k, (f, d) in enumerate(zip(fit.frames, dets)):
        err = [np.linalg.norm(f.to_floor(m["corners"]).mean(axis=0) - truth[m["id"]]) for m in d[0]["markers"]]
        assert max(err) < 0.005, (k, max(err))                    # every view, the overlaps' included
    assert len(fit.seams) >= 4 and max(s["max_mm"] for s in fit.seams.values()) < 2.0, fit.seams
    out = fit.calibration({"cam_to_proj": ["kept"]})
    assert out["cam_to_proj"] == ["kept"] and len(out["cam_to_floor"]) == 4 and len(out["dist_coeffs"]) == 4


def test_a_camera_no_chain_reaches_is_named_with_what_it_sees(scene):
    cfg, dets, truth, floor = scene
    seen = [{m["id"] for m in d[0]["markers"]} for d in dets]
    alone = [[{**d[0], "markers": [m for m in d[0]["markers"] if m["id"] not in seen[0] | seen[1] | seen[2]]}]
             for d in dets[3:]]
    ref = {t: truth[t] for t in sorted(seen[0])[:5]}
    with pytest.raises(NoArenaFrame, match=r"reaches camera\(s\) 3 \(sees tags"):
        fit_tiles(dets[:3] + alone, ref, *camera_intrinsics(cfg), floor)
