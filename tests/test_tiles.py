"""The tiled arena's layout, owner rule and per-tile topics (swarmlight/tiles.py, docs/tiles.md)."""
from __future__ import annotations

import pytest

from services.capture.core import CaptureCore
from swarmlight import bus, messages, tiles, topics
from swarmlight.tiles import Grid, Join, TileConfigError, hand_over, parse_layout


def test_layout_parses_and_bad_ones_say_what_is_expected():
    assert parse_layout("2x2") == (2, 2) and parse_layout(" 3X1 ") == (3, 1)
    assert parse_layout("") is None and parse_layout(None) is None
    for bad in ("2x", "x2", "0x2", "2*2", "two"):
        with pytest.raises(TileConfigError, match="CxR"):
            parse_layout(bad)


def test_cells_cover_the_floor_once_and_fields_overlap_by_the_overlap():
    g = Grid(3, 2, 1.5, 1.0, 0.2).check(0.05)
    cells = [g.cell(k) for k in range(g.count)]
    assert abs(sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in cells) - 1.5 * 1.0) < 1e-12
    assert cells[0] == (0.0, 0.0, 0.5, 0.5) and cells[4] == (0.5, 0.5, 1.0, 1.0)
    assert g.field(0) == (0.0, 0.0, 0.7, 0.7)               # never past the floor's edge
    assert g.field(4) == pytest.approx((0.3, 0.3, 1.2, 1.0))
    assert g.tile_at(0.1, 0.1) == 0 and g.tile_at(1.4, 0.9) == 5 and g.tile_at(-1, 9) == 3
    assert g.in_overlap(0.55, 0.2) and not g.in_overlap(0.1, 0.1)
    with pytest.raises(TileConfigError, match="tiles 0..5"):
        g.cell(6)


def test_a_layout_that_cannot_work_names_what_is_wrong():
    with pytest.raises(TileConfigError, match="gap of 0.050 m"):
        Grid(2, 2, 1.0, 1.0, -0.05).check(0.05)
    with pytest.raises(TileConfigError, match="under a robot's body"):
        Grid(2, 2, 1.0, 1.0, 0.05).check(0.05)
    with pytest.raises(TileConfigError, match="swallow"):
        Grid(2, 1, 1.0, 1.0, 0.5).check(0.05)
    assert Grid(1, 1, 1.0, 1.0, 0.0).check(0.05).count == 1      # one tile needs no overlap
    with pytest.raises(TileConfigError, match="under a robot's body"):
        tiles.grid_from_config({"tiles": {"layout": "2x2", "overlap_m": 0.01}}, 1.0, 1.0, 0.05)
    assert tiles.grid_from_config({}, 1.0, 1.0, 0.05) is None


def test_the_owner_changes_between_exchanges_in_the_overlap_only():
    g = Grid(2, 1, 1.0, 0.5, 0.2).check(0.05)           # cells split at x = 0.5, overlap 0.3 .. 0.7
    assert hand_over(g, None, 0.6, 0.2, free=False) == (1, False)     # first sight: the cell it is in
    assert hand_over(g, 0, 0.4, 0.2, free=True) == (0, False)         # in its cell: kept
    assert hand_over(g, 0, 0.6, 0.2, free=False) == (0, False)        # busy in the overlap: kept
    assert hand_over(g, 0, 0.6, 0.2, free=True) == (1, False)         # free in the overlap: handed over
    assert hand_over(g, 0, 0.8, 0.2, free=False) == (1, True)         # busy, out of its owner's field: forced


def test_a_tile_stream_is_named_by_one_function_and_typed_as_its_untiled_topic():
    k = topics.tile(3, topics.DETECT_MARKERS)
    assert k == "swarm/tile/3/detect/markers" and topics.untile(k) == topics.DETECT_MARKERS
    assert topics.untile(topics.DETECT_MARKERS) == topics.DETECT_MARKERS
    assert messages.schema_name(k) == "detections" and messages.schema_name(topics.FUSE_MARKERS) == "detections"
    assert bus.qos_for(topics.tile(0, topics.ARENA_FRAME), lossless=True).congestion == "block"
    with pytest.raises(ValueError, match="untiled"):
        topics.tile(1, k)


