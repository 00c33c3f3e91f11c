"""The simulated arena with tiles: a camera and a projector a tile, each its own mount, their light summed
(services/arena/tiled.py)."""
from __future__ import annotations

import numpy as np
import pytest

from services.arena.core import ArenaCore, core_config
from services.arena.tiled import TiledArenaCore, TiledArenaError, arena_core
from swarmlight import config as configmod, topics
from swarmlight.calibration import embed_camera_calibration
from swarmlight.frames import decode_frame
from swarmlight.tiles import TileConfigError


def conf(*sets: str) -> dict:
    return core_config(embed_camera_calibration(configmod.load(None, ["tiles.layout=2x2", "arena.robots=16",
                                                                        *sets])))


@pytest.fixture(scope="module")
def arena() -> TiledArenaCore:
    return arena_core(conf())


def frame(j: int, k: int, spots=()) -> dict:
    return {"stamp_ns": 0, "frame_index": k, "width": 1024, "height": 768, "spots": list(spots)}


def test_untiled_config_gives_the_single_arena():
    a = arena_core(core_config(embed_camera_calibration(configmod.load(None, ["arena.robots=2"]))))
    assert type(a) is ArenaCore and "tiles" not in core_config(configmod.load(None, []))


def test_each_tile_has_its_own_camera_and_projector_seeing_its_whole_field(arena):
    assert arena.grid.count == 4 and len(arena.cameras) == len(arena.projectors) == 4
    assert arena.inputs[:4] == tuple(topics.tile(j, topics.PROJECT_FRAME) for j in range(4))
    centres = [tuple(np.round(-c.R.T @ c.t, 4)) for c in arena.cameras]
    assert len(set(centres)) == 4
    yaws = {round(float(np.arctan2(c.R[0, 1], c.R[0, 0])), 4) for c in arena.cameras}
    assert len(yaws) == 4                                   # every mount its own draw
    for k in range(4):
        x0, y0, x1, y1 = arena.grid.field(k)
        corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)
        uv = arena.tile_camera_pixels(k, corners)
        assert np.all((uv >= 0) & (uv < [640, 480])), (k, uv)
        pp = arena.projectors[k].project(corners)
        assert np.all((pp >= 0) & (pp < [1024, 768])), (k, pp)


def test_light_adds_over_projectors_and_each_camera_sees_every_projector_reaching_it(arena):
    white = np.full((768, 1024), 255, np.uint8)
    dark = np.zeros_like(white)
    one = arena.tiles_light((white, dark, dark, dark))
    every = arena.tiles_light((white,) * 4)
    in_0 = np.array([arena.grid.in_field(0, x, y) for x, y in zip(arena.x, arena.y)])
    both = np.array([arena.grid.in_overlap(x, y) for x, y in zip(arena.x, arena.y)])
    x1, y1 = arena.grid.field(0)[2:]
    far = (arena.x > x1 + 0.15) | (arena.y > y1 + 0.15)         # well beyond projector 0's image
    assert far.any() and np.all(one[far] == 0) and np.all(one[in_0] > 0.99)
    assert np.all(every >= one) and np.all(every[both] > 1.99)          # an overlap's panel: two projectors' light
    lit = arena.render_tile_view(1, 0, white).astype(float).mean()      # camera 1 sees projector 0 on its left part
    off = arena.render_tile_view(1, 0, dark).astype(float).mean()
    own = arena.render_tile_view(1, 1, white).astype(float).mean()
    assert off < lit < own


def test_a_projector_frame_is_applied_once_every_projector_sent_it():
    a = arena_core(conf())
    out = []
    for k in range(2):                    # camera frame 1 is at 1/30 s: after projector frames 0 and 1
        for j in range(3):
            assert a.step(topics.tile(j, topics.PROJECT_FRAME), frame(j, k)) == []
        out += a.step(topics.tile(3, topics.PROJECT_FRAME), frame(3, k))
    assert [t for t, _ in out] == [topics.tile(c, topics.ARENA_FRAME) for c in range(4)] + [topics.ARENA_TRUTH]
    assert all(decode_frame(m).shape == (480, 640, 3) for t, m in out[:4])
    assert a.counters["frames_applied"] == 2


def test_a_projector_whose_host_died_is_dark_from_a_stall_until_its_frames_come_again():
    a = arena_core(conf())
    for j in range(3):                    # projector 3 never sends frame 0
        assert a.step(topics.tile(j, topics.PROJECT_FRAME), frame(j, 0)) == []
    assert a.waiting and a.step(topics.ARENA_STALL, {}) == [] and a.counters["frames_applied"] == 1
    out = []
    for j in range(3):                    # frame 1 needs only the three live ones: camera frame 1 goes out
        out += a.step(topics.tile(j, topics.PROJECT_FRAME), frame(j, 1))
    assert [t for t, _ in out] == [topics.tile(c, topics.ARENA_FRAME) for c in range(4)] + [topics.ARENA_TRUTH]
    assert a.step(topics.tile(3, topics.PROJECT_FRAME), frame(3, 1)) == []      # back, late for 1
    for j in range(3):
        assert a.step(topics.tile(j, topics.PROJECT_FRAME), frame(j, 2)) == []   # waited for again
    a.step(topics.tile(3, topics.PROJECT_FRAME), frame(3, 2))
    assert a.counters["frames_applied"] == 3 and a.counters["frames_without_a_projector"] == 2
    with pytest.raises(ValueError, match="1024x768"):        # a frame of the wrong size is refused, as untiled
        a.step(topics.tile(0, topics.PROJECT_FRAME), {**frame(0, 3), "width": 800})


def test_a_tiling_that_cannot_work_is_refused_with_its_reason():
    with pytest.raises(TileConfigError, match="under a robot's body"):
        arena_core(conf("tiles.overlap_m=0.05"))
    with pytest.raises(TileConfigError, match="CxR"):
        arena_core(conf("tiles.layout=2by2"))
    with pytest.raises(TiledArenaError, match="lockstep"):
        arena_core({**conf(), "realtime": True})
