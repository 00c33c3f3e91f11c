"""Two detect workers as real processes sharing the camera frames over zenoh (`--worker K/2`): every frame is
answered exactly once, on the one topic, and each worker's detections are those of its own core stepped on its
ordered subsequence of frames (tracking per worker is deterministic). And the batched per-tag work that makes one
worker cheaper: IPPE for all tags at once equals solvePnP per tag, colours classified at once equal classify, LED
discs sampled at once equal one at a time, and the message is the same whether or not its build pauses the
garbage collector."""
from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from swarmlight.frames import encode_frame
from services.detect import synth
from services.detect.core import DetectConfigError, DetectCore, core_config, parse_worker
from services.detect import geometry as geo
from services.detect.tracking import TagCodes
from swarmlight.colours import classify_many
from swarmlight import colours
from swarmlight.bus import Bus, BusConfig
from swarmlight.calibration import embed_camera_calibration
from swarmlight import config as configmod

from conftest import bus_args, wait_until

FRAMES = 12
SETS = ["detect.tracking=true", "detect.full_search_every=4"]


def frames() -> list[dict]:
    tags = synth.grid_tags(6, (640, 480), seed=4)
    return [encode_frame(synth.render_tag_frame(synth.moved(tags, k, seed=5)), int(k * 1e9 / 30), k)
            for k in range(FRAMES)]


def test_worker_parsing_and_the_frames_each_takes():
    assert parse_worker("1/3") == (1, 3) and parse_worker(0, 1) == (0, 1)
    for bad in ("3/3", "x/2", "-1/2", "0/0"):
        with pytest.raises(DetectConfigError, match="worker"):
            parse_worker(bad)
    cfg = configmod.load(None, SETS)
    cores = [DetectCore(configmod.merge(cfg, {"detect": {"worker": k, "workers": 2}})) for k in range(2)]
    f = frames()[:4]
    taken = [[m["frame_index"] for m in f if c.step("swarm/capture/frame", m)] for c in cores]
    assert taken == [[0, 2], [1, 3]]


def test_two_worker_processes_answer_every_frame_once(procs, endpoint, hub):
    got: list[dict] = []
    hub.subscribe("swarm/detect/markers", lambda t, m: got.append(m))
    sets = [a for s in SETS for a in ("--set", s)]
    for k in range(2):
        procs.swarmlight("service", "detect", "--worker", f"{k}/2", "--lossless", *bus_args(endpoint), *sets,
                         name=f"detect{k}")
    wait_until(lambda: sum(r["service"] == "detect" for r in hub.alive(0.3)) == 2, 60, what="two detect workers")
    sent = frames()
    # the camera's side of a lossless bus (lockstep): frames block rather than drop under congestion
    with Bus(BusConfig(mode="peer", connect=[endpoint], multicast=False, lossless=True), "camera") as cam:
        # the declarations reach a new session after it opens, each worker's subscription before its liveliness
        # token: once the camera's own session sees both workers, it routes frames to both (a publisher's match
        # is any one subscriber: under load the suite once timed out with frames unanswered)
        wait_until(lambda: sum(r["service"] == "detect" for r in cam.alive(0.3)) == 2, 30,
                   what="the camera's session seeing both workers")
        cam.publisher("swarm/capture/frame").wait_matched(5.0)
        for m in sent:
            cam.put("swarm/capture/frame", m)
            time.sleep(0.02)
        wait_until(lambda: len(got) >= FRAMES, 60, what=f"{FRAMES} detections")
    time.sleep(1.0)                                  # anything answered twice would arrive by now
    assert sorted(m["frame_index"] for m in got) == list(range(FRAMES))
    assert len({m["stamp_ns"] for m in got}) == FRAMES
    # each worker's answers are its own core's on its ordered subsequence: tracking went on per worker
    cfg = core_config(embed_camera_calibration(configmod.load(None, SETS)))     # as the service builds it
    by_index = {m["frame_index"]: m for m in got}
    for k in range(2):
        core = DetectCore(configmod.merge(cfg, {"detect": {"worker": k, "workers": 2}}))
        for m in sent:
            for _, d in core.step("swarm/capture/frame", {**m, "seq": m["frame_index"]}):
                assert by_index[d["frame_index"]]["markers"] == d["markers"]
                assert len(d["markers"]) == 6


