"""The simulated arena: determinism, optics, rendering, front end, motion."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.arena import motion
from services.arena.core import CAMERA_TOPIC, FRAME_TOPIC, TRUTH_TOPIC, ArenaCore
from services.arena.frontend import FrontEnd
from swarmlight.frames import decode_frame
from services.arena.geometry import apply_h
from swarmlight.projector_image import render
from swarmlight import config as configmod


def make(*sets: str) -> ArenaCore:
    return ArenaCore(configmod.load(sets=list(sets)))


def frame_msg(core: ArenaCore, k: int, levels: dict[int, int]) -> dict:
    spots = [{"robot": r, "level": lv, "outline": core.panel_outline_px(r).tolist()} for r, lv in levels.items()]
    return {"frame_index": k, "width": core.proj_size[0], "height": core.proj_size[1], "spots": spots,
            "stamp_ns": core.frame_start_ns(k)}


def image(msg: dict) -> np.ndarray:
    return decode_frame(msg)


def detector(dictionary=cv2.aruco.DICT_4X4_50):
    p = cv2.aruco.DetectorParameters()
    p.perspectiveRemovePixelPerCell = 8
    p.perspectiveRemoveIgnoredMarginPerCell = 0.3
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), p)


# ------------------------------------------------------------------------------------ projector image

def test_projector_image_is_black_with_level1_spots_white():
    sq = [[10, 10], [40, 10], [40, 40], [10, 40]]
    msg = {"frame_index": 0, "width": 64, "height": 48, "spots": [
        {"robot": 0, "level": 1, "outline": sq},
        {"robot": 1, "level": 1, "outline": [[20, 20], [60, 20], [60, 45], [20, 45]]},   # overlaps spot 0
        {"robot": 2, "level": 0, "outline": [[0, 0], [5, 0], [5, 5]]}]}
    img = render(msg)
    assert img.shape == (48, 64) and img.dtype == np.uint8
    assert set(np.unique(img)) == {0, 255}
    assert img[25, 25] == 255 and img[30, 30] == 255          # the overlap stays white
    assert img[2, 2] == 0 and img[46, 2] == 0
    with pytest.raises(ValueError, match="level"):
        render({"width": 8, "height": 8, "spots": [{"robot": 3, "level": 2, "outline": sq}]})


# ------------------------------------------------------------------------------------ determinism

def run_frames(core: ArenaCore, n: int) -> list:
    outs = list(core.initial())
    for k in range(n):
        outs += core.step(FRAME_TOPIC, frame_msg(core, k, {r: (k // (r + 1)) % 2 for r in range(core.n)}))
    return outs


def test_same_seed_gives_byte_identical_outputs():
    a, b = run_frames(make(), 6), run_frames(make(), 6)
    assert [t for t, _ in a] == [t for t, _ in b]
    assert [t for t, _ in a].count(CAMERA_TOPIC) == 4          # frame 0 + one every 2 projector frames
    for (_, ma), (_, mb) in zip(a, b):
        assert ma == mb
    c = run_frames(make("arena.seed=2"), 2)
    assert c[0][1]["data"] != a[0][1]["data"]


def test_camera_frames_are_stamped_in_simulated_time():
    core = make()
    outs = run_frames(core, 4)
    cams = [m for t, m in outs if t == CAMERA_TOPIC]
    assert [m["frame_index"] for m in cams] == [0, 1, 2]
    assert [m["stamp_ns"] for m in cams] == [0, 33_333_334, 66_666_667]
    truths = [m for t, m in outs if t == TRUTH_TOPIC]
    assert [m["sim_time_ns"] for m in truths] == [m["stamp_ns"] for m in cams]
    # a JPEG, as a C270 in MJPG mode gives it ([arena] camera_encoding), of the camera's size
    assert cams[0]["encoding"] == "jpeg" and decode_frame(cams[0]).shape == (480, 640, 3)


def test_skipped_and_repeated_frames_are_counted():
    core = make()
    core.initial()
    out = core.step(FRAME_TOPIC, frame_msg(core, 0, {}))
    assert core.step(FRAME_TOPIC, frame_msg(core, 0, {})) == []            # repeated: ignored
    out = core.step(FRAME_TOPIC, frame_msg(core, 5, {}))                  # 1..4 never came: dark
    assert [m["frame_index"] for t, m in out if t == CAMERA_TOPIC] == [1, 2, 3]
    assert core.counters["frames_repeated"] == 1 and core.counters["frames_skipped"] == 4
    assert core.next_frame == 6


# ------------------------------------------------------------------------------------ camera

def test_all_eight_tags_are_detected_where_the_robots_are():
    core = make()
    core.camera_encoding = "bgr8"      # the render itself, not its JPEG
    img = image(core.initial()[0][1])
    corners, ids, _ = detector().detectMarkers(img)
    assert ids is not None and sorted(ids.ravel().tolist()) == list(range(8))
    for c, i in zip(corners, ids.ravel()):
        true = core.camera_pixels(core.tag_corners_world(int(i)))
        # same order, same place (within the ~0.5 px the gamma curve moves a blurred black edge)
        assert np.abs(c.reshape(4, 2) - true).max() < 1.5, f"tag {i}: corners off"


def test_tags_detected_for_64_robots_at_720p():
    # 64 bodies of 19 cm need a floor of ~2.6 m; at 1280 px a 4 cm tag is ~12-15 px there, too few for a 4x4
    # code, so this arena packs the floor denser and carries 5 cm tags on the same 19 cm chassis
    big = ["robot_types.swarmbot.tag_size_m=0.05", "robot_types.swarmbot.body_radius=1.92",
           "robot_types.swarmbot.panel_offset=[0.0,-1.28]", "robot_types.swarmbot.panel_radius=0.6",
           "robot_types.swarmbot.led_offset=[0.0,0.9]", "robot_types.swarmbot.led_radius=0.1"]
    core = make("arena.robots=64", "arena.floor_fill=0.5", "camera.width=1280", "camera.height=720",
                "camera.dictionary=DICT_4X4_100", *big)
    img = image(core.initial()[0][1])
    _, ids, _ = detector(cv2.aruco.DICT_4X4_100).detectMarkers(img)
    found = set() if ids is None else set(ids.ravel().tolist())
    assert found <= set(range(64))
    assert len(found) >= 62, f"only {len(found)} of 64 tags found"


@pytest.mark.parametrize("size", [(640, 480), (1280, 720)])
def test_detect_poses_are_where_the_robots_are(size):
    """Detect's pose of each tag against the arena's truth, the calibration made at 640x480: at 1280x720 (a
    16:9 mode of the 4:3 sensor) detect and the arena share one model of the mode's intrinsics."""
    from services.detect.core import DetectCore
    from swarmlight.calibration import embed_camera_calibration
    cfg = embed_camera_calibration(configmod.load(sets=[f"camera.width={size[0]}", f"camera.height={size[1]}"]))
    core = ArenaCore(cfg)
    frame = core.initial()[0][1]
    [(_, det)] = DetectCore(cfg).step("swarm/capture/frame", {**frame, "seq": 0})
    assert len(det["markers"]) == 8
    for m in det["markers"]:
        x, y, z = core.camera.R @ core.tag_corners_world(m["id"]).mean(axis=0) + core.camera.t
        # a 4 cm tag ~2.3 m away: its size gives the depth to a few %, and x, y scale with it
        assert math.hypot(m["pose"]["x_m"] - x, m["pose"]["y_m"] - y) < 0.05 * math.hypot(x, y) + 0.01, m["id"]


