"""The tiled closed loop in one process, lockstep: 16 robots over 2x2 tiles (swarmlight/tileloop.py), calibrated
as on hardware (each projector by its board through its camera, each camera to the floor by the tags it sees)."""
from __future__ import annotations

import pytest

from swarmlight import config as configmod, tileloop
from swarmlight.inprocess import run
from swarmlight.summary import summarise
from swarmlight.tilesummary import spots_off_their_tile, tile_figures, view_pose_errors


@pytest.fixture(scope="module")
def session():
    cfg = configmod.load(None, ["tiles.layout=2x2", "arena.robots=16"])
    calib = tileloop.calibrate(cfg)
    cores = tileloop.build_cores(tileloop.core_configs(cfg, calib))
    return cores, list(run(cores, 3.0)), calib


def test_every_tile_is_calibrated_from_its_own_views(session):
    _, _, calib = session
    assert len(calib["cam_to_proj"]) == len(calib["cam_to_floor"]) == 4
    assert max(calib["rms_px"]) < 1.5 and min(calib["tags"]) >= 4


def test_packets_are_acked_across_the_seams_and_none_is_wrong(session):
    cores, msgs, _ = session
    t = summarise(msgs, 60.0)["total"]
    assert t["robots"] == 16 and t["commands_wrong"] == 0 and t["packets_failed"] == 0
    assert t["packets_acked"] >= 0.9 * (t["packets_sent"] - t["packets_in_flight"]) and t["packets_acked"] >= 30
    f = tile_figures(msgs, cores["arena"].grid)
    assert f["counted_twice"] == 0 and f["tracks_lost_in_overlap"] == 0 and f["commands_on_two_tiles"] == 0
    assert f["commands_sent_in_overlap"] >= 10
    assert f["commands_sent_in_overlap_acked"] >= f["commands_sent_in_overlap"] - t["packets_in_flight"]
    assert f["pose_err_mm"]["max"] < 5.0                      # fused poses against the truth
    assert cores["protocol"].owners.counters["handoffs"] >= 1
    assert cores["fuse"].counters["in_overlap"] > 0


def test_every_cameras_own_view_of_the_robots_in_an_overlap_is_within_5_mm_of_the_truth(session):
    cores, msgs, _ = session
    to_floor = [lambda p, f=f: f.to_floor([p])[0] for f in cores["fuse"].frames]     # as fuse maps each view
    views = view_pose_errors(msgs, cores["arena"].grid, to_floor)
    assert all(v["views"] > 50 and v["max_mm"] < 5.0 for v in views), views


def test_each_projector_shows_only_its_own_robots_spots(session):
    _, msgs, _ = session
    shown, off = spots_off_their_tile(msgs)
    assert shown > 100 and off == 0


def test_a_tile_whose_camera_sees_too_few_tags_to_fit_the_floor_is_named():
    from swarmlight.calibration import CalibrationError
    cfg = configmod.load(None, ["tiles.layout=2x2", "arena.robots=2"])
    with pytest.raises(CalibrationError, match=r"tile \d: camera \d sees [01] tag"):
        tileloop.calibrate(cfg)
