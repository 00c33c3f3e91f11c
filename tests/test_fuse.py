"""Fuse's core: the tiles' detections as one set of robots in the mosaic frame (services/fuse/core.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.fuse.core import FuseConfigError, FuseCore, core_config
from swarmlight import topics

W, H = 640, 480
# two cameras side by side, 1 mm a pixel: camera 0 sees x 0..0.64 m, camera 1 x 0.4..1.04 m (0.24 m overlap)
CAM_TO_FLOOR = [np.diag([1e-3, 1e-3, 1.0]), np.array([[1e-3, 0, 0.4], [0, 1e-3, 0], [0, 0, 1]])]


def core(margin: float = 8.0, confirm: int = 1) -> FuseCore:
    return FuseCore(core_config({"fuse": {"view_margin_px": margin, "confirm_frames": confirm}}, CAM_TO_FLOOR,
                                [1.04, 0.48]))


def marker(rid: int, cx: float, cy: float, side: float = 20.0) -> dict:
    h = side / 2
    corners = [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]
    outline = [[cx + 5 * math.cos(a), cy + 30 + 5 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 8,
                                                                                      endpoint=False)]
    return {"id": rid, "corners": corners, "centre": [cx, cy], "heading_rad": -math.pi / 2, "pose": None,
            "spot": {"centre": [cx, cy + 30], "outline": outline, "panel_radius": 4.0},
            "led": {"rgb": [0, 255, 0], "colour": "green", "confidence": 0.9, "centre": [cx, cy - 15]}}


def dets(stamp: int, markers: list[dict]) -> dict:
    return {"stamp_ns": stamp, "frame_stamp_ns": stamp, "frame_index": stamp // 10, "width": W, "height": H,
            "dictionary": "DICT_4X4_50", "markers": markers}


def at_floor(x_m: float, y_m: float, k: int) -> tuple[float, float]:
    """Where camera k sees floor point (x, y)."""
    p = np.linalg.inv(CAM_TO_FLOOR[k]) @ [x_m, y_m, 1.0]
    return float(p[0] / p[2]), float(p[1] / p[2])


def fuse(c: FuseCore, stamp: int, robots: dict[int, tuple[float, float]]) -> dict:
    """Each robot (x, y m) as every camera that has it in its image sees it; the fused message."""
    out = []
    for k in range(2):
        ms = [marker(r, *at_floor(x, y, k)) for r, (x, y) in robots.items()
              if 10 <= at_floor(x, y, k)[0] <= W - 10]
        out += c.step(topics.tile(k, topics.DETECT_MARKERS), dets(stamp, ms))
    assert [t for t, _ in out] == [topics.FUSE_MARKERS]
    return out[0][1]


def test_waits_for_every_tile_and_answers_a_stamp_again_as_before():
    c = core()
    assert c.step(topics.tile(1, topics.DETECT_MARKERS), dets(10, [marker(1, 100, 100)])) == []
    out = c.step(topics.tile(0, topics.DETECT_MARKERS), dets(10, []))
    assert len(out) == 1 and out[0][1]["width"] == 1040 and out[0][1]["height"] == 480
    assert c.step(topics.tile(0, topics.DETECT_MARKERS), dets(10, [])) == out       # a re-sent frame
    assert c.step(topics.tile(0, topics.DETECT_MARKERS), dets(0, [])) == []         # older: nothing


def test_a_dead_tile_is_fused_without_at_a_stall_and_waited_for_again_once_it_answers():
    c = core()
    d0, d1 = topics.tile(0, topics.DETECT_MARKERS), topics.tile(1, topics.DETECT_MARKERS)
    assert c.step(d0, dets(10, [marker(1, 100, 100)])) == [] and c.waiting
    (t, m), = c.step(topics.FUSE_STALL, {})                       # tile 1's host died: stamp 10 without it
    assert t == topics.FUSE_MARKERS and m["tiles_absent"] == [1] and [x["id"] for x in m["markers"]] == [1]
    assert c.step(topics.FUSE_STALL, {}) == [] and not c.waiting
    assert c.step(d0, dets(20, []))[0][1]["tiles_absent"] == [1]  # not waited for
    assert c.step(d1, dets(20, [])) == []                         # back (late for 20) ...
    assert c.step(d0, dets(30, [])) == []                         # ... and waited for again
    assert c.step(d1, dets(30, []))[0][1]["tiles_absent"] == []
    assert c.counters["frames_without_a_tile"] == 2 and c.counters["stalls"] == 2


def test_a_robot_in_the_overlap_is_counted_once_from_the_better_view_in_the_mosaic_frame():
    c = core()
    m = fuse(c, 10, {1: (0.45, 0.2), 2: (0.1, 0.1), 3: (0.6, 0.3)})
    assert [x["id"] for x in m["markers"]] == [1, 2, 3]                 # ids once each, in order
    by = {x["id"]: x for x in m["markers"]}
    # 0.45 m: 10 px from camera 1's left edge, 190 px from camera 0's right: camera 0's view
    assert by[1]["tile"] == 0 and by[1]["views"] == 2 and by[2]["views"] == 1
    assert by[3]["tile"] == 1                                           # 0.6 m: farther inside camera 1
    assert by[1]["centre"] == pytest.approx([450.0, 200.0]) and by[3]["centre"] == pytest.approx([600.0, 300.0])
    assert by[1]["pose"]["x_m"] == pytest.approx(0.45) and by[1]["pose"]["y_m"] == pytest.approx(0.2)
    assert by[1]["spot"]["centre"] == pytest.approx([450.0, 230.0]) and by[1]["spot"]["panel_radius"] == 4.0
    assert by[1]["led"]["centre"] == pytest.approx([450.0, 185.0]) and by[1]["led"]["colour"] == "green"
    # heading: centre -> top edge's midpoint, -y in these pixels
    assert by[1]["heading_rad"] == pytest.approx(-math.pi / 2)
    assert c.counters["in_overlap"] == 2


def test_a_track_crosses_the_seam_once_and_keeps_its_view_until_another_is_clearly_better():
    c = core(margin=40.0)
    tiles_seen, xs = [], []
    for i, x in enumerate(np.arange(0.30, 0.80, 0.01)):          # across the overlap, 1 cm a frame
        m = fuse(c, 10 * (i + 1), {7: (float(x), 0.2)})
        assert len(m["markers"]) == 1
        tiles_seen.append(m["markers"][0]["tile"])
        xs.append(m["markers"][0]["pose"]["x_m"])
    assert tiles_seen[0] == 0 and tiles_seen[-1] == 1
    switch = tiles_seen.index(1)
    assert set(tiles_seen[switch:]) == {1} and c.counters["view_switches"] == 1      # one switch, never back
    # the views' edge distances are equal at x = 0.52 m; the margin keeps camera 0 until 40 px past it
    assert xs[switch] == pytest.approx(0.54, abs=0.006)
    assert np.allclose(np.diff(xs), 0.01)                               # the track moves on, no jump


def test_bad_config_says_what_is_missing():
    with pytest.raises(FuseConfigError, match="tiles is empty"):
        FuseCore({"fuse": {"tiles": [], "floor_m": [1, 1]}})
    with pytest.raises(FuseConfigError, match="3x3"):
        FuseCore({"fuse": {"tiles": [{"homography": [1, 2]}], "floor_m": [1, 1]}})
    with pytest.raises(FuseConfigError, match="floor_m"):
        FuseCore({"fuse": {"tiles": [{"homography": np.eye(3).tolist()}]}})


def test_a_new_id_is_a_robot_from_its_second_frame_running_and_a_one_frame_false_decode_never():
    c = core(confirm=2)
    ids = [[x["id"] for x in fuse(c, 10 * (i + 1), robots)["markers"]] for i, robots in enumerate([
        {1: (0.1, 0.1), 823: (0.3, 0.3)},     # robot 1 new; 823 a false decode, this frame alone
        {1: (0.1, 0.1)},                      # robot 1 seen again: a robot
        {},                                   # missed a frame ...
        {1: (0.1, 0.1), 2: (0.5, 0.2)},       # ... back at once (confirmed); robot 2 new, held a frame
        {1: (0.1, 0.1), 2: (0.5, 0.2)}])]
    assert ids == [[], [1], [], [1], [1, 2]]
    assert c.counters["held_unconfirmed"] == 3