def test_camera_view_of_a_projected_square_lands_where_the_true_geometry_says():
    core = make()
    proj = np.zeros((768, 1024), np.uint8)
    cx, cy = 612, 300
    proj[cy - 20:cy + 21, cx - 20:cx + 21] = 255
    dark = core.render_camera_view(np.zeros_like(proj)).astype(float).sum(axis=2)
    lit = core.render_camera_view(proj).astype(float).sum(axis=2)
    diff = np.clip(lit - dark, 0, None)
    diff[diff < 0.5 * diff.max()] = 0
    ys, xs = np.nonzero(diff)
    seen = np.array([np.average(xs, weights=diff[ys, xs]), np.average(ys, weights=diff[ys, xs])])
    floor = apply_h(np.linalg.inv(core.truth_homography()), np.array([[cx, cy]], float))[0]
    expect = core.camera_pixels(np.array([floor[0], floor[1], 0.0]))
    assert np.hypot(*(seen - expect)) < 1.0


def test_spot_on_a_panel_lights_that_panel_only():
    core = make()
    light = core.panel_light(render(frame_msg(core, 0, {3: 1})))
    assert light[3] > 0.95
    assert np.all(np.delete(light, 3) < 0.01)


# ------------------------------------------------------------------------------------ front end

def frontend(**over) -> FrontEnd:
    p = dict(configmod.load()["arena"])
    p.update(over)
    return FrontEnd(p, 2, np.random.default_rng(0))


