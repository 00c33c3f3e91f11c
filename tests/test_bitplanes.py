"""Bit-plane mode (docs/projector.md): the config's mode tables, LinkTiming in slots, the project core packing a
refresh's 24 slots into each spot's RGB888 pixels in the module's plane order, and the packed image itself."""
import numpy as np
import pytest

from services.project.core import ProjectCore
from swarmlight import config, link, topics
from swarmlight.projector_image import (pack_planes, packed_values, plane_bits, render_planes, time_average,
                                        unpack_planes)

LCR4500 = [f"{c}{k}" for c in "GRB" for k in range(8)]
IDENTITY = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]


def test_the_mode_tables_go_under_the_command_line():
    video = config.load()
    fast = config.load(sets=['projector.mode="bitplanes"'])
    assert video["link"]["poll_ms"] == 1.0 and video["arena"]["highpass_tau_s"] == 0.5
    assert fast["link"]["poll_ms"] == fast["bitplanes"]["link"]["poll_ms"] < 0.1
    assert fast["arena"]["highpass_tau_s"] == fast["bitplanes"]["arena"]["highpass_tau_s"]
    mine = config.load(sets=["link.poll_ms=0.016", "projector.mode=bitplanes"])     # a --set wins, in any order
    assert mine["link"]["poll_ms"] == 0.016 and mine["arena"]["highpass_tau_s"] == fast["arena"]["highpass_tau_s"]
    with pytest.raises(config.ConfigError):
        config.load(sets=["projector.mode=bitplane"])


def test_link_timing_counts_slots_and_seconds():
    cfg = config.load(sets=["projector.mode=bitplanes"])
    t = link.LinkTiming.from_config(cfg["link"], 60.0, 30.0, link.slots_per_refresh(cfg["projector"]))
    video = config.load()
    v = link.LinkTiming.from_config(video["link"], 60.0, 30.0, link.slots_per_refresh(video["projector"]))
    assert (t.planes, t.slot_hz, v.planes, v.slot_hz) == (24, 1440.0, 1, 60.0)
    assert t.bit_s == pytest.approx(1 / 1440) and t.frame_of(10 ** 9) == 1440
    # the same ACK wait in seconds: 40 slots at 60 Hz, 961 at 1,440 (0.667 s)
    assert v.ack_wait_bits == 40 and t.ack_wait_bits == 961
    assert t.ack_wait_bits * t.bit_s == pytest.approx(v.ack_wait_bits * v.bit_s, rel=0.01)
    # what is final ends on a refresh: the horizon is a refresh's first slot
    assert t.refresh_slot_at_or_after(1) == 24 and t.refresh_slot_at_or_after(0) == 0
    assert v.refresh_slot_at_or_after(1) == 1
    assert t.frame_start_ns(24) == v.frame_start_ns(1)
    with pytest.raises(ValueError, match="ack_timeout"):   # the windows follow from the camera period
        link.LinkTiming.from_config({**cfg["link"], "ack_timeout_s": 0.1}, 60.0, 30.0, 24)


def test_plane_order_packs_the_modules_patterns():
    bits = plane_bits(LCR4500)
    assert bits[:3] == [8, 9, 10] and bits[8] == 16 and bits[16] == 0
    levels = [1, 0] * 12
    v = pack_planes(levels, bits)
    assert unpack_planes(np.array([v]), bits)[0].tolist() == levels
    with pytest.raises(ValueError):
        plane_bits(["G0", "G0"])
    with pytest.raises(ValueError):
        plane_bits(["X3"])


def _core():
    cfg = config.load(sets=["projector.mode=bitplanes"])
    return ProjectCore({"projector": cfg["projector"], "homography_cam_to_proj": IDENTITY, "lockstep": True})


