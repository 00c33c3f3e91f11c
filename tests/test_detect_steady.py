"""Tracking's cost bounded in a steady run (issue 30: each tile's detect within its camera period on every frame):
no frame after the first is a whole search. A tag lost is searched for round where it was lost, the next frame; a
tag the tracker fails is followed by its optical flow before a window's search; the search for new tags takes one
band of the frame at a time ([detect] search_slices)."""
import cv2
import numpy as np

from services.arena.tiled import TiledArenaCore
from services.detect import synth, tracking
from services.detect.core import DetectCore, core_config as detect_cc
from swarmlight import config as configmod
from swarmlight.bench import tiled
from swarmlight.bench.detection import score
from swarmlight.calibration import embed_camera_calibration


def tile_frames(count: int):
    """(config, count frames of tile 0 of `up --tiles 2x2 --robots 64` as the tiled bench moves it: (image, true
    corners of every robot in its pixels, whether each is whole in view)), the search for new tags in 3 bands."""
    cfg = tiled.scene_config(64, "2x2", 5, ["detect.search_slices=3", "detect.full_search_every=6"])
    arena = TiledArenaCore(cfg)
    w, h = arena.cam_size
    out = []
    for views in tiled.frames(arena, count, 5):
        img, truth = views[0]
        whole = ((truth[..., 0] >= 0) & (truth[..., 0] < w) & (truth[..., 1] >= 0) & (truth[..., 1] < h)).all(axis=1)
        out.append((img, truth, whole))
    return cfg, out


def test_a_tag_lost_is_found_round_where_it_was_and_no_frame_after_the_first_is_a_whole_search():
    """One robot's tag covered in frames 4-6 (as its own spot's bits and its checksum colour beside it made a 3 px a
    cell tag unreadable for up to 11 frames in the 1,024-robot run): lost at 4, searched for where it was lost, found
    there at 7; every other tag in view found in every frame, none false, and no frame but the first a whole search."""
    cfg, frames = tile_frames(9)
    core = DetectCore(detect_cc(cfg))
    lost_id = None
    for k, (img, truth, whole) in enumerate(frames):
        if k == 4:
            lost_id = int(np.flatnonzero(whole)[0])
        if 4 <= k <= 6:
            img = img.copy()
            q = truth[lost_id]
            c = q.mean(axis=0)
            cv2.fillConvexPoly(img, np.round((q - c) * 1.6 + c).astype(np.int32), (60, 60, 60))
        markers = core.detections(img, k + 1, k)["markers"]
        c = core.last_counters
        got = np.array([m["id"] for m in markers], int)
        assert c["full_search"] == int(k == 0), (k, c)
        assert c["new_search"] == int(k > 0 and k % 2 == 0), (k, c)     # a band every 6 // 3 frames
        if k == 1:           # no move known yet: the tags the fine and coarse passes miss are followed by their flow
            assert c["recovered"] == 0 and c["flowed"] >= 1, c
        if k == 4:
            assert c["lost"] == 1, c
        if 4 <= k <= 6:
            assert lost_id not in got
        if k == 7:
            assert c["found_again"] == 1 and lost_id in got, c
        keep = np.flatnonzero(whole[got])
        cs = np.array([m["corners"] for m in markers], float).reshape(-1, 4, 2)
        found, false = score(got[keep], cs[keep], truth)
        assert false == 0 and found == int(whole.sum()) - int(4 <= k <= 6), (k, found, int(whole.sum()))


