"""Detection of small and degraded tags (issue 13): the authors' real frame under sensor noise, heavy JPEG,
defocus blur, rotation and gamma finds all eight tags; the arena's camera model at 3 and 4 px a cell; a spot kept
off a touching neighbour's panel, and the protocol still serving both."""
from __future__ import annotations

import cv2
import numpy as np

from services.detect import geometry as geo
from services.detect.core import DetectCore
from services.protocol.core import overlapping_spots
from swarmlight import config as configmod
from swarmlight.bench.detection import OpenCVDefaults, Ours, Scene, perturbations, score
from swarmlight.calibration import embed_camera_calibration

from swarmlight.bench.detection import SRC_IDS, SRC_IMG as SRC

PAPER_IDS = set(SRC_IDS)


def test_real_frame_perturbed_finds_all_eight_tags():
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    core = DetectCore(embed_camera_calibration(configmod.load()))
    found = {name: sorted(m["id"] for m in core.detect_image(p)) for name, p in perturbations(img)}
    assert found == {name: sorted(PAPER_IDS) for name in found}


def test_small_tags_on_the_arena_camera_model():
    """16 robots at 3 and 4 px a cell under the arena's lens, blur and noise: ours finds nearly all, with no
    false identity, and more than OpenCV's defaults."""
    for ppc, want in ((3.0, 0.9), (4.0, 0.99)):
        sc = Scene(16, ppc, seed=5)
        ours, cv = Ours(sc.cfg), OpenCVDefaults(sc.cfg["camera"]["dictionary"])
        tot = np.zeros((2, 2), int)
        for k in range(3):
            img, truth = sc.frame()
            tot[0] += score(*ours(img, k), truth)
            tot[1] += score(*cv(img, k), truth)
        assert tot[0, 1] == 0 and tot[0, 0] >= want * 48, (ppc, tot)
        assert tot[0, 0] >= tot[1, 0], (ppc, tot)


def test_touching_robots_spots_clipped_off_each_others_panels():
    """Two robots whose spots overlap: detect clips each spot off the other's panel, and the protocol's guard
    then lets both have packets; without the clip it would not."""
    side = 24.0
    r = 0.75 * side
    c = np.array([[100.0, 100.0], [100.0 + 1.7 * side, 100.0]])       # panels 1.7 sides apart, spots 1.3 r
    outl = np.stack([geo.circle(ci, 1.3 * r, 16) for ci in c])
    clipped = geo.clip_spots(c, outl, np.array([r, r]), 0.2)
    for i, j in ((0, 1), (1, 0)):
        d = np.sqrt(((clipped[i] - c[j]) ** 2).sum(axis=1)).min()
        assert d >= r * 1.0 - 1e-6                                   # no point of the spot on the other panel
        own = np.sqrt(((clipped[i] - c[i]) ** 2).sum(axis=1))
        assert own.min() >= 0.9 * r - 1e-6                            # its own panel still covered (but a sliver)

    def markers(o):
        return [{"id": k, "spot": {"centre": c[k].tolist(), "outline": o[k].tolist(), "panel_radius": r}}
                for k in range(2)]
    assert overlapping_spots(markers(outl)) == {0, 1}
    assert overlapping_spots(markers(clipped)) == set()


def test_up_picks_a_scene_the_camera_reads_or_refuses():
    """`up --sim --robots N`: the scene of N robots shows tags of at least 3 px a cell (the default arena shows 16
    robots' at 2.3), and more robots than the largest scene are refused with what to use, before anything starts."""
    import subprocess
    import sys

    from services.arena.core import ArenaCore
    from swarmlight import scenes
    from swarmlight.bench.detection import Scene as DetScene

    for n in (8, 16, 24, 64):
        path, sets = scenes.scene_for(n)
        cfg = embed_camera_calibration(configmod.load(path, [*sets, f"arena.robots={n}"]))
        assert DetScene._ppc(ArenaCore(cfg)) >= 3.0, n
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--sim", "--robots", "300", "--no-record"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--robots 300" in p.stderr and "camera.width" in p.stderr


def test_near_pairs_are_the_pairs_all_distances_give():
    """The sweep over x finds exactly the pairs (in argwhere's order) that all N^2 distances give."""
    rng = np.random.default_rng(7)
    for n in (2, 3, 40, 300):
        p = rng.uniform(0, 600, (n, 2))
        p[1] = p[0]                                      # a point twice: no pair with itself's twin at d = 0
        reach, keep = rng.uniform(5, 40, n), rng.uniform(5, 30, n)
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(axis=2))
        want = np.argwhere((d < reach[:, None] + keep[None, :]) & (d > 1e-9))
        i, j, dij = geo.near_pairs(p, reach, keep)
        assert np.array_equal(np.column_stack([i, j]), want.reshape(-1, 2)), n
        assert np.allclose(dij, d[i, j])


