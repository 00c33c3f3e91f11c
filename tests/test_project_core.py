"""The project core: spots drawn from transformed points, the lockstep join, late entries, the board."""
import numpy as np

from services.project.core import ProjectCore
from swarmlight.projector_image import render

H = [[2.0, 0, 10], [0, 2.0, 20], [0, 0, 1]]       # camera -> projector: scale 2, shift (10, 20)


def core(lockstep=True):
    return ProjectCore({"projector": {"width": 1024, "height": 768, "refresh_hz": 60.0},
                        "homography_cam_to_proj": H, "lockstep": lockstep})


def markers(stamp, robots=(1,)):
    return {"stamp_ns": stamp, "markers": [{"id": r, "corners": [[0, 0]] * 4, "centre": [0, 0], "heading_rad": 0.0,
            "spot": {"centre": [100 + 50 * r, 100], "outline": [[90 + 50 * r, 90], [110 + 50 * r, 90],
                                                             [110 + 50 * r, 110], [90 + 50 * r, 110]]}}
            for r in robots]}


def schedule(stamp, horizon, entries):
    return {"stamp_ns": stamp, "based_on_stamp_ns": stamp, "horizon_frame": horizon, "entries": entries}


def test_frames_up_to_the_horizon_once_both_halves_are_here():
    c = core()
    assert c.step("swarm/protocol/schedule", schedule(0, 2, [{"robot": 1, "first_frame": 0, "frames_per_bit": 1,
                                                               "bits": [1, 0, 1], "kind": "packet"}])) == []
    out = c.step("swarm/detect/markers", markers(0))          # the detections arrive second: now both are here
    assert [m["frame_index"] for _, m in out] == [0, 1]
    f0, f1 = out[0][1], out[1][1]
    assert [s["level"] for s in f0["spots"]] == [1] and [s["level"] for s in f1["spots"]] == [0]
    # the spot is the camera outline mapped through H: (140, 90) -> (290, 200)
    assert f0["spots"][0]["outline"][0] == [290.0, 200.0]
    img = render(f0)
    assert img[220, 310] == 255 and img[100, 100] == 0
    out = c.step("swarm/detect/markers", markers(33_333_334))
    out += c.step("swarm/protocol/schedule", schedule(33_333_334, 4, []))
    assert [m["frame_index"] for _, m in out] == [2, 3]
    assert [s["level"] for s in out[0][1]["spots"]] == [1] and out[1][1]["spots"] == []


def test_a_late_entry_is_dropped_whole_and_counted():
    c = core()
    c.step("swarm/detect/markers", markers(0))
    c.step("swarm/protocol/schedule", schedule(0, 2, []))
    c.step("swarm/detect/markers", markers(33_333_334))
    out = c.step("swarm/protocol/schedule", schedule(33_333_334, 4, [{"robot": 1, "first_frame": 1,
                                                                     "frames_per_bit": 1, "bits": [1, 1]}]))
    assert c.late_entries == 1
    assert all(m["spots"] == [] for _, m in out)


def test_repeated_inputs_after_a_restart_answer_the_latest_again():
    c = core()
    c.step("swarm/detect/markers", markers(0))
    first = c.step("swarm/protocol/schedule", schedule(0, 2, [{"robot": 1, "first_frame": 0, "frames_per_bit": 1,
                                                               "bits": [1]}]))
    assert len(first) == 2
    assert c.step("swarm/detect/markers", markers(0)) == first       # the same frames again: they may be lost
    c.step("swarm/detect/markers", markers(33_333_334))
    c.step("swarm/protocol/schedule", schedule(33_333_334, 4, []))
    assert c.step("swarm/detect/markers", markers(0)) == []          # an older one: nothing


def test_the_board_replaces_the_spots_until_taken_away():
    c = core()
    board = {"cols": 8, "rows": 6, "square_px": 128.0, "marker_px": 96.0, "dictionary": "DICT_4X4_50", "first_id": 26}
    c.step("swarm/app/board", {"stamp_ns": 0, "board": board})
    c.step("swarm/detect/markers", markers(0))
    out = c.step("swarm/protocol/schedule", schedule(0, 2, [{"robot": 1, "first_frame": 0, "frames_per_bit": 1,
                                                             "bits": [1, 1]}]))
    f = out[0][1]
    assert f["board"] == board and f["spots"] == []
    from swarmlight.calibration import BoardSpec, make_board_image
    spec = BoardSpec("charuco", 8, 6, 128.0, 96.0, "DICT_4X4_50", 26)
    assert np.array_equal(render(f), make_board_image(spec, (1024, 768)))   # exactly the board, filling the frame
    c.step("swarm/app/board", {"stamp_ns": 0, "board": None})
    c.step("swarm/detect/markers", markers(33_333_334))
    out = c.step("swarm/protocol/schedule", schedule(33_333_334, 4, [{"robot": 1, "first_frame": 2,
                                                                     "frames_per_bit": 1, "bits": [1]}]))
    assert out[0][1]["board"] is None and out[0][1]["spots"][0]["level"] == 1