@pytest.mark.parametrize("extrinsics", [None, ([math.pi + 0.3, 0.2, 0.1], [-0.1, 0.05, 1.2])])
def test_batched_ippe_equals_solvepnp_per_tag(extrinsics):
    rng = np.random.default_rng(7)
    k, dist = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.array([0.05, -0.02, 0, 0, 0])
    rv, tv = (np.array([math.pi + 0.2, 0.1, 0]), np.array([0, 0, 1.0])) if extrinsics is None else \
        (np.array(extrinsics[0]), np.array(extrinsics[1]))
    h = 0.02
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    quads = []
    for _ in range(60):
        a = rng.uniform(-3, 3)
        r = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        pts = obj @ r.T + [rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 0.0]
        quads.append(cv2.projectPoints(pts, rv, tv, k, dist)[0].reshape(4, 2))
    quads = np.array(quads) + rng.normal(0, 0.1, (60, 4, 2))      # corner noise: both IPPE solutions in play
    solver = geo.PoseSolver(k, dist, extrinsics)
    got, ref = solver.pose_array(quads, np.full(60, 0.04)), solver.pnp_array(quads, np.full(60, 0.04))
    d = got - ref
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(d).max() < 1e-7


def test_colours_classified_at_once_equal_classify():
    rng = np.random.default_rng(3)
    samples = np.vstack([rng.uniform(0, 255, (3000, 3)), rng.integers(0, 256, (1000, 3)),
                         np.array(list(colours.RGB.values()), float), [[0, 0, 0], [150, 150, 150], [39, 39, 39]]])
    names, conf = classify_many(samples)
    for s, n, c in zip(samples, names, conf):
        assert (n, round(float(c), 4)) == colours.classify(s)


@pytest.mark.parametrize("mono", [False, True])
def test_discs_sampled_at_once_equal_one_at_a_time(mono):
    rng = np.random.default_rng(11)
    img = rng.integers(0, 256, (48, 64) if mono else (48, 64, 3), dtype=np.uint8)
    centres = np.vstack([rng.uniform(-4, 68, (300, 2)), [[0, 0], [63, 47], [63.4, 10], [-0.1, 5], [10.5, 20.5]]])
    radii = np.r_[rng.uniform(0, 6, 300), 2.0, 3.0, 0.2, 1.0, np.nan]
    got = geo.sample_discs_rgb(img, centres, radii)
    for c, r, row in zip(centres, radii, got):
        one = geo.sample_disc_rgb(img, c, r)
        assert (one is None and np.isnan(row).all()) or list(row) == one     # the same numbers, not close ones


def test_tag_bits_of_many_ids_equal_bits_of_each():
    codes = TagCodes(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    ids = np.array([3, 0, 49, 3, 17])
    assert np.array_equal(codes.bits_of(ids), np.stack([codes.bits(int(i)) for i in ids]))
    assert codes.bits_of([]).shape == (0, 16)
    with pytest.raises(ValueError, match="50 ids"):
        codes.bits_of([2, 50])


def test_the_message_is_the_same_with_the_collector_paused_and_its_state_is_left_as_found():
    import gc
    cfg = configmod.merge(configmod.load(), {"detect": {"tracking": True}})
    tags = synth.grid_tags(24, (640, 480), seed=9)
    imgs = [synth.render_tag_frame(synth.moved(tags, k, seed=3), dictionary="DICT_4X4_50") for k in range(3)]
    runs = []
    for enabled in (True, False):
        (gc.enable if enabled else gc.disable)()
        try:
            core = DetectCore(cfg)
            runs.append([core.detect_image(img, stamp_ns=k + 1) for k, img in enumerate(imgs)])
            assert gc.isenabled() == enabled
        finally:
            gc.enable()
    assert runs[0] == runs[1] and len(runs[0][-1]) == 24
