"""The arena frame (swarmlight/app/frame.py) against the simulated arena's TRUE camera (its lens distortion, tilt
and offset): fitted from a few reference tags, it maps tags elsewhere on the floor to their true pose; a broken
file is named with what is wrong."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from services.arena.core import ArenaCore
from swarmlight import config as configmod
from swarmlight.app.errors import NoArenaFrame
from swarmlight.app.frame import fit_arena_frame, load_arena_frame, load_reference
from swarmlight.app.swarm import camera_intrinsics
from swarmlight.calibration import embed_camera_calibration


def corners_px(core: ArenaCore, x: float, y: float, h: float) -> np.ndarray:
    core.x[0], core.y[0], core.h[0] = x, y, h
    return core.camera_pixels(core.tag_corners_world(0))


def test_fitted_on_four_tags_it_gives_the_true_pose_of_tags_elsewhere(tmp_path):
    cfg = embed_camera_calibration(configmod.load(sets=["arena.robots=1"]))
    core = ArenaCore(cfg)
    w, h = core.floor_w, core.floor_h
    refs = [(0.15 * w, 0.15 * h), (0.85 * w, 0.15 * h), (0.85 * w, 0.85 * h), (0.15 * w, 0.85 * h)]
    pairs = [(corners_px(core, x, y, 0.3), (x, y)) for x, y in refs]
    frame = fit_arena_frame(pairs, *camera_intrinsics(cfg), floor=(0, 0, w, h))
    assert frame.rms_m < 1e-4
    rng = np.random.default_rng(2)
    errs, herrs = [], []
    for _ in range(50):
        x, y, hd = rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h, rng.uniform(-math.pi, math.pi)
        p = frame.pose(corners_px(core, x, y, hd), 0)
        errs.append(math.hypot(p.x_m - x, p.y_m - y))
        herrs.append(abs(math.atan2(math.sin(p.heading_rad - hd), math.cos(p.heading_rad - hd))))
    assert max(errs) < 0.002 and max(herrs) < math.radians(1), (max(errs), max(herrs))
    # saved and read back: the same mapping
    frame.save(tmp_path / "arena.json")
    again = load_arena_frame(tmp_path / "arena.json")
    c = corners_px(core, 0.4 * w, 0.6 * h, 1.0)
    assert again.pose(c, 0) == frame.pose(c, 0)


def test_broken_files_are_named_with_what_is_wrong(tmp_path):
    with pytest.raises(NoArenaFrame, match="does not exist"):
        load_arena_frame(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(NoArenaFrame, match="bad.json is not valid JSON"):
        load_arena_frame(tmp_path / "bad.json")
    (tmp_path / "short.json").write_text(json.dumps({"homography": [1, 2]}))
    with pytest.raises(NoArenaFrame, match="short.json: not an arena frame"):
        load_arena_frame(tmp_path / "short.json")
    (tmp_path / "ref.json").write_text(json.dumps({"tags": {"3": [0.1]}, "floor_m": [1, 1]}))
    with pytest.raises(NoArenaFrame, match="tag 3 needs"):
        load_reference(tmp_path / "ref.json")
    with pytest.raises(NoArenaFrame, match="at least 4"):
        fit_arena_frame([(np.zeros((4, 2)), (0.1, 0.1))], np.eye(3), [], (640, 480), (0, 0, 1, 1))


def test_the_frame_from_the_truth_with_fewer_than_four_robots():
    """Swarm fits the simulated arena's frame from the tags it sees and where the truth says they are. With 4
    robots or more, their centres; with fewer (the centres of robots that stand are the same point in every
    frame: fewer than the homography's 4), each tag's 4 corners from its true pose. Poses of tags elsewhere on the
    floor, against their truth (the corners as the arena's camera sees them, with 0.1 px of noise: detect's corners are
    sub-pixel). One tag's corners are a small base: one robot's frame is worse (within 2 cm) than two robots' (1 cm) or
    four's (tests/test_app_swarm.py)."""
    from swarmlight.app.swarm import Swarm
    rng = np.random.default_rng(7)
    for n in (1, 2):
        cfg = embed_camera_calibration(configmod.load(sets=[f"arena.robots={n}"]))
        core = ArenaCore(cfg)
        w, h = core.floor_w, core.floor_h
        swarm = Swarm(sets=[f"arena.robots={n}"])
        for k in range(3):
            s = (k + 1) * 33_333_333
            swarm.core.dets[s] = {"stamp_ns": s, "markers": [
                {"id": i, "corners": (core.camera_pixels(core.tag_corners_world(i)) +
                                      rng.normal(0, 0.1, (4, 2))).tolist()} for i in range(n)]}
            swarm.core.truths[s] = {"stamp_ns": s, "floor_m": [w, h], "robots": [
                {"id": i, "x_m": float(core.x[i]), "y_m": float(core.y[i]), "heading_rad": float(core.h[i])}
                for i in range(n)]}
        frame = swarm._frame_from_truth()
        assert frame is not None and frame.points == 12 * n and "corners" in frame.source
        errs = []
        for _ in range(30):
            x, y, hd = rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h, rng.uniform(-math.pi, math.pi)
            p = frame.pose(corners_px(core, x, y, hd), 0)
            errs.append(math.hypot(p.x_m - x, p.y_m - y))
        print(f"{n} robot(s): poses elsewhere within {max(errs) * 1000:.1f} mm (median {np.median(errs) * 1000:.1f})")
        assert max(errs) < (0.02 if n == 1 else 0.01), (n, max(errs))