def test_realtime_ticks_show_the_latest_spots():
    c = core(lockstep=False)
    c.step("swarm/detect/markers", markers(0, robots=(1, 2)))
    c.step("swarm/protocol/schedule", schedule(0, 0, [{"robot": 2, "first_frame": 100, "frames_per_bit": 2,
                                                        "bits": [1, 0]}]))
    levels = [[(s["robot"], s["level"]) for s in c.tick(k)[0][1]["spots"]] for k in (99, 100, 101, 102, 103, 104)]
    assert levels == [[], [(2, 1)], [(2, 1)], [(2, 0)], [(2, 0)], []]
    assert np.isclose(c.frame(105)["stamp_ns"] * 60 / 1e9, 105, atol=1e-6)


def test_real_time_keeps_no_detections_message():
    """Out of lockstep the spots are taken from each detections message as it comes; none is kept (a live
    service would otherwise grow by one message a camera frame)."""
    c = core(lockstep=False)
    for k in range(200):
        c.step("swarm/detect/markers", markers(k * 33_333_334))
    assert c.markers_by_stamp == {} and 1 in c.spots


def test_the_frame_code_reads_back_the_index_it_was_drawn_with():
    import numpy as np
    from swarmlight.projector_image import FRAME_CODE_BITS, draw_frame_code, frame_code_box, read_frame_code
    w, h = frame_code_box()
    for index in (0, 1, 59, 60, 12345, (1 << FRAME_CODE_BITS) - 1, 1 << FRAME_CODE_BITS):
        img = draw_frame_code(np.zeros((768, 1024), np.uint8), index)
        assert read_frame_code(img) == index % (1 << FRAME_CODE_BITS)
        assert not img[h:, :].any() and not img[:, w:].any()       # the strip only
        bgr = np.dstack([img] * 3)
        assert read_frame_code(bgr) == index % (1 << FRAME_CODE_BITS)
    assert read_frame_code(np.zeros((768, 1024), np.uint8)) is None          # no start cell: no code
    img = draw_frame_code(np.zeros((768, 1024), np.uint8), 5)
    img[:, 1 * 6:2 * 6] = 255 - img[:, 1 * 6:2 * 6]                         # one bit flipped: parity fails
    assert read_frame_code(img) is None


def test_pacer_counts_missed_refreshes_and_follows_a_5994_hz_display():
    from services.project.core import Pacer
    period = 1e9 / 60
    p = Pacer(period)
    t = 1_000_000_000
    assert p.presented(t) == 0
    assert p.presented(int(t + period + 3e6)) == 0            # 3 ms late: within its refresh
    assert p.presented(int(t + 3 * period)) == 1              # one refresh missed: the frame before stayed on
    assert p.due_ns == int(t + 3 * period) + period           # the next frames are timed from this one
    assert p.presented(int(t + 4 * period)) == 0 and p.missed_total == 1 and p.presented_total == 4
    # vsync at 59.94 Hz: the period is measured from the display, so no frame counts as missed
    panel = 1e9 / 59.94
    v = Pacer(period, measure=True)
    missed = [v.presented(int(5e9 + i * panel)) for i in range(2000)]
    assert sum(missed) == 0 and abs(v.refresh_hz - 59.94) < 0.01
    # a fixed 60 Hz would have called the drift a missed refresh every 16.7 s... and 2 periods are one missed
    assert v.presented(int(5e9 + 2001 * panel)) == 1


