"""Detection never falls over: tags anywhere (partly or wholly off the image, crossing every edge and corner,
moving in and out at a fast robot's speed), drawn here by OpenCV apart from the project's own renderers
(services/detect/synth.py, the arena), through DetectCore with tracking on: it never raises, finds every tag
that has stood wholly inside the image with a readable size for a search's period, and reports no tag that is
not there (neither a false id nor a true id at a false place)."""
from __future__ import annotations

import math

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.detect.core import DetectCore
from conftest import bus_args, wait_until
from swarmlight import config as configmod

DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
QUIET = 1.5                 # the white square round a tag, in tag sides
READABLE_PX = 24            # a tag side the core must read (4 px a cell of a 4x4 tag's 6)
SEARCH_EVERY = 3            # [detect] full_search_every in these runs
FRAMES = 8
SIZES = ((640, 480), (1920, 1080))


def tile(tag_id: int, res: int = 96) -> np.ndarray:
    """The tag with its quiet zone, (q, q) gray, the tag itself res px across."""
    q = int(round(res * QUIET))
    out = np.full((q, q), 235, np.uint8)
    o = (q - res) // 2
    out[o:o + res, o:o + res] = np.where(cv2.aruco.generateImageMarker(DICT, tag_id, res, borderBits=1) > 127,
                                         235, 25)
    return out


def corners_at(cx: float, cy: float, side: float, angle: float) -> np.ndarray:
    """(4, 2) image corners of a square in ArUco's order (clockwise in the image from the top left)."""
    c, s = math.cos(angle), math.sin(angle)
    ex, ey = np.array([c, s]), np.array([-s, c])
    h = side / 2
    ctr = np.array([cx, cy])
    return np.array([ctr - h * ex - h * ey, ctr + h * ex - h * ey, ctr + h * ex + h * ey, ctr - h * ex + h * ey])


def draw(frame: np.ndarray, tag_id: int, cx: float, cy: float, side: float, angle: float) -> None:
    """The tag and its quiet zone warped into its own box of the frame (clipped to the image), antialiased."""
    t = tile(tag_id)
    q = t.shape[0]
    src = np.float32([[0, 0], [q, 0], [q, q], [0, q]])
    dst = corners_at(cx, cy, side * QUIET, angle).astype(np.float32)
    h, w = frame.shape
    x0, y0 = np.floor(dst.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(dst.max(axis=0)).astype(int) + 2
    bx0, by0, bx1, by1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if bx1 <= bx0 or by1 <= by0:
        return
    m = cv2.getPerspectiveTransform(src, dst - np.float32([bx0, by0]))
    size = (bx1 - bx0, by1 - by0)
    img = cv2.warpPerspective(t, m, size, flags=cv2.INTER_AREA)
    alpha = cv2.warpPerspective(np.full((q, q), 255, np.uint8), m, size, flags=cv2.INTER_AREA) / 255.0
    roi = frame[by0:by1, bx0:bx1]
    roi[:] = np.round(alpha * img + (1 - alpha) * roi).astype(np.uint8)


def inside(cx, cy, side, angle, size, margin: float) -> bool:
    w, h = size
    c = corners_at(cx, cy, side * margin, angle)
    return bool(c[:, 0].min() >= 1 and c[:, 1].min() >= 1 and c[:, 0].max() <= w - 2 and c[:, 1].max() <= h - 2)


@st.composite
def scenes(draw_):
    size = draw_(st.sampled_from(SIZES))
    w, h = size
    n = draw_(st.integers(1, 14))
    speed = 12.0 if w > 1000 else 6.0        # px a frame: a fast robot (0.3 m/s at 30 fps) in either camera
    tags = []
    ids = draw_(st.lists(st.integers(0, 49), min_size=n, max_size=n, unique=True))
    for tid in ids:
        side = draw_(st.floats(12.0, 110.0 if w > 1000 else 70.0))
        # where it starts: anywhere, or astride an edge or a corner, partly or wholly off the image
        where = draw_(st.sampled_from(("free", "left", "right", "top", "bottom", "corner")))
        off = draw_(st.floats(-1.2, 1.2)) * side
        x = draw_(st.floats(-side, w + side))
        y = draw_(st.floats(-side, h + side))
        if where == "left":
            x = off
        elif where == "right":
            x = w - 1 + off
        elif where == "top":
            y = off
        elif where == "bottom":
            y = h - 1 + off
        elif where == "corner":
            x = off if draw_(st.booleans()) else w - 1 + off
            y = draw_(st.floats(-1.2, 1.2)) * side + (0 if draw_(st.booleans()) else h - 1)
        vx, vy = (draw_(st.floats(-speed, speed)) for _ in range(2))
        angle, spin = draw_(st.floats(-math.pi, math.pi)), draw_(st.floats(-0.08, 0.08))
        tags.append((tid, x, y, side, angle, vx, vy, spin))
    background = draw_(st.integers(60, 170))
    return size, tags, background


def keep_apart(tags):
    """The tags whose quiet zones never touch one of an earlier tag in any frame (drawn tags do not overlap)."""
    kept = []
    for t in tags:
        ok = True
        for u in kept:
            reach = (t[3] + u[3]) * QUIET * math.sqrt(0.5) + 4
            for k in range(FRAMES):
                if math.hypot(t[1] + k * t[5] - u[1] - k * u[5], t[2] + k * t[6] - u[2] - k * u[6]) < reach:
                    ok = False
                    break
            if not ok:
                break
        if ok:
            kept.append(t)
    return kept


def config() -> dict:
    return configmod.merge(configmod.load(None, []),
                           {"detect": {"tracking": True, "full_search_every": SEARCH_EVERY}})


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scenes())
def test_detect_core_never_raises_finds_every_tag_inside_and_no_false_one(scene):
    size, tags, background = scene
    tags = keep_apart(tags)
    core = DetectCore(config())
    rng = np.random.default_rng(len(tags))
    inside_for = {t[0]: 0 for t in tags}          # frames in a row each tag has stood wholly inside
    for k in range(FRAMES):
        frame = np.full((size[1], size[0]), background, np.uint8)
        now = {}
        for tid, x, y, side, angle, vx, vy, spin in tags:
            cx, cy, a = x + k * vx, y + k * vy, angle + k * spin
            draw(frame, tid, cx, cy, side, a)
            now[tid] = (cx, cy, side, a)
        frame = np.clip(frame + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)
        got = core.detect_image(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR), stamp_ns=(k + 1) * 33_333_333)
        found = {m["id"]: m for m in got}
        for tid, (cx, cy, side, a) in now.items():
            ok = inside(cx, cy, side, a, size, QUIET) and side >= READABLE_PX
            inside_for[tid] = inside_for[tid] + 1 if ok else 0
        for m in got:
            assert m["id"] in now, f"frame {k}: tag {m['id']} reported, not in the scene"
            cx, cy, side, _ = now[m["id"]]
            err = math.hypot(m["centre"][0] - cx, m["centre"][1] - cy)
            assert err < 0.25 * side, f"frame {k}: tag {m['id']} reported {err:.1f} px off its place"
        for tid, run in inside_for.items():
            if run > SEARCH_EVERY or run == k + 1:
                assert tid in found, (f"frame {k}: tag {tid} {now[tid]} wholly inside for {run} frames, not found; "
                                      f"counters {core.last_counters}")


