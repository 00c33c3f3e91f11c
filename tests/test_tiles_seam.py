"""Poses across a seam (issue 30: "within 5 mm of the truth in both cameras' views after calibration"): robots
standing along both seams of a 2x2 tiled arena, out to the floor's edges (the corners of the tile cameras' images,
where the C270's lens bends most), each seen by every camera whose field holds it; every view of each, mapped to
the floor as fuse maps it (its camera's floor frame, swarmlight/tileloop.py's calibration), against the truth."""
import numpy as np
import pytest

from services.arena.tiled import TiledArenaCore
from services.detect.core import DetectCore, core_config as detect_cc
from services.fuse.core import FuseCore, core_config as fuse_cc
from swarmlight import config as configmod, tileloop, tiles, topics
from swarmlight.calibration import embed_camera_calibration
from swarmlight.frames import decode_frame

# the 256-robot tiled scene's floor and cameras (5.1 x 2.9 m, config/arena64.toml's 1280x720 a tile), 44 robots
# (as many as stand on its seams 0.26 m apart)
SCENE = ['tiles.layout="2x2"', "arena.robots=44", 'arena.robot_type="swarmbot5"', 'detect.robot_type="swarmbot5"',
         "camera.width=1280", "camera.height=720", "arena.floor_width_m=5.1", "arena.floor_height_m=2.9",
         "arena.seed=5"]


@pytest.fixture(scope="module")
def views():
    cfg = configmod.load(None, SCENE)
    full = embed_camera_calibration(cfg)
    calib = tileloop.calibrate(cfg)                # from the first frame's tags, the robots where the seed put them
    arena = TiledArenaCore(tileloop.arena_config(cfg))
    g, r = arena.grid, arena.body_r_m
    along = [(g.floor_w / 2 + dx, y) for y in np.linspace(r + 0.01, g.floor_h - r - 0.01, 12) for dx in (-0.13, 0.13)]
    across = [(x, g.floor_h / 2 + dy) for x in np.linspace(r + 0.01, g.floor_w - r - 0.01, 12) for dy in (-0.13, 0.13)]
    spots: list = []
    for p in along + across:                       # in an overlap, no two bodies touching
        if g.in_overlap(*p) and all(np.hypot(p[0] - q[0], p[1] - q[1]) > 2.5 * r for q in spots):
            spots.append(p)
    spots = spots[:arena.n]
    arena.x, arena.y = np.array([p[0] for p in spots]), np.array([p[1] for p in spots])
    arena.h = np.random.default_rng(1).uniform(-np.pi, np.pi, len(spots))
    frames = dict(arena.render_camera(arena.camera_state(0)))
    fuse = FuseCore(fuse_cc(full, calib["cam_to_floor"], calib["floor_m"], tiles.lenses(calib)))
    out = []                                       # (tile, robot, error m)
    for k in range(g.count):
        det = DetectCore(detect_cc(full))
        for m in det.detections(decode_frame(frames[topics.tile(k, topics.ARENA_FRAME)]))["markers"]:
            i = int(m["id"])
            if i < len(spots):
                x, y = fuse.frames[k].to_floor([m["centre"]])[0]
                out.append((k, i, float(np.hypot(x - arena.x[i], y - arena.y[i]))))
    return len(spots), out


def test_every_robot_on_a_seam_is_seen_by_two_cameras(views):
    n, out = views
    seen = {}
    for k, i, _ in out:
        seen.setdefault(i, set()).add(k)
    assert n >= 40 and len(seen) == n and all(len(v) >= 2 for v in seen.values())


def test_each_cameras_view_of_a_robot_on_a_seam_is_within_5_mm_of_the_truth(views):
    _, out = views
    worst = max(out, key=lambda v: v[2])
    assert worst[2] < 0.005, f"tile {worst[0]}'s view of robot {worst[1]}: {worst[2] * 1000:.2f} mm off the truth"