def test_pacer_without_vsync_keeps_frames_on_the_refresh_grid():
    """The clock as the display: frame k in its slot whatever the start phase; a late frame lands in the next slot
    and the frames after it keep to the grid, so a look in the middle of every slot sees each frame once."""
    from services.project.core import Pacer
    period = 1e9 / 60
    origin = 1_000_000_007
    p = Pacer(period, origin_ns=origin)
    p.start(100)
    assert p.due_ns == origin + round(100 * period)
    shown = {}                         # slot -> frame shown there
    for frame in range(100, 160):
        late = 9.5e6 if frame == 120 else 2e6 + (frame % 5) * 1e6     # frame 120: past the middle of its slot
        t = int(p.due_ns + late)
        missed = p.presented(t)
        assert missed == (1 if frame == 120 else 0)
        shown[p.slot] = frame
        assert p.due_ns == origin + round((p.slot + 1) * period)       # on the grid, not timed from t
    mids = [origin + (s + 0.5) * period for s in range(100, 161)]
    seen = [shown.get(s) for s, _ in zip(range(100, 161), mids)]
    # slot 120 shows frame 119 still (a stretched bit, announced as missed), then 120..159 one a slot
    assert seen[20] is None and [f for f in seen if f is not None] == list(range(100, 160))
    assert p.missed_total == 1 and p.presented_total == 60


def test_next_index_is_one_after_the_last_shown():
    c = core(lockstep=False)
    assert c.next_index(7) == 7
    c.tick(7)
    assert c.next_index(100) == 8      # never recomputed from the clock: no index skipped or repeated


def test_without_a_calibration_no_spots_until_a_calibration_message_comes():
    c = ProjectCore({"projector": {"width": 1024, "height": 768, "refresh_hz": 60.0}, "lockstep": False})
    entry = {"robot": 1, "first_frame": 10, "frames_per_bit": 1, "bits": [1, 1, 1, 1]}
    c.step("swarm/detect/markers", markers(0))
    c.step("swarm/protocol/schedule", schedule(0, 0, [entry]))
    assert c.tick(10)[0][1]["spots"] == []                      # no homography: nowhere to draw
    assert c.step("swarm/app/calibration", {"stamp_ns": 1, "homography_cam_to_proj": H}) == []
    c.step("swarm/detect/markers", markers(1))
    spot = c.tick(11)[0][1]["spots"][0]
    assert spot["level"] == 1 and spot["outline"][0] == [2 * 140 + 10, 2 * 90 + 20]


def test_a_calibration_message_that_is_not_3x3_is_refused_by_name():
    import pytest
    c = core(lockstep=False)
    with pytest.raises(ValueError, match="homography_cam_to_proj must be 3x3"):
        c.step("swarm/app/calibration", {"stamp_ns": 1, "homography_cam_to_proj": [[1, 0], [0, 1]]})
    assert np.allclose(c.H, np.asarray(H))                      # the old one stays


def test_vsync_is_a_steady_period_near_the_nominal_one():
    from services.project.core import vsync_period
    nominal = 1e9 / 60
    assert vsync_period([16_683_350] * 7, nominal) == 16_683_350           # a 59.94 Hz panel
    assert vsync_period([17_680_000, 17_650_000, 17_700_000] * 2, nominal) is None   # slow drawing, no vsync
    assert vsync_period([16_700_000, 9_000_000, 24_000_000, 16_600_000, 16_700_000], nominal) is None  # unsteady
    assert vsync_period([100_000] * 7, nominal) is None                     # flip returns at once (Xvfb)
    assert vsync_period([16_000_000, 15_900_000, 16_100_000] * 3, nominal) is None  # SDL's 16 ms stand-in (Xvfb)


def test_a_schedule_sent_twice_before_it_was_shown_does_not_hold_the_next_back():
    """Lockstep: the schedule for S arrives twice (a re-send crossed the first) before S's detections; once S is
    shown, the copy is dropped and the schedule for S + 1 is shown when its detections come (it stalled for ever)."""
    c = core()
    S, T = 500_000_000, 533_333_333
    assert c.step("swarm/protocol/schedule", schedule(S, 32, [])) == []
    assert c.step("swarm/protocol/schedule", schedule(S, 32, [])) == []
    assert [m["frame_index"] for _, m in c.step("swarm/detect/markers", markers(S))] == [30, 31]
    c.step("swarm/protocol/schedule", schedule(T, 34, []))
    assert [m["frame_index"] for _, m in c.step("swarm/detect/markers", markers(T))] == [32, 33]


def test_a_project_started_late_drops_the_schedule_whose_detections_it_never_got():
    """Lockstep: started again mid-session (a tile host back), its first schedule is for S, whose detections went
    out before it subscribed; once T's detections are here S can never be shown: dropped, T shown (it held every
    later schedule back for ever)."""
    c = core()
    S, T = 500_000_000, 533_333_333
    assert c.step("swarm/protocol/schedule", schedule(S, 32, [])) == []
    assert c.step("swarm/detect/markers", markers(T)) == []
    assert [m["frame_index"] for _, m in c.step("swarm/protocol/schedule", schedule(T, 34, []))] == [31, 32, 33]
    assert c.unmatched == 1