def test_the_search_for_new_tags_takes_one_band_of_the_frame_at_a_time_and_finds_a_tag_in_any():
    """Three bands of a 640x480 frame, one every 2 frames: each search sees a third of the frame and the overlap (a
    band's rows, never the whole frame's), and a tag that came into view is found by the band that holds it."""
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 6, "search_slices": 3}})
    tags = synth.grid_tags(8, (640, 480), seed=1)
    late = max(tags, key=lambda t: t.centre[1])          # the lowest tag comes into view at frame 3
    core = DetectCore(cfg)
    heights = []
    find = core.find_tags
    core.find_tags = lambda g, *a, **kw: (heights.append(g.shape[0]), find(g, *a, **kw))[1]
    seen = []
    for k in range(9):
        now = [t for t in synth.moved(tags, k, seed=2) if k >= 3 or t.id != late.id]
        heights.clear()
        ids = [m["id"] for m in core.detect_image(synth.render_tag_frame(now), stamp_ns=k + 1)]
        seen.append((late.id in ids, core.last_counters["new_search"], list(heights)))
    side = max(t.side_px for t in tags)
    assert seen[0][2] == [480] and all(h < 480 / 3 + 2 * tracking.QUIET_ZONE * side + 4 for s in seen[1:] for h in s[2])
    assert [s[1] for s in seen] == [0, 0, 1, 0, 1, 0, 1, 0, 1]
    # bands 0, 1, 2, 0 at frames 2, 4, 6, 8: the lowest tag is in band 2's rows only
    assert [s[0] for s in seen] == [False] * 6 + [True] * 3, seen


def test_bands_cover_the_frame_and_share_the_overlap():
    bands = [tracking.band(k, 4, 1680, 40) for k in range(4)]
    assert bands == [(0, 460), (380, 880), (800, 1300), (1220, 1680)]
    assert tracking.band(0, 1, 1680, 40) == (0, 1680)


def test_a_tags_optical_flow_puts_its_last_corners_where_it_moved():
    tags = synth.grid_tags(4, (640, 480), side_px=24, seed=1)
    a = cv2.cvtColor(synth.render_tag_frame(tags), cv2.COLOR_BGR2GRAY)
    moved = [synth.SynthTag(t.id, (t.centre[0] + 5.0, t.centre[1] - 3.0), t.side_px, t.angle_rad) for t in tags]
    b = cv2.cvtColor(synth.render_tag_frame(moved), cv2.COLOR_BGR2GRAY)
    last = np.array([synth.tag_corners(t) for t in tags])
    assert np.abs(tracking.flow(a, b, last) - (last + (5.0, -3.0))).max() < 0.5


def test_a_tags_window_is_searched_upsampled_where_its_tags_are_small_whatever_the_frames_size():
    """A frame over upsample_max_pixels is not searched upsampled whole (its cost), but the window round a tag the
    tracker missed is: in the 1,024-robot scene's 2986x1680 frames, 5x5 tags of ~21 px (3 px a cell) were found at the
    frame's scale only now and then, and robots 75, 350, 626 and 921 of `tools/tiles_run.py --robots 1024 --seed 5`,
    once lost by the tracker, stayed unseen for up to 20 frames (their window found each upsampled, docs/tiles.md)."""
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 1000, "upsample_max_pixels": 100_000}})
    tags = synth.grid_tags(6, (640, 480), side_px=20, seed=1)
    img = synth.render_tag_frame(tags)
    core = DetectCore(cfg)
    core.detect_image(img, stamp_ns=1)
    ids, corners, size = core._tracks
    searched = []
    search = core._search
    core._search = lambda g: (searched.append(g.shape[:2]), search(g))[1]
    moved = corners.copy()
    moved[0] += 0.6 * float(tracking.geo.side_px(corners[:1])[0])     # the tracker misses tag 0 there, its window not
    core._tracks, core._prev_tracks = (ids, moved, size), None
    got = [m["id"] for m in core.detect_image(img, stamp_ns=2)]
    assert int(ids[0]) in got and core.last_counters["recovered"] == 1, core.last_counters
    assert searched and max(h for h, w in searched) > 100           # the window (~70 px and its pad) upsampled twice


def test_the_search_that_starts_tracking_is_upsampled_whatever_the_frames_size():
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "upsample_max_pixels": 100_000}})
    core = DetectCore(cfg)
    searched = []
    search = core._search
    core._search = lambda g: (searched.append(g.shape[:2]), search(g))[1]
    img = synth.render_tag_frame(synth.grid_tags(6, (640, 480), side_px=20, seed=1))
    assert len(core.detect_image(img, stamp_ns=1)) == 6
    assert searched == [(480, 640), (960, 1280)]
    searched.clear()
    core.detect_image(img)                       # a search of one image alone: as the limit says
    assert searched == [(480, 640)]
