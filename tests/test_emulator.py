"""`swarmlight emulate`'s own parts: the frame codes it reads, the commands the light carried, the calibration
error against the true geometry, and its camera: an MJPEG stream that cv2.VideoCapture reads as a network camera."""
import threading
import time

import cv2
import pytest
import numpy as np

from swarmlight.startup import NoFrames
from services.arena.emulator import CODE_SPAN, FrameCodeLog, LightReceiver, calibration_error_px
from swarmlight import link as linkmod
from services.arena.emulated_camera import STREAM_PATH, CameraServer
from swarmlight.procs import free_port

pytestmark = pytest.mark.realtime   # paced by the wall clock: run alone (make test), never beside other tests


def test_frame_codes_count_repeats_and_missing_across_the_wrap():
    log = FrameCodeLog()
    for code in [None, CODE_SPAN - 2, CODE_SPAN - 1, CODE_SPAN - 1, 0, 2, None, 3]:
        log.saw(code)
    # indices S-2, S-1, S, S+2, S+3 seen (S = the wrap); S-1 twice; S+1 never
    assert log.report() == {"frames_seen": 5, "repeats": 1, "missing": 1, "not_looked": 0, "lag_frames": None}
    assert log.unreadable == 2


def test_a_clean_run_of_codes_has_no_repeats_and_none_missing():
    log = FrameCodeLog()
    for k in range(1000, 1100):
        log.saw(k % CODE_SPAN)
    assert log.report() == {"frames_seen": 100, "repeats": 0, "missing": 0, "not_looked": 0, "lag_frames": None}


def test_a_frame_unseen_because_the_world_did_not_look_is_not_missing():
    """The world fell behind for a refresh (no grab in slot 102) and lit the floor as last seen: the index it would
    have read is not counted missing (the screen may have shown it), but apart; a gap in grabs of consecutive
    slots is missing; so is an unreadable grab's."""
    log = FrameCodeLog()
    for code, slot in [(10, 100), (11, 101), (13, 103), (14, 104), (16, 105), (None, 106), (18, 107)]:
        log.saw(code, slot=slot)
    r = log.report()
    assert (r["missing"], r["not_looked"], r["frames_seen"]) == (2, 1, 6)


def test_the_screens_lag_is_the_frame_due_minus_the_frame_seen_across_the_wrap():
    log = FrameCodeLog()
    for j in range(100):                  # the screen 3 frames behind, 9 for one grab, across the code's wrap
        due = 5 * CODE_SPAN - 50 + j
        log.saw((due - (9 if j == 40 else 3)) % CODE_SPAN, due)
    assert log.report()["lag_frames"] == {"median": 3, "max": 9}


def lit_frames(cmd, gap=5, ack=True):
    slots = linkmod.encode(cmd)
    return [0] * gap + slots + [0] * 6 + ([1] if ack else []) + [0] * gap


def test_the_light_carries_packets_and_executed_commands_are_checked_against_them():
    rx = LightReceiver(2)
    cmd = linkmod.Command(3, 3, 400)
    seq = lit_frames(cmd)
    for k, bit in enumerate(seq):
        rx.step(np.array([bit, 0], bool), k * 16_666_667, np.array([bit, 0.0]))
    assert rx.packets == 1 and rx.acks == 1
    t = len(seq) * 16_666_667
    assert rx.executed({"robot": 0, "t_ns": t, "command": cmd.as_dict()}) is True
    assert rx.executed({"robot": 0, "t_ns": t, "command": {"left": -3, "right": 3, "duration_ms": 400}}) is False
    assert rx.executed({"robot": 1, "t_ns": t, "command": cmd.as_dict()}) is False    # nothing sent to robot 1
    assert (rx.right, rx.wrong) == (1, 2)
    # a wrong one is described: what ran, against the packets the light had carried to that robot
    assert rx.wrongs[0] == {"robot": 0, "t_s": round(t / 1e9, 3),
                            "executed": {"left": -3, "right": 3, "duration_ms": 400},
                            "light_carried": [{"t_s": rx.wrongs[0]["light_carried"][0]["t_s"], "left": 3, "right": 3,
                                               "duration_ms": 400}],
                            "panel_light": [1.0 * b for b in seq[-48:]]}   # the light it was read from
    assert rx.wrongs[1]["light_carried"] == []


