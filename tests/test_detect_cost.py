"""What detection's cost cuts keep (issue 13, the cost at 256 tags 1920x1080): the batched pose of a frame with a
degenerate tag in it, the search for new tags meeting nothing where the tracked ones are, a tag that stops
tracked without a search, and the quiet zone's median."""
from __future__ import annotations

import math

import cv2
import numpy as np

from services.detect import geometry as geo
from services.detect import synth, tracking
from services.detect.core import DetectCore
from swarmlight import config as configmod
from swarmlight.calibration import aruco_dictionary, embed_camera_calibration


def test_a_degenerate_tag_leaves_the_other_tags_poses():
    k, dist = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5)
    solver = geo.PoseSolver(k, dist)
    rng = np.random.default_rng(4)
    h = 0.02
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    quads = []
    for _ in range(24):                     # more than PoseSolver.BATCH_MIN: the batched IPPE
        a = rng.uniform(-3, 3)
        r = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        pts = obj @ r.T + [rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 0.0]
        quads.append(cv2.projectPoints(pts, np.array([math.pi + 0.2, 0.1, 0]), np.array([0, 0, 1.0]), k, dist)[0]
                     .reshape(4, 2))
    quads = np.array(quads)
    quads[5] = quads[5, 0]                  # four corners at one point
    got = solver.pose_array(quads, np.full(24, 0.04))
    assert np.isnan(got[5]).all()
    others = np.delete(np.arange(24), 5)
    ref = solver.pnp_array(quads[others], np.full(23, 0.04))
    d = got[others] - ref
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(d).max() < 1e-7


def test_the_search_for_new_tags_meets_no_candidate_where_the_tracked_tags_are():
    """mask_tags fills each tag and its white quiet zone with the level around it: ArUco finds no quad there to
    warp and reject (a white square left on a darker floor is one), and still finds the tag left unmasked."""
    tags = synth.grid_tags(12, (640, 480), seed=3)
    gray = cv2.cvtColor(synth.render_tag_frame(tags), cv2.COLOR_BGR2GRAY)
    core = DetectCore(embed_camera_calibration(configmod.load()))
    ids, corners = core.find_tags(gray)
    assert list(ids) == list(range(12))
    masked = tracking.mask_tags(gray, corners[1:], core.codes)          # tag 0 is new: left as it is
    det = cv2.aruco.ArucoDetector(aruco_dictionary("DICT_4X4_50"), cv2.aruco.DetectorParameters())
    found, found_ids, rejected = det.detectMarkers(masked)
    assert found_ids is not None and found_ids.ravel().tolist() == [0]
    centres = corners[1:].mean(axis=1)
    side = geo.side_px(corners[1:]).max()
    for q in rejected:
        assert np.linalg.norm(centres - q.reshape(4, 2).mean(axis=0), axis=1).min() > side


def test_a_tag_that_stops_stays_tracked():
    """Tags driving 1.4 cells a frame that stop: the prediction (their last move again) is off by as much, and
    the fine refinement from their last corners keeps every one tracked, none searched for."""
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 1000}})
    core = DetectCore(cfg)
    tags = synth.grid_tags(6, (640, 480), side_px=30.0, seed=2)
    step = 1.4 * 30.0 / 6
    for k in range(6):
        s = min(k, 3) * step                                        # driving for three frames, then standing
        now = [synth.SynthTag(t.id, (t.centre[0] + s, t.centre[1] + 0.5 * s), t.side_px, t.angle_rad)
               for t in tags]
        markers = core.detect_image(synth.render_tag_frame(now), stamp_ns=k + 1)
        assert [m["id"] for m in markers] == list(range(6))
        if k >= 2:          # (the first move, from standing, is found by a search around where it was)
            c = core.last_counters
            assert (c["tracked"], c["recovered"], c["lost"], c["full_search"]) == (6, 0, 0, 0), (k, c)
        got = np.array([m["corners"] for m in markers])
        assert np.abs(got - np.array([synth.tag_corners(t) for t in now])).max() < 0.5


def test_the_quiet_zone_median_is_numpys():
    rng = np.random.default_rng(8)
    for cols in (96, 97, 1, 2):
        a = rng.integers(0, 256, (40, cols)).astype(np.float32)
        assert np.array_equal(tracking.row_median(a), np.median(a, axis=1))
