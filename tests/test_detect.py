"""Detection: the real frame from the paper's arena, synthetic frames with known geometry, the core contract."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from swarmlight.frames import encode_frame
from services.detect import geometry as geo
from services.detect import synth
from services.detect.core import OUTPUT, DetectConfigError, DetectCore
from swarmlight import config as configmod
from swarmlight import messages
from swarmlight.calibration import embed_camera_calibration

from conftest import SHARED_DATA

DATA = SHARED_DATA
SRC = DATA / "srcImg.jpg"
REPO = Path(__file__).resolve().parent.parent
PAPER_IDS = {1, 2, 4, 5, 6, 8, 9, 10}


@pytest.fixture(scope="module")
def cfg():
    return embed_camera_calibration(configmod.load())


def test_real_frame_finds_exactly_the_papers_tags(cfg):
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (480, 640, 3)
    markers = DetectCore(cfg).detect_image(img)
    ids = [m["id"] for m in markers]
    assert sorted(ids) == sorted(PAPER_IDS) and len(ids) == len(PAPER_IDS)
    for m in markers:
        side = np.linalg.norm(np.subtract(m["corners"][1], m["corners"][0]))
        assert 25 < side < 40                      # the tags are about 31 px across in this frame
        assert m["pose"] is not None and 0.0 < abs(m["pose"]["x_m"]) + abs(m["pose"]["y_m"]) < 0.5
        assert m["led"] is not None and len(m["led"]["rgb"]) == 3


def test_core_step_is_a_function_of_the_frame(cfg):
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    frame = {**encode_frame(img, 123_456_789, 7), "seq": 41, "source": "capture"}
    core = DetectCore(cfg)
    [(topic, a)] = core.step("swarm/capture/frame", frame)
    [(_, b)] = DetectCore(cfg).step("swarm/capture/frame", frame)
    [(_, c)] = core.step("swarm/capture/frame", frame)
    assert topic == OUTPUT
    assert a == b == c
    assert a["stamp_ns"] == a["frame_stamp_ns"] == 123_456_789 and a["frame_index"] == 7 and "frame_seq" not in a
    # the frame sent again under a new seq (a healed lockstep stall): the very same answer; an older one: none
    assert core.step("swarm/capture/frame", {**frame, "seq": 42}) == [(OUTPUT, a)]
    assert core.step("swarm/capture/frame", {**frame, "stamp_ns": 1, "seq": 43}) == []
    assert a["dictionary"] == "DICT_4X4_50" and (a["width"], a["height"]) == (640, 480)
    assert set(core.last_times_ms) >= {"detect", "pose", "colour"}
    assert not any("time" in k for k in a)          # stage times stay out of the message
    messages.validate(OUTPUT, {**a, "seq": 0, "source": "detect"})
    # through msgpack and back, unchanged
    assert messages.unpack(messages.pack(a)) == a


def test_jpeg_and_mono_frames_detect_the_same_tags(cfg):
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    core = DetectCore(cfg)
    for stamp, enc in enumerate(("mono8", "jpeg"), 5):
        [(_, d)] = core.step("swarm/capture/frame", {**encode_frame(img, stamp, 0, enc, jpeg_quality=92),
                                                     "seq": 0})
        assert {m["id"] for m in d["markers"]} == PAPER_IDS


def test_synthetic_geometry_spot_led_and_pose():
    """Tags drawn with known centre, side, angle and LED colour; camera looking straight down, no distortion."""
    f, z, tag_m = 800.0, 1.0, 0.04
    side = f * tag_m / z                          # 32 px
    k = [[f, 0, 320.0], [0, f, 240.0], [0, 0, 1]]
    cfg = configmod.load()
    cfg["camera"]["intrinsics"] = {"camera_matrix": k, "dist_coeffs": [0, 0, 0, 0, 0], "image_size": [640, 480]}
    robot = cfg["robot_types"]["swarmbot"]
    tags = [synth.SynthTag(3, (200.0, 150.0), side, 0.3, (30, 200, 40)),
            synth.SynthTag(7, (430.0, 300.0), side, -2.0, (200, 60, 30))]
    img = synth.render_tag_frame(tags, led_offset=robot["led_offset"], led_radius=robot["led_radius"])
    markers = DetectCore(cfg).detect_image(img)
    assert [m["id"] for m in markers] == [3, 7]
    for m, t in zip(markers, tags):
        assert np.abs(np.array(m["corners"]) - synth.tag_corners(t)).max() < 0.4
        assert np.hypot(*np.subtract(m["centre"], t.centre)) < 0.2
        dh = (m["heading_rad"] - (t.angle_rad - math.pi / 2) + math.pi) % (2 * math.pi) - math.pi
        assert abs(dh) < 0.01
        spot = synth.tag_point(t, robot["panel_offset"])
        assert np.hypot(*np.subtract(m["spot"]["centre"], spot)) < 1.0   # 1.6 sides out: corner noise grows
        radii = np.hypot(*(np.array(m["spot"]["outline"]) - spot).T)
        grow = cfg["detect"]["spot_radius"]           # the spot is the panel with a margin
        assert grow > 1 and np.allclose(radii, robot["panel_radius"] * grow * side, atol=1.0)
        b, g, r = t.led_bgr
        assert np.allclose(m["led"]["rgb"], [r, g, b], atol=6)
        # pose: the tag centre's camera-frame x, y at depth z; heading as in the image (camera looks down)
        assert m["pose"]["x_m"] == pytest.approx((t.centre[0] - 320) * z / f, abs=2e-3)
        assert m["pose"]["y_m"] == pytest.approx((t.centre[1] - 240) * z / f, abs=2e-3)
        dp = (m["pose"]["heading_rad"] - (t.angle_rad - math.pi / 2) + math.pi) % (2 * math.pi) - math.pi
        assert abs(dp) < 0.05


def test_pose_on_the_arena_plane_with_extrinsics():
    """Camera 1 m above an arena whose x axis is the camera's x and whose y axis is the camera's -y."""
    f = 800.0
    cfg = configmod.load()
    cfg["camera"]["intrinsics"] = {"camera_matrix": [[f, 0, 320.0], [0, f, 240.0], [0, 0, 1]],
                                   "dist_coeffs": [0, 0, 0, 0, 0], "image_size": [640, 480]}
    cfg["detect"] = {"arena_rvec": [math.pi, 0.0, 0.0], "arena_tvec": [-0.1, 0.05, 1.0]}
    t = synth.SynthTag(2, (400.0, 200.0), 32.0, 0.0)     # heading = up in the image = arena +y
    [m] = DetectCore(cfg).detect_image(synth.render_tag_frame([t]))
    x_cam, y_cam = (400 - 320) / f, (200 - 240) / f
    assert m["pose"]["x_m"] == pytest.approx(x_cam + 0.1, abs=2e-3)
    assert m["pose"]["y_m"] == pytest.approx(-(y_cam - 0.05), abs=2e-3)
    assert m["pose"]["heading_rad"] == pytest.approx(math.pi / 2, abs=0.05)


def test_no_calibration_means_no_pose_and_many_tags_are_found():
    cfg = configmod.load()
    cfg["camera"]["calibration"] = ""
    cfg["detect"] = {"dictionary": "4x4_100"}
    tags = synth.grid_tags(40, seed=3)
    markers = DetectCore(cfg).detect_image(synth.render_tag_frame(tags, dictionary="DICT_4X4_100"))
    assert [m["id"] for m in markers] == list(range(40))
    assert all(m["pose"] is None for m in markers)


def test_tag_homography_maps_the_tag_frame():
    quad = np.array([[[10.0, 20.0], [50.0, 25.0], [55.0, 70.0], [5.0, 60.0]]])
    hs = geo.tag_homographies(quad)
    assert np.allclose(geo.map_points(hs, geo.TAG_CORNERS)[0], quad[0], atol=1e-9)
    ref = cv2.getPerspectiveTransform(geo.TAG_CORNERS.astype(np.float32), quad[0].astype(np.float32))
    assert np.allclose(hs[0] / hs[0, 2, 2], ref / ref[2, 2], atol=1e-6)


def test_bad_config_is_named():
    cfg = configmod.load()
    cfg["detect"] = {"corner_refinement": "magic"}
    with pytest.raises(DetectConfigError, match="corner_refinement"):
        DetectCore(cfg)
    cfg["detect"] = {"aruco": {"noSuchField": 1}}
    with pytest.raises(DetectConfigError, match="noSuchField"):
        DetectCore(cfg)
    cfg["detect"] = {"spot_radius": 0.8}          # a spot smaller than the panel it lights
    with pytest.raises(DetectConfigError, match="spot_radius = 0.8"):
        DetectCore(cfg)


def test_led_colour_names_once_colours_exist():
    from swarmlight import colours
    cfg = configmod.load()
    robot = cfg["robot_types"]["swarmbot"]
    red = synth.SynthTag(1, (320.0, 240.0), 40.0, 0.0, (30, 30, 230))
    img = synth.render_tag_frame([red], led_offset=robot["led_offset"], led_radius=robot["led_radius"])
    [m] = DetectCore(cfg).detect_image(img)
    name, conf = colours.classify(m["led"]["rgb"])
    assert m["led"]["colour"] == name and m["led"]["confidence"] == pytest.approx(conf, abs=1e-4)
    assert isinstance(name, str)


def test_detect_command_json_and_draw(tmp_path):
    out = tmp_path / "drawn.png"
    r = subprocess.run([sys.executable, "-m", "swarmlight.cli", "detect", "--image", str(SRC), "--json",
                        "--draw", str(out)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert {m["id"] for m in doc["markers"]} == PAPER_IDS
    assert all(len(m["corners"]) == 4 for m in doc["markers"])
    drawn = cv2.imread(str(out))
    assert drawn is not None and drawn.shape == (480, 640, 3)
    assert np.any(drawn != cv2.imread(str(SRC)))


def test_detect_command_names_a_broken_calibration(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    r = subprocess.run([sys.executable, "-m", "swarmlight.cli", "detect", "--image", str(SRC), "--calib", str(bad)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert str(bad) in r.stderr and "camera_matrix" in r.stderr


def test_a_frame_without_tags_gives_no_markers():
    cfg = configmod.merge(embed_camera_calibration(configmod.load()), {"detect": {"tracking": True}})
    core = DetectCore(cfg)
    blank = np.full((480, 640, 3), 128, np.uint8)
    assert core.detect_image(blank) == [] and core.detect_image(blank, stamp_ns=1) == []
    [(_, d)] = core.step("swarm/capture/frame", {**encode_frame(blank, 2, 0), "seq": 0})
    assert d["markers"] == []
    messages.validate(OUTPUT, {**d, "seq": 0, "source": "detect"})


def test_the_leds_message_reads_each_tracked_tag_where_the_tracker_expects_it_before_its_detections():
    """Real time, the shell calls `early` then `step` with each frame: the LEDs message comes first (one a frame,
    empty until a tag is tracked), each tracked tag's LED read where its last move takes it; it says what the
    frame's detections then say, the frame the LED turned green included, though the tags drive on."""
    from services.detect.core import LEDS
    from swarmlight import colours
    cfg = configmod.merge(embed_camera_calibration(configmod.load()), {"detect": {"tracking": True}})
    robot = cfg["robot_types"]["swarmbot"]
    core = DetectCore(cfg)
    red, green = colours.rgb("red")[::-1], colours.rgb("green")[::-1]
    firsts, thens = [], []
    for k in range(8):
        tags = [synth.SynthTag(i + 1, (150.0 + 160 * i + 2.0 * k, 200.0 + 1.5 * k), 40.0, 0.05 * i,
                               red if k < 5 else green) for i in range(3)]
        img = synth.render_tag_frame(tags, led_offset=robot["led_offset"], led_radius=robot["led_radius"])
        msg = messages.validate("swarm/capture/frame",
                                {"seq": k, "source": "t", **encode_frame(img, 10**9 + k * 33_333_333, k)})
        [(t1, leds)] = core.early("swarm/capture/frame", msg)
        [(t2, det)] = core.step("swarm/capture/frame", msg)
        assert (t1, t2) == (LEDS, OUTPUT) and leds["stamp_ns"] == det["stamp_ns"]
        messages.validate(LEDS, {"seq": k, "source": "t", **leds})
        firsts.append({x["id"]: x["colour"] for x in leds["leds"]})
        thens.append({m["id"]: m["led"]["colour"] for m in det["markers"]})
    assert firsts[0] == {} and thens[0] == {1: "red", 2: "red", 3: "red"}
    assert firsts[1:] == thens[1:], (firsts, thens)
    assert firsts[5] == {1: "green", 2: "green", 3: "green"}