def test_a_dual_receivers_commands_and_setpoints_are_judged_each_in_its_own_layout():
    """[link] layout = "setpoint+motion8crc": a motion8crc command (header 1 1 0) and its ACK, then setpoint frames
    (header 1 0): the ideal receiver parses the command (the setpoints' 1 0 is no command header), and each executed
    command and run setpoint is judged against the light in its own layout; the dual name was refused before."""
    rx = LightReceiver(1, "setpoint+motion8crc")
    cmd, sp = linkmod.Command(3, -3, 400), linkmod.Setpoint(4, 2, 1000, 1)
    light = [0] * 5 + linkmod.encode(cmd, "motion8crc", 1) + [0] * 6 + [1] + [0] * 20
    light += linkmod.encode_setpoint(sp) * 2 + [0] * 5
    for k, bit in enumerate(light):
        rx.step(np.array([bit], bool), k * 16_666_667)
        if k == len(light) - 58:                             # judged as the events come: the command after its ACK
            assert rx.executed({"robot": 0, "t_ns": (k + 1) * 16_666_667, "command": cmd.as_dict()}) is True
    t = len(light) * 16_666_667
    assert (rx.packets, rx.acks) == (1, 1)
    assert rx.setpoint({"robot": 0, "t_ns": t, "command": sp.as_dict()}) is True
    assert rx.setpoint({"robot": 0, "t_ns": t, "command": {**sp.as_dict(), "counter": 2}}) is False
    assert (rx.right, rx.wrong, rx.setpoints_right, rx.setpoints_wrong) == (1, 0, 1, 1)


def test_the_packet_after_an_unacknowledged_one_is_seen():
    """A packet the robot decoded but the base station never acknowledged, then (at retry_frame, when every robot
    has given up waiting) a different command, acknowledged and executed: the light carried it, so it is right."""
    T = linkmod.LinkTiming()
    rx = LightReceiver(1, timing=T)
    a, b = linkmod.Command(2, 2, 200), linkmod.Command(-4, 4, 300)
    first = linkmod.encode(a, "motion8", 0)
    gap = T.retry_frame(0, len(first)) - len(first)
    bits = first + [0] * gap + linkmod.encode(b, "motion8", 1) + [0, 1] + [0] * 30
    for k, bit in enumerate(bits):
        rx.step(np.array([bit], bool), k * 16_666_667)
    assert rx.packets == 2
    t_ack = (len(first) + gap + len(first) + 1) * 16_666_667
    assert rx.executed({"robot": 0, "t_ns": t_ack, "command": b.as_dict()}) is True


def feed(rx, levels, period=16_666_667):
    """One level (fraction of the panel lit) a projector frame; lit for the ideal receiver past LIT_FRACTION."""
    from swarmlight.commands.emulate import LIT_FRACTION
    for k, v in enumerate(levels):
        rx.step(np.array([v > LIT_FRACTION]), k * period, np.array([v]))
    return len(levels) * period


def test_a_spot_trailing_a_moving_robot_still_carries_its_command():
    """A spot that lights only part of a moving robot's panel (0.15 of it) is a 1 the robot's front end may read:
    the command it executed is right, though the ideal receiver's threshold missed the packet; a fully lit slot
    where the frame has a 0 (a shifted bit) is not light that could carry it."""
    cmd = linkmod.Command(-7, 7, 300)
    slots = linkmod.encode(cmd, "motion8", 1)
    partial = [0.15 if b and k < 6 else float(b) for k, b in enumerate(slots)]
    rx = LightReceiver(1)
    t = feed(rx, [0.0] * 5 + partial + [0.0] * 6 + [1.0] + [0.0] * 3)
    assert rx.packets == 0                                    # the ideal receiver saw no packet ...
    assert rx.executed({"robot": 0, "t_ns": t, "command": cmd.as_dict()}) is True      # ... yet it was carried
    shifted = [0.0] + [float(b) for b in slots[:-1]]
    rx = LightReceiver(1)
    t = feed(rx, [0.0] * 5 + shifted + [0.0] * 6 + [1.0] + [0.0] * 3)
    assert rx.executed({"robot": 0, "t_ns": t, "command": cmd.as_dict()}) is False