def test_a_tag_that_leaves_the_frame_and_comes_back_costs_the_detect_service_no_step_error(procs, endpoint, hub,
                                                                                           tmp_path):
    """Real processes over real zenoh: capture reads the frames from files, detect (tracking on) takes them. Tag 7
    (60 px) drives out past the right edge at 16 px a frame (its predicted corners leave the image while its last
    ones were on it: before the fix every frame after that raised) and back in; three tags stand still. Every frame is
    answered, with the standing tags in it, tag 7 again once back, and detect counts no step error."""
    steps = [540 + 16 * k for k in range(12)] + [716 - 16 * k for k in range(12)] + [540] * 6
    for k, x in enumerate(steps):
        frame = np.full((480, 640), 120, np.uint8)
        for tid, cx, cy in ((1, 100, 100), (2, 300, 240), (3, 120, 380)):
            draw(frame, tid, cx, cy, 40, 0.2)
        draw(frame, 7, x, 240, 60, 0.0)
        cv2.imwrite(str(tmp_path / f"f{k:03d}.png"), frame)
    got, tel = [], []
    hub.subscribe("swarm/detect/markers", lambda t, m: got.append(m))
    hub.subscribe("swarm/telemetry/detect", lambda t, m: tel.append(m))
    det = procs.swarmlight("service", "detect", *bus_args(endpoint), "--set", "detect.tracking=true",
                           "--set", "detect.full_search_every=4", name="detect")
    wait_until(lambda: any(r["service"] == "detect" for r in hub.alive(0.3)), 30, what="detect alive")
    procs.swarmlight("service", "capture", *bus_args(endpoint), "--source", f"images:{tmp_path}/*.png",
                     "--fps", "10", "--lossless", name="capture")
    wait_until(lambda: len(got) >= len(steps), 60, what="every frame's detections")
    wait_until(lambda: any(m["counters"].get("in:swarm/capture/frame", 0) >= len(steps) for m in tel), 10,
               what="detect's telemetry after the last frame")
    assert det.poll() is None, procs.output(det)
    counters = [m["counters"] for m in tel if m["counters"]][-1]
    assert counters.get("step_errors", 0) == 0, procs.output(det)
    ids = [{mk["id"] for mk in m["markers"]} for m in got]
    assert all({1, 2, 3} <= s for s in ids), ids
    assert 7 in ids[0] and 7 not in ids[12] and all(7 in s for s in ids[-3:]), ids