def drive_frontend(fe: FrontEnd, levels) -> list[np.ndarray]:
    """Comparator output per projector frame (60 Hz), robot 0 gets `levels`, robot 1 stays dark."""
    outs = []
    for k, lv in enumerate(levels):
        t0, t1 = k * 10 ** 9 // 60, (k + 1) * 10 ** 9 // 60
        _, comp, _ = fe.run(t0, t1, np.array([float(lv), 0.0]))
        outs.append(comp)
    return outs


def test_a_long_run_of_ones_decays_through_the_high_pass():
    fe = frontend()
    outs = drive_frontend(fe, [0] * 10 + [1] * 180)             # 3 s of white
    at_mid = [o[0, o.shape[1] // 2] for o in outs]
    assert not any(at_mid[:10])
    assert all(at_mid[10:20])                                     # the rising edge switches it on, it holds
    assert not any(at_mid[120:])                                  # ... but DC does not pass: decayed to 0
    assert not any(o[1].any() for o in outs)                      # dark panel: never on (noise < hysteresis)


def test_edges_trigger_the_comparator_bit_by_bit():
    bits = [1, 0, 1, 1, 0, 0, 1, 0, 1, 1, 1, 1, 1, 1, 1, 0, 1, 0]
    fe = frontend()
    outs = drive_frontend(fe, [0] * 6 + bits + [0] * 6)
    at_mid = [int(o[0, o.shape[1] // 2]) for o in outs[6:6 + len(bits)]]
    assert at_mid == bits
    # after the projector edge the comparator follows within a few ms (rise time + panel)
    first = outs[6][0]
    assert first[int(0.004 / fe.p["frontend_dt_s"])]


def test_bright_ambient_shrinks_the_signal_until_bits_are_lost():
    bits = [1, 0] * 10
    fe = frontend(ambient=30.0)                                  # a sunny room: the panel saturates
    outs = drive_frontend(fe, [0] * 6 + bits)
    assert sum(int(o[0, o.shape[1] // 2]) for o in outs[6:]) < len(bits) // 2


# ------------------------------------------------------------------------------------ motion

def test_differential_drive_kinematics():
    b = 0.15
    x, y, h = np.array([0.0]), np.array([0.0]), np.array([0.3])
    # straight: distance = v t along the heading
    x1, y1, h1 = motion.drive(x, y, h, np.array([0.1]), np.array([0.1]), b, 2.0)
    assert np.allclose([x1[0], y1[0], h1[0]], [0.2 * math.cos(0.3), 0.2 * math.sin(0.3), 0.3])
    # spin in place: L = +v, R = -v turns clockwise at 2v/b
    x2, y2, h2 = motion.drive(x, y, h, np.array([0.05]), np.array([-0.05]), b, 0.5)
    assert np.allclose([x2[0], y2[0]], [0, 0]) and np.isclose(h2[0], 0.3 - 0.1 / b * 0.5)
    # an arc matches fine Euler integration
    vl, vr = np.array([0.04]), np.array([0.1])
    xe, ye, he = 0.0, 0.0, 0.3
    dt = 1e-5
    for _ in range(int(1.0 / dt)):
        v, w = 0.07, (0.1 - 0.04) / b
        xe, ye, he = xe + v * math.cos(he) * dt, ye + v * math.sin(he) * dt, he + w * dt
    x3, y3, h3 = motion.drive(x, y, h, vl, vr, b, 1.0)
    assert np.allclose([x3[0], y3[0], h3[0]], [xe, ye, he], atol=1e-5)


def test_robots_stay_inside_the_floor_and_apart():
    rng = np.random.default_rng(5)
    r, w, hgt = 0.096, 1.0, 0.75
    x, y, h = motion.place(8, w, hgt, r, rng)
    for _ in range(2000):
        vl, vr = rng.uniform(-0.14, 0.14, 8), rng.uniform(-0.14, 0.14, 8)
        x, y, h = motion.drive(x, y, h, vl, vr, 0.15, 0.02)
        x, y = motion.separate(x, y, r)
        x, y = motion.keep_inside(x, y, w, hgt, r)
        assert np.all((x >= r) & (x <= w - r) & (y >= r) & (y <= hgt - r))
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) + np.eye(8) * 9
    assert d.min() > 2 * r * 0.9


def test_placement_fails_clearly_when_the_floor_is_too_small():
    with pytest.raises(ValueError, match="cannot place 30 robots"):
        make("arena.robots=30", "arena.floor_width_m=0.8", "arena.floor_height_m=0.6")
    x, y, _ = motion.place(12, 1.0, 0.75, 0.096, np.random.default_rng(1))     # crowded: hex-grid sites
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) + np.eye(12) * 9
    assert d.min() >= 2 * 0.096


def test_projector_calibration_through_the_arena_camera_finds_the_true_geometry():
    from swarmlight import calibration as cal
    cfg = cal.embed_camera_calibration(configmod.load())
    core = ArenaCore(cfg)
    board = cal.parse_projector_board("4x3", 256, 128, "4x4_50")
    view = core.render_camera_view(cal.make_board_image(board, core.proj_size))
    found = cal.find_projector_homography(view, board, core.proj_size)
    # the true projector px -> camera px map (through the floor and the real lens) over the board's area
    xs, ys = np.meshgrid(np.arange(64, 960, 32.0), np.arange(64, 704, 32.0))
    proj = np.stack([xs.ravel(), ys.ravel()], 1)
    floor = apply_h(np.linalg.inv(core.truth_homography()), proj)
    true_cam = core.camera_pixels(np.column_stack([floor, np.zeros(len(floor))]))
    est_cam = apply_h(found.homography_proj_to_cam, proj)
    err = np.hypot(*(est_cam - true_cam).T)
    assert np.sqrt(np.mean(err ** 2)) < 2.0            # a homography cannot model the lens: a little off


def test_led_colours_as_the_camera_sees_them():
    """The camera's LED pixels are gamma-encoded and sit on the lit chassis: linearised (arena.gamma) and
    with the chassis around the LED subtracted, every colour of the palette is told apart."""
    from services.arena.geometry import tag_to_floor
    from swarmlight import colours
    core = make()
    gamma = float(core.cfg["gamma"])
    names = list(colours.RGB)
    A = tag_to_floor(core.x, core.y, core.h, core.tag_m)
    seen = {}
    for start in range(0, len(names), core.n):
        sel = names[start:start + core.n]
        leds = [np.array(colours.rgb(sel[i])) / 255.0 if i < len(sel) else None for i in range(core.n)]
        img = core.renderer.render([], 0.25, core.ids, A, leds, np.random.default_rng(start))
        lin = (img.astype(float) / 255.0) ** gamma
        for i, name in enumerate(sel):
            w = np.array([*(A[i] @ np.array([*core.rt["led_offset"], 1.0]))[:2], core.top_m])
            u, v = np.round(core.camera_pixels(w)).astype(int)
            led = lin[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3).mean(0)
            ring = np.concatenate([lin[v - 5, u - 5:u + 6], lin[v + 5, u - 5:u + 6],
                                   lin[v - 5:v + 6, u - 5], lin[v - 5:v + 6, u + 5]]).mean(0)
            s = np.clip(led - ring, 0, None)[::-1]
            seen[name] = colours.classify(255 * s / s.max())[0]
    assert seen == {n: n for n in names}


def test_no_false_tag_around_a_real_one():
    """A tag's white quiet zone on the robot's dark body can read as a marker's border, the real marker inside as
    its bits: at OpenCV's default border tolerance the 8-robot session saw a false tag 32 around robot 6's at
    3.17 s (and lost robot 6 in that frame). [detect.aruco] maxErroneousBitsInBorderRate = 0.2 keeps it out."""
    from swarmlight.bench.link import session
    _, msgs, _ = session(["mission.follow_motion=true"], 8, 3.3, keep=True)
    frames = [m for t, m in msgs if t == "swarm/detect/markers"]
    assert len(frames) >= 95
    assert all({mk["id"] for mk in m["markers"]} <= set(range(8)) for m in frames)
    assert sum(len(m["markers"]) for m in frames) >= 0.99 * 8 * len(frames)


def test_truth_says_the_floor_and_counts_bodies_that_touch_or_leave_it():
    from services.arena import motion
    core = make("arena.robots=3")
    truth = [m for t, m in core.initial() if t == TRUTH_TOPIC][0]
    assert truth["floor_m"] == [core.floor_w, core.floor_h] and truth["collisions"] == [] == truth["off_floor"]
    r = core.body_r_m
    x, y = np.array([0.5, 0.5 + 1.9 * r, 2.0]), np.array([0.5, 0.5, 0.5])
    assert motion.touching(x, y, r) == {(0, 1)}
    assert motion.outside(np.array([r * 0.5, 0.5]), np.array([0.5, 0.5]), 1.0, 1.0, r) == {0}


def test_projector_light_remapped_tile_by_tile_equals_the_whole_remap():
    """The camera remaps the projector's light only where a lit projector tile reaches: the same light as remapping
    the whole image, for spots anywhere (an edge, a corner, straddling tiles) and for a full-screen board."""
    core = make()
    r = core.renderer
    rng = np.random.default_rng(3)
    h, w = core.proj_size[::-1]
    sparse = np.zeros((h, w), np.uint8)
    for x, y in [(0, 0), (w - 5, h - 5), (63, 64), (w // 2, h // 3), (200, 500)]:
        sparse[max(0, y - 6):y + 6, max(0, x - 6):x + 6] = rng.integers(1, 256)
    full = (rng.random((h, w)) > 0.5).astype(np.uint8) * 255
    for img in (sparse, full):
        into = np.zeros((r.h, r.w), np.float32)
        r._from_projector(img, into, 1.0)
        assert np.array_equal(into, r._from_projector(img).astype(np.float32))
    dark = np.zeros((r.h, r.w), np.float32)
    assert not r._from_projector(np.zeros((h, w), np.uint8), dark, 1.0).any()


def test_robots_repainted_only_where_they_moved_give_the_frames_of_a_whole_repaint():
    """The camera paints again only the robots that moved since its last frame (and those whose box meets a box
    painted over): byte for byte the frames a whole repaint gives, robots driving past and into each other."""
    from test_arena_link import Projector, send
    from swarmlight import link
    core = make("arena.robots=8", "arena.seed=4", "arena.floor_fill=0.4", "arena.camera_encoding=bgr8")
    states = []
    step = core.step

    def keep(topic, msg):
        out = step(topic, msg)
        states.extend(m for t, m in out if t == "camera_state")
        return [(t, m) for t, m in out if t != "camera_state"]

    core.step, core.defer_camera = keep, True
    p = Projector(core)
    p.dark(10)
    for robot, cmd in [(0, link.Command(5, 5, 800)), (3, link.Command(4, -4, 600)), (5, link.Command(-6, -6, 700))]:
        send(p, robot, cmd)
    p.dark(40)
    moved = sum(not np.array_equal(a["A"], b["A"]) for a, b in zip(states, states[1:]))
    assert moved >= 20 and len(states) - 1 - moved >= 5, (moved, len(states))     # frames with and without motion
    r = core.renderer
    for st in states:
        leds = [None if c is None else np.asarray(c) / 255.0 for c in st["led"]]
        cached = r.render(st["frames"], st["ambient"], core.ids, st["A"], leds, np.random.default_rng(st["m"]))
        kept, r._painted = r._painted, None
        whole = r.render(st["frames"], st["ambient"], core.ids, st["A"], leds, np.random.default_rng(st["m"]))
        r._painted = kept
        assert np.array_equal(cached, whole), st["m"]