def test_an_ack_it_was_not_waiting_for_does_not_hide_the_next_packet():
    """A lone 1 (an ACK of a packet the ideal receiver missed) reads as an all-zero frame, which the base station
    never sends: no packet, no ACK wait, so the next header is a header (waiting, it was taken for the ACK, and
    every later packet's ACK then for a header: 5 commands of one robot judged wrong in a row)."""
    cmd = linkmod.Command(4, -4, 600)
    rx = LightReceiver(1)
    t = feed(rx, [0.0] * 3 + [1.0] + [0.0] * 14 + [float(b) for b in linkmod.encode(cmd)] + [0.0] * 5 + [1.0, 0.0])
    assert rx.packets == 1 and rx.sent[0][-1][1] == cmd
    assert rx.executed({"robot": 0, "t_ns": t, "command": cmd.as_dict()}) is True


def test_a_frame_with_a_parity_error_carries_no_packet():
    rx = LightReceiver(1)
    slots = linkmod.encode(linkmod.Command(2, 2, 200))
    slots[3] ^= 1
    for k, bit in enumerate([0, 0] + slots + [0] * 30):
        rx.step(np.array([bit], bool), k)
    assert rx.packets == 0


def test_calibration_error_is_zero_for_the_truth_and_grows_with_a_shift():
    from swarmlight import config as configmod
    from swarmlight.calibration import embed_camera_calibration
    from services.arena.core import ArenaCore
    cfg = embed_camera_calibration(configmod.load(None, ["arena.robots=2"]))
    core = ArenaCore({k: cfg.get(k, {}) for k in ("arena", "projector", "camera", "robot_types", "link")})
    # the true camera -> projector map of the floor, from the undistorted pinhole: a homography up to the lens
    floor = np.array([[x, y] for x in np.linspace(0.05, core.floor_w - 0.05, 6)
                      for y in np.linspace(0.05, core.floor_h - 0.05, 5)])
    cam = core.camera_pixels(np.column_stack([floor, np.zeros(len(floor))]))
    proj = cv2.perspectiveTransform(floor.reshape(-1, 1, 2), core.truth_homography()).reshape(-1, 2)
    h, _ = cv2.findHomography(cam, proj, 0)
    size = (core.floor_w, core.floor_h)
    fit = calibration_error_px(h, core.truth_homography(), core.camera_pixels, size)
    shifted = np.array([[1, 0, 10.0], [0, 1, 0], [0, 0, 1]]) @ h          # 10 projector px off
    off = calibration_error_px(shifted, core.truth_homography(), core.camera_pixels, size)
    assert fit < 1.0 < 3.0 < off


def test_the_camera_stream_is_read_by_cv2_videocapture():
    port = free_port()
    server = CameraServer("127.0.0.1", port).start()
    stop = threading.Event()

    def feed():
        k = 0
        while not stop.is_set():
            img = np.full((120, 160, 3), (k * 20) % 256, np.uint8)
            cv2.putText(img, str(k), (10, 60), cv2.FONT_HERSHEY_SIMPLEX, 1, (0, 0, 255), 2)
            server.publish(cv2.imencode(".jpg", img)[1].tobytes())
            k += 1
            time.sleep(1 / 30)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    try:
        cap = cv2.VideoCapture(f"http://127.0.0.1:{port}{STREAM_PATH}", cv2.CAP_FFMPEG)
        assert cap.isOpened()
        shapes = []
        for _ in range(5):
            ok, img = cap.read()
            assert ok
            shapes.append(img.shape)
        cap.release()
        assert shapes == [(120, 160, 3)] * 5
        import urllib.request
        import urllib.error
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/other", timeout=5)
            raise AssertionError("another path answered")
        except urllib.error.HTTPError as e:
            assert e.code == 404
    finally:
        stop.set()
        t.join()
        server.close()