def test_project_core_packs_each_refresh_slots_into_the_spot_pixels():
    core = _core()
    bits = plane_bits(LCR4500)
    square = [[100, 100], [140, 100], [140, 140], [100, 140]]
    det = {"stamp_ns": 0, "markers": [{"id": 3, "spot": {"outline": square}}]}
    slots = ([1, 0, 1, 1, 0, 0, 0, 1, 1, 1] * 3)[:28]          # 28 slots from slot 20: refreshes 0 and 1
    sched = {"stamp_ns": 0, "based_on_stamp_ns": 0, "horizon_frame": 48,
             "entries": [{"robot": 3, "first_frame": 20, "frames_per_bit": 1, "bits": slots, "kind": "packet"}]}
    assert core.step(topics.DETECT_MARKERS, det) == []
    out = [m for _, m in core.step(topics.PROTOCOL_SCHEDULE, sched)]
    assert [m["frame_index"] for m in out] == [0, 1] and all(m["planes"] == 24 for m in out)
    shown = []
    for m in out:
        img = render_planes(m)
        inside = unpack_planes(packed_values(img)[120, 120], bits).tolist()
        assert unpack_planes(packed_values(img)[50, 50], bits).tolist() == [0] * 24
        shown += inside
    assert shown[20:48] == slots and shown[:20] == [0] * 20


def test_the_camera_sees_the_planes_time_average():
    bits = plane_bits(LCR4500)
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = 255
    img[0, 1] = [0, 255, 0]                         # G: planes 0..7
    w = {b: 1 / 24 for b in bits}
    avg = time_average(img, w)
    assert avg[0, 0] == pytest.approx(1.0) and avg[0, 1] == pytest.approx(8 / 24) and avg[1, 1] == 0


def test_the_window_shows_every_packed_pixel_exactly_on_a_real_x_server(xvfb, monkeypatch):
    """Each of a pixel's 24 bits is a slot: the screen must hold the frame's values, none scaled, filtered or
    colour-managed. Read back from the X server (mss) and compared pixel for pixel."""
    import mss

    from services.project.window import Window
    from swarmlight.projector_image import draw_frame_code, read_frame_code

    monkeypatch.setenv("DISPLAY", xvfb)
    w = Window(0, (1024, 768), exact=True)
    w.vsync_period_ns(1e9 / 60)
    rng = np.random.default_rng(5)
    spots = [{"robot": r, "level": 1, "planes": int(rng.integers(1, 1 << 24)),
              "outline": [[x, y], [x + 37.3, y + 2.1], [x + 30.6, y + 41.7], [x - 3.2, y + 33.9]]}
             for r, (x, y) in enumerate([(100.5, 100.25), (400, 300), (700.75, 500.5)])]
    img = render_planes({"frame_index": 7, "width": 1024, "height": 768, "spots": spots})
    img[600:640, 20:276] = rng.integers(0, 256, (40, 256, 3), dtype=np.uint8)   # every value of every channel
    img[650:651, 20:276] = np.arange(256, dtype=np.uint8)[:, None]              # an anti-aliasing filter smears it
    draw_frame_code(img, 7)
    w.show(img)
    with mss.MSS(display=xvfb) as sct:
        shown = np.asarray(sct.grab(sct.monitors[1]))[:, :, 2::-1]             # BGRA -> RGB
    from swarmlight.commands.emulate import ScreenGrabber
    grabber = ScreenGrabber(xvfb, (1024, 768), rgb=True)      # the emulator's eye: the whole screen, and boxes
    whole, boxes = grabber.grab(), grabber.grab_boxes([(95, 95, 150, 150), (600, 640, 700, 660)])
    grabber.close()
    w.close()
    assert np.array_equal(whole, shown)
    assert np.array_equal(boxes[95:150, 95:150], shown[95:150, 95:150]) and not boxes[:95].any()
    assert np.array_equal(boxes[640:660, 600:700], shown[640:660, 600:700])
    assert shown.shape == img.shape
    bad = np.argwhere(np.any(shown != img, axis=2))
    assert len(bad) == 0, f"{len(bad)} pixels altered, first at {bad[:3].tolist()}"
    assert read_frame_code(shown) == 7
    assert packed_values(shown)[120, 115] == spots[0]["planes"]