def test_retopic_runs_a_core_unchanged_under_its_tiles_topics():
    core = tiles.Retopic(CaptureCore({"encoding": "as_received"}),
                         tiles.tile_rename(2, (topics.ARENA_FRAME, topics.CAPTURE_FRAME)))
    assert core.inputs == (topics.tile(2, topics.ARENA_FRAME),)
    assert core.outputs == (topics.tile(2, topics.CAPTURE_FRAME),)
    frame = {"stamp_ns": 5, "frame_index": 0, "width": 2, "height": 1, "encoding": "mono8", "data": b"\x00\x01"}
    out = core.step(topics.tile(2, topics.ARENA_FRAME), frame)
    assert [t for t, _ in out] == [topics.tile(2, topics.CAPTURE_FRAME)] and out[0][1]["data"] == b"\x00\x01"


def test_retopic_renames_the_early_step_and_the_clock_and_hides_what_the_core_lacks():
    from services.detect.core import DetectCore
    from services.protocol.core import ProtocolCore
    det = tiles.Retopic(DetectCore({}), tiles.tile_rename(1, tiles.TILE_KEYS["detect"]))
    frame = {"stamp_ns": 5, "frame_index": 0, "width": 8, "height": 8, "encoding": "mono8", "data": bytes(64)}
    leds = det.early(topics.tile(1, topics.CAPTURE_FRAME), frame)
    assert [t for t, _ in leds] == [topics.tile(1, topics.DETECT_LEDS)]
    assert not hasattr(tiles.Retopic(CaptureCore({}), {}), "early")
    prot = tiles.Retopic(ProtocolCore({"protocol": {}, "projector_clock": "presented"}), dict(tiles.FUSED))
    assert topics.FUSE_MARKERS in prot.clock[1] and topics.DETECT_MARKERS not in prot.clock[1]
    assert tiles.Retopic(ProtocolCore({"lockstep": True}), dict(tiles.FUSED)).clock is None


def test_a_dead_tile_owns_nobody_its_robots_pass_to_a_live_tile_that_lights_them():
    g = Grid(2, 1, 1.0, 0.5, 0.2).check(0.05)           # cells split at x = 0.5, overlap 0.3 .. 0.7
    dead = {1}
    assert hand_over(g, 1, 0.6, 0.2, free=True, absent=dead) == (0, False)      # in tile 0's field: tile 0's
    assert hand_over(g, 1, 0.6, 0.2, free=False, absent=dead) == (0, True)      # busy: its exchange is lost
    assert hand_over(g, 1, 0.9, 0.2, free=True, absent=dead) == (1, False)      # no live tile reaches it: kept
    assert hand_over(g, 0, 0.6, 0.2, free=True, absent=dead) == (0, False)      # never passed to a dead tile
    assert hand_over(g, None, 0.6, 0.2, free=True, absent=dead) == (0, False)


def test_the_join_waits_for_every_tile_then_a_stall_leaves_a_dead_one_out_until_it_gives_again():
    j = Join(3)
    assert j.add(0, 10, "a") == [] and j.add(1, 10, "b") == []
    assert j.add(2, 10, "c") == [(10, {0: "a", 1: "b", 2: "c"})] and j.partial == 0
    assert j.add(0, 20, "a") == [] and j.add(1, 20, "b") == [] and j.waiting
    assert j.stall() == [(20, {0: "a", 1: "b"})] and j.absent == {2} and j.partial == 1
    assert j.add(0, 30, "a") == [] and j.add(1, 30, "b") == [(30, {0: "a", 1: "b"})]      # 2 is not waited for
    assert j.add(2, 30, "c") == [] and j.late == 1 and j.absent == set()   # back, late for 30: waited for from 40
    assert j.add(0, 40, "a") == [] and j.add(1, 40, "b") == []
    assert j.add(2, 40, "c") == [(40, {0: "a", 1: "b", 2: "c"})]


def test_the_join_lets_a_tile_skip_a_key_and_holds_at_most_held_keys():
    j = Join(2)
    assert j.add(0, 1, "a") == []
    assert j.add(1, 2, "b") == [(1, {0: "a"})]             # tile 1 skipped key 1: it has nothing of it
    assert j.add(0, 2, "a") == [(2, {0: "a", 1: "b"})]
    view = Join(2, held=2)
    assert view.add(0, 1, "a") == [] and view.add(0, 2, "a") == []
    assert view.add(0, 3, "a") == [(1, {0: "a"}), (2, {0: "a"}), (3, {0: "a"})] and view.absent == {1}