def test_the_latency_is_the_first_camera_frame_past_half_the_step():
    from swarmlight.startup import latency_from_levels
    S = 1_000_000_000
    shown = 10 * S
    frames = [({"stamp_ns": shown + k * S // 30}, v) for k, v in enumerate([20, 20, 60, 100, 100, 100, 100, 100])]
    markers = {m["stamp_ns"]: m["stamp_ns"] / 1e9 + 0.06 for m, _ in frames}     # detections 60 ms after each
    lat = latency_from_levels(20.0, shown, frames, markers, 60.0, 30.0)
    assert lat.projector_to_camera_s == pytest.approx(2 / 30)       # frame 2: 60 is half way from 20 to 100
    assert lat.camera_to_detections_s == pytest.approx(0.06)
    assert lat.lead_frames == 3                                      # ceil((60 - 33.3) / 16.7) + 1


def test_several_steps_give_the_fastest_path_and_the_median_detection_delay():
    """Every delay in a step only adds (the wait for the next exposure, a busy machine): the fastest step is the
    camera path's own latency; one slow step (137 ms, where the others read 40 to 60) must not set it."""
    from swarmlight.startup import Latency, fastest
    lat = fastest([Latency(0.081, 0.057, 3), Latency(0.137, 0.101, 6), Latency(0.049, 0.026, 1),
                   Latency(0.060, 0.030, 2), Latency(0.052, None, 2)])
    assert lat.projector_to_camera_s == pytest.approx(0.049)
    assert lat.camera_to_detections_s == pytest.approx(0.057)        # the median of the four measured
    assert lat.lead_frames == 2
    assert lat.as_dict()["projector_to_camera_steps_s"] == [0.081, 0.137, 0.049, 0.06, 0.052]


def test_the_latency_step_watches_camera_frames_from_when_the_pattern_went_on_screen():
    """A projector 12 frames behind its timeline (refreshes missed at start-up: each index is shown once) shows
    the pattern 200 ms after its frame's stamp. The step watches AFTER_FRAMES camera frames past the presented
    time, so the last ones show the light (counted from the stamp, it stopped before they came)."""
    from swarmlight.startup import AFTER_FRAMES, enough_after, latency_from_levels, on_screen_ns
    S = 1_000_000_000
    frame = {"stamp_ns": 10 * S, "presented_ns": 10 * S + 200_000_000, "board": True}
    shown_ns = on_screen_ns(frame)
    lit_from = shown_ns + 60_000_000                 # the camera's latency
    after = []
    for k in range(60):                              # camera frames at 30 fps from the frame's stamp on
        t = frame["stamp_ns"] + k * S // 30
        after.append(({"stamp_ns": t}, 100.0 if t >= lit_from else 20.0))
        if enough_after(after, shown_ns):
            break
    assert not enough_after(after[:-1], shown_ns)
    assert sum(m["stamp_ns"] >= shown_ns for m, _ in after) == AFTER_FRAMES
    assert sum(m["stamp_ns"] >= frame["stamp_ns"] for m, _ in after) > AFTER_FRAMES + 5
    lat = latency_from_levels(20.0, shown_ns, after, {}, 60.0, 30.0)
    assert lat.projector_to_camera_s == pytest.approx(2 / 30)      # the first frame at or past 60 ms


def test_a_camera_that_does_not_see_the_projector_is_a_named_error():
    from swarmlight.calibration import CalibrationError
    from swarmlight.startup import latency_from_levels
    frames = [({"stamp_ns": k}, 20.0) for k in range(10)]
    with pytest.raises(CalibrationError, match="does not see the projector") as e:
        latency_from_levels(20.0, 0, frames, {}, 60.0, 30.0)
    assert not isinstance(e.value, NoFrames)                         # a fault of the set-up: not tried again


def test_too_few_camera_frames_for_the_latency_is_worth_another_try():
    """A machine too busy for a moment gives no frame after the pattern: first_run measures again (NoFrames),
    where a camera that does not see the projector is final."""
    from swarmlight.startup import latency_from_levels
    with pytest.raises(NoFrames, match="no camera frame came after the pattern"):
        latency_from_levels(20.0, 10, [({"stamp_ns": k}, 20.0) for k in range(10)], {}, 60.0, 30.0)


def test_emulate_without_an_x_display_is_a_named_error(procs):
    p = procs.swarmlight("emulate", "--robots", "2", "--display", ":0.987",
                         "--camera-listen", f"127.0.0.1:{free_port()}", "--duration", "1")
    assert p.wait(120) == 2
    assert "cannot open X display ':0.987'" in procs.output(p)


def test_up_on_hardware_gives_capture_the_camera_and_project_its_monitor():
    from swarmlight import topology
    cap = topology.service_argv("capture", lockstep=False, source="http://127.0.0.1:8081/camera.mjpg", sim=False)
    assert cap[cap.index("--source") + 1] == "http://127.0.0.1:8081/camera.mjpg"
    proj = topology.service_argv("project", lockstep=False, display="window", monitor=1, sim=False)
    assert proj[proj.index("--display") + 1] == "window" and proj[proj.index("--monitor") + 1] == "1"
    assert "--epoch" not in proj                    # hardware: frame 0 at the Unix epoch, stamps are wall clock
    assert topology.services("all", sim=False) == ["record", "capture", "detect", "protocol", "project", "mission"]


def test_the_latency_is_timed_from_the_board_asked_for_not_an_earlier_one_still_coming_in():
    from swarmlight.startup import shown_since
    asked = 5_000_000_000
    assert not shown_since({"frame_index": 1, "stamp_ns": 0, "presented_ns": asked - 1, "board": {}}, asked)
    assert shown_since({"frame_index": 2, "stamp_ns": 0, "presented_ns": asked + 16_666_667, "board": {}}, asked)
    assert shown_since({"frame_index": 3, "stamp_ns": 50, "board": {}}, asked)      # lockstep: frame time


def test_an_ack_shown_for_two_refreshes_is_one_ack_not_an_ack_and_a_header():
    """A repeated refresh stretches the ACK bit: the ideal receiver took its second frame for a header, and the dark
    frames after it for a sync (0, 0, 100 ms) the base station never sent: the next command was judged wrong."""
    rx = LightReceiver(1)
    cmd = linkmod.Command(3, 3, 400)
    seq = lit_frames(cmd)
    ack = len(seq) - 1 - seq[::-1].index(1)          # the ACK's frame: the last lit one
    seq = seq[:ack + 1] + [1] + seq[ack + 1:] + [0] * 40
    for k, bit in enumerate(seq):
        rx.step(np.array([bit], bool), k * 16_666_667)
    assert rx.packets == 1 and rx.acks == 1 and [c for _, c in rx.sent[0]] == [cmd]


def test_the_panels_boxes_hold_all_the_light_they_read_and_the_camera_takes_only_flagged_frames():
    """emulate grabs the whole screen only for a refresh a camera exposure takes in, else the panels' boxes: the
    panels read the same light from those boxes, and no camera frame holds the light of an unflagged refresh."""
    from swarmlight import config as configmod
    from services.arena.core import ArenaCore
    core = ArenaCore(configmod.load(sets=["arena.robots=8", "arena.seed=4", "arena.camera_encoding=bgr8"]))
    core.defer_camera = True
    rng = np.random.default_rng(2)
    h, w = core.proj_size[::-1]
    flagged, taken, kept = {}, set(), []
    for k in range(40):
        img = rng.integers(0, 256, (h, w), dtype=np.uint8)
        kept.append(img)                                   # alive: each image's id stays its own
        boxed = np.zeros_like(img)
        for x0, y0, x1, y1 in core.panel_boxes():
            boxed[y0:y1, x0:x1] = img[y0:y1, x0:x1]
        assert np.array_equal(core.panel_light(boxed), core.panel_light(img))
        flagged[id(img)] = core.light_seen_by_camera()
        for topic, state in core.show(img):
            taken |= {id(frame) for _, frame in state["frames"]}
        core.x = core.x + 0.002                            # the robots move: the boxes follow
    assert taken and taken <= {i for i, f in flagged.items() if f}
    assert sum(flagged.values()) <= 21                     # a 12 ms exposure a 33 ms camera frame: every other refresh


def test_the_worlds_reference_tags_are_what_calibrate_arena_reads(tmp_path):
    import json
    from services.arena.core import ArenaCore
    from services.arena.emulator import reference_tags
    from swarmlight import config as configmod
    from swarmlight.app.frame import load_reference
    cfg = configmod.load(None, ["arena.robots=5", "arena.seed=2", "arena.duration_s=0"])
    core = ArenaCore({k: cfg.get(k, {}) for k in ("arena", "projector", "camera", "robot_types", "link")})
    (tmp_path / "ref.json").write_text(json.dumps(reference_tags(core)))
    tags, floor = load_reference(tmp_path / "ref.json")
    assert sorted(tags) == list(range(5)) and floor == pytest.approx((core.floor_w, core.floor_h))
    assert tags[3] == pytest.approx((core.x[3], core.y[3], core.h[3]), abs=1e-5)