@pytest.mark.parametrize("clock_error", [-0.05, 0.05])
def test_the_fast_robot_receives_setpoints_back_to_back_at_1440_slots_a_second(clock_error):
    """The receiver model with its 8 us timer behind the fast robot's front end (the [bitplanes.arena] values), its
    clock 5 % off: every frame of a stream decoded, none wrong; one that misses the stream's start locks on."""
    from services.arena import linecode
    cfg = config.load(sets=["projector.mode=bitplanes"])
    t = link.LinkTiming.from_config(cfg["link"], 60.0, 30.0, 24)
    r = linecode.receive(160, 8, cfg["arena"], t.slot_hz, clock_error, 3, timing=t)
    assert r == {"frames": 160, "decoded": 160, "wrong": 0}
    r = linecode.receive(160, 8, cfg["arena"], t.slot_hz, clock_error, 4, cut=True, timing=t)
    assert r["wrong"] == 0 and r["resync_max"] <= 14 and r["decoded"] >= r["frames"] - 8 * 15


def test_the_paper_robot_cannot_read_bitplanes():
    """The paper's receiver polls at 1 ms: fewer than 4 polls a 694 us slot is refused, not run."""
    with pytest.raises(ValueError, match="poll_ms"):
        link.LinkTiming.from_config({"poll_ms": 1.0}, 60.0, 30.0, 24)


def test_the_project_bench_draws_every_robot_each_refresh():
    from swarmlight.bench import bitplanes
    r = bitplanes.measure(12, refreshes=3)
    assert r["spots"] == 12 and r["cpu_ms_mean"] > 0 and r["refresh_ms"] == pytest.approx(16.667, abs=1e-3)


def test_the_closed_loop_in_bit_plane_mode_acks_every_command_sooner():
    """Every core in one process, lockstep (swarmlight.inprocess): 2 robots, 4 s at 1,440 slots a second and a
    30 fps camera: the commands are acked, none wrong, and a command takes about three camera frames, not 0.27 s."""
    from swarmlight.bench import link as linkbench
    s, _, _ = linkbench.session(["projector.mode=bitplanes"], 2, 4.0)
    t = s["total"]
    assert t["packets_acked"] >= 8 and t["packets_failed"] == 0 and t["commands_wrong"] == 0
    assert t["latency_s"]["median"] <= 0.12


def test_the_emulator_counts_the_planes_the_path_changed():
    from services.arena.emulator import plane_errors
    from swarmlight.projector_image import FRAME_CODE_CELL, draw_frame_code
    bits = plane_bits(LCR4500)
    img = draw_frame_code(np.zeros((768, 1024, 3), np.uint8), 12345)
    assert plane_errors(img, bits) == 0
    one = img.copy()
    one[FRAME_CODE_CELL // 2, FRAME_CODE_CELL // 2, 1] ^= 4           # the start cell's G2
    assert plane_errors(one, bits) == 1
    limited = (16 + img.astype(int) * 219 // 255).astype(np.uint8)   # a limited-range (16-235) HDMI path
    assert plane_errors(limited, bits) > 26


def test_video_mode_frames_are_the_papers_as_before():
    """The default mode stays the paper's projector: a slot a refresh, frame messages without bit-plane keys."""
    cfg = config.load()
    core = ProjectCore({"projector": cfg["projector"], "homography_cam_to_proj": IDENTITY, "lockstep": True})
    square = [[100, 100], [140, 100], [140, 140], [100, 140]]
    core.step(topics.DETECT_MARKERS, {"stamp_ns": 0, "markers": [{"id": 3, "spot": {"outline": square}}]})
    out = core.step(topics.PROTOCOL_SCHEDULE, {"stamp_ns": 0, "based_on_stamp_ns": 0, "horizon_frame": 2, "entries": [
        {"robot": 3, "first_frame": 0, "frames_per_bit": 1, "bits": [1, 0], "kind": "packet"}]})
    assert [m["spots"][0]["level"] for _, m in out] == [1, 0]
    assert all("planes" not in m and "mode" not in m and "planes" not in m["spots"][0] for _, m in out)
