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