def test_tags_coming_into_view_are_found_by_the_search_with_tracked_tags_filled_in():
    """Tracking: every full_search_every frames the frame is searched with the tracked tags filled in (none of
    them found again there), and a tag that came into view is found by that search, where it is."""
    from services.detect import synth, tracking
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 4}})
    tags = synth.grid_tags(8, (640, 480), seed=1)
    core = DetectCore(cfg)
    seen = []
    for k in range(10):
        now = synth.moved(tags if k >= 5 else tags[:7], k, seed=2)      # tag 7 comes into view at frame 5
        img = synth.render_tag_frame(now)
        ids = [m["id"] for m in core.detect_image(img, stamp_ns=k + 1)]
        c = core.last_counters
        seen.append((ids, c["full_search"], c["new_search"], c["new"]))
        if k == 8:
            got = {m["id"]: np.array(m["corners"]) for m in core.detect_image(img, stamp_ns=k + 1)}
            truth = {t.id: synth.tag_corners(t) for t in now}
            assert np.abs(got[7] - truth[7]).max() < 0.5
    assert seen[0] == (list(range(7)), 1, 0, 0)
    assert [s[1:] for s in seen[1:]] == [(0, 0, 0)] * 3 + [(0, 1, 0)] + [(0, 0, 0)] * 3 + [(0, 1, 1), (0, 0, 0)]
    assert all(s[0] == list(range(7)) for s in seen[:8]) and all(s[0] == list(range(8)) for s in seen[8:])
    # the search's own frame: the tracked tags filled in, none of them is there to find
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    ids, corners = core.find_tags(gray)
    assert list(ids) == list(range(8))
    assert len(core.find_tags(tracking.mask_tags(gray, corners, core.codes))[0]) == 0


def test_a_track_locked_a_cell_off_is_found_again_by_the_detector():
    """A tracked tag whose corners locked on a place turned 12 degrees from its own (after a spin), still reading
    its code, is found again by the full detector in a window round it within full_search_every frames: its
    corners are then the detector's (an emulated run's robot at the floor's edge had its LED sampled 5 px off)."""
    from services.detect import synth
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 8}})
    tags = synth.grid_tags(4, (640, 480), side_px=24, seed=1)
    img = synth.render_tag_frame(tags)
    truth = {t.id: synth.tag_corners(t) for t in tags}
    core = DetectCore(cfg)
    core.detect_image(img, stamp_ns=1)
    ids, corners, size = core._tracks
    k = int(np.flatnonzero(ids == tags[0].id)[0])
    c0 = corners[k].mean(axis=0)
    a = np.radians(12)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    corners = corners.copy()
    corners[k] = (corners[k] - c0) @ rot.T + c0
    core._tracks, core._prev_tracks = (ids, corners, size), None
    err = []
    for f in range(2, 12):
        got = {m["id"]: np.array(m["corners"]) for m in core.detect_image(img, stamp_ns=f)}
        err.append(float(np.abs(got[tags[0].id] - truth[tags[0].id]).max()))
    assert err[0] > 3.0, err              # the tracker alone holds the wrong corners: they read the tag's code
    assert err[-1] < 0.5, err             # found again by the detector, within full_search_every frames
    assert all(np.abs(got[t.id] - truth[t.id]).max() < 0.5 for t in tags[1:])



def slid_corners(frames_before: int):
    """Each corner of four standing 19 px tags in turn: (a core after `frames_before` frames of them, its tracks (ids,
    corners, frame size), those corners with this one slid 3 px along its edge, error(f): the worst error of the
    tag's corners in frame f)."""
    cfg = configmod.merge(embed_camera_calibration(configmod.load()),
                          {"detect": {"tracking": True, "full_search_every": 1000}})
    from services.detect import synth
    tags = synth.grid_tags(4, (640, 480), side_px=19, seed=0)
    img = synth.render_tag_frame(tags)
    truth = {t.id: synth.tag_corners(t) for t in tags}
    for k in range(len(tags)):
        for corner in range(4):
            core = DetectCore(cfg)
            for f in range(frames_before):
                core.detect_image(img, stamp_ns=f + 1)
            ids, corners, size = core._tracks
            slid = corners.copy()
            edge = corners[k, (corner + 1) % 4] - corners[k, corner]
            slid[k, corner] += 3.0 * edge / np.linalg.norm(edge)
            yield core, (ids, corners, size), slid, lambda f: float(np.abs(
                {m["id"]: np.array(m["corners"]) for m in core.detect_image(img, stamp_ns=f)}[int(ids[k])]
                - truth[int(ids[k])]).max())


def test_a_corner_set_right_is_not_carried_on_past_its_place():
    """A standing tag whose corner was 3 px along its edge in the frame before (the detector's re-anchoring or a
    refinement has set it right since) is tracked where it is: the prediction moves a tag as a rigid square (its
    centre's shift, the turn that fits its corners). Each corner moved on by its own move put that corner 3 px
    past its place, where the fine pass held it (an emulated run's 19 px tag: its LED sampled 5 px off, a white
    checksum colour read as off)."""
    worst = []
    for core, (ids, corners, size), slid, error in slid_corners(2):
        before = 2 * corners - slid              # the corner as far the other way: it moved 3 px onto its place
        core._prev_tracks = (ids, before)
        worst += [error(f) for f in range(3, 6)]
    assert max(worst) < 0.5, np.round(worst, 2)


def test_a_track_with_a_corner_slid_along_an_edge_is_refined_back_to_the_corner():
    """A standing tag tracked with one corner 3 px along one of its edges (where the fine pass, its window smaller
    than that, holds it: the code word still reads and the corners move together) has its corners back on the
    tag's own in the next frame: they are no parallelogram, so the coarse pass refines the tag again."""
    worst = []
    for core, (ids, corners, size), slid, error in slid_corners(1):
        core._tracks, core._prev_tracks = (ids, slid, size), None
        worst.append(error(2))
    assert max(worst) < 0.5, np.round(worst, 2)
