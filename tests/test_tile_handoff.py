"""The handoff: the protocol gives each robot an owner tile and each entry its tile; project k shows only tile k's
(services/protocol/owners.py, services/project/core.py; docs/tiles.md)."""
from __future__ import annotations

import numpy as np

from services.project.core import ProjectCore
from services.protocol.owners import Owners

TILED = {"tiles": {"layout": "2x1", "overlap_m": 0.2}}


def dets(x_mm: float) -> dict:
    """A fused detections message (mosaic frame: mm) of robot 4 with its spot centre at x_mm, y 200 mm."""
    return {"width": 1000, "height": 500, "markers": [{"id": 4, "centre": [x_mm, 150.0],
                                                        "spot": {"centre": [x_mm, 200.0]}}]}


def entry(first: int, tile=None) -> dict:
    return {"robot": 4, "first_frame": first, "frames_per_bit": 1, "bits": [1, 0, 1], "kind": "packet",
            **({} if tile is None else {"tile": tile})}


def test_a_busy_robot_keeps_its_owner_through_the_overlap_and_a_free_one_passes():
    o = Owners(TILED)
    o.update(dets(400), horizon=0, busy=lambda r: False)
    assert o.owner == {4: 0}
    assert o.tag([entry(10)])[0]["tile"] == 0
    o.update(dets(600), horizon=11, busy=lambda r: False)      # its entry runs to frame 13: not final yet
    assert o.owner == {4: 0}
    o.update(dets(600), horizon=20, busy=lambda r: True)       # an exchange under way
    assert o.owner == {4: 0}
    o.update(dets(600), horizon=20, busy=lambda r: False)      # free, in the overlap: handed over
    assert o.owner == {4: 1} and o.counters["handoffs"] == 1
    o.update(dets(250), horizon=30, busy=lambda r: True)       # busy, out of tile 1's field (from 300 mm): forced
    assert o.owner == {4: 0} and o.counters["forced_handoffs"] == 1


def test_untiled_entries_are_left_as_they_are():
    o = Owners({})
    o.update(dets(600), horizon=0, busy=lambda r: False)
    assert not o.on and o.tag([entry(1)]) == [entry(1)]


def project(tile):
    return ProjectCore({"projector": {"width": 64, "height": 48, "refresh_hz": 60.0},
                        "homography_cam_to_proj": np.eye(3).tolist(), "lockstep": True, "tile": tile})


def test_project_k_shows_only_the_entries_of_tile_k():
    outline = [[10.0, 10.0], [20.0, 10.0], [20.0, 20.0]]
    markers = {"stamp_ns": 0, "markers": [{"id": 4, "spot": {"centre": [15, 15], "outline": outline}}]}
    shown = {}
    for tile in (0, 1, None):
        p = project(tile)
        p.step("swarm/detect/markers", markers)
        out = p.step("swarm/protocol/schedule", {"based_on_stamp_ns": 0, "horizon_frame": 4,
                                                 "entries": [entry(0, tile=1)]})
        shown[tile] = [len(m["spots"]) for _, m in out]
    assert shown[1] == [1, 1, 1, 0] and shown[0] == [0, 0, 0, 0]
    assert shown[None] == [1, 1, 1, 0]             # an untiled projector shows every entry
