"""Capture: the pure frame codec (raw and JPEG round trips) and the file and camera sources."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from services.capture import sources
from swarmlight.frames import FrameError, decode_frame, encode_frame
from swarmlight import messages

from conftest import SHARED_DATA, write_mjpg

SRC = SHARED_DATA / "srcImg.jpg"


@pytest.fixture(scope="module")
def image():
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_raw_round_trips_exactly(image):
    for enc, want in (("bgr8", image), ("mono8", cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))):
        msg = encode_frame(image, 1_000, 3, enc)
        assert (msg["width"], msg["height"], msg["encoding"], msg["frame_index"], msg["stamp_ns"]) == \
            (640, 480, enc, 3, 1_000)
        wire = messages.unpack(messages.pack({**msg, "seq": 0, "source": "capture"}))
        messages.validate("swarm/capture/frame", wire)
        assert np.array_equal(decode_frame(wire), want)
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(decode_frame(encode_frame(grey, 0, 0, "mono8")), grey)
    assert np.array_equal(decode_frame(encode_frame(grey, 0, 0, "bgr8"))[:, :, 1], grey)


def test_jpeg_round_trips_within_its_quality(image):
    hi = encode_frame(image, 5, 0, "jpeg", jpeg_quality=95)
    lo = encode_frame(image, 5, 0, "jpeg", jpeg_quality=30)
    assert len(lo["data"]) < len(hi["data"]) < image.nbytes / 4
    for msg, max_err in ((hi, 3.0), (lo, 8.0)):
        back = decode_frame(msg)
        assert back.shape == image.shape
        assert np.abs(back.astype(float) - image).mean() < max_err
    assert encode_frame(image, 5, 0, "jpeg", jpeg_quality=95) == hi          # deterministic
    mono = decode_frame(encode_frame(image, 5, 0, "jpeg", jpeg_quality=90, jpeg_colour="mono8"))
    assert mono.shape == (480, 640)


def test_bad_frames_are_named(image):
    msg = encode_frame(image, 0, 0, "bgr8")
    with pytest.raises(FrameError, match="expected 921600"):
        decode_frame({**msg, "data": msg["data"][:-1]})
    with pytest.raises(FrameError, match="not a JPEG"):
        decode_frame({**msg, "encoding": "jpeg"})
    with pytest.raises(FrameError, match="rgb16"):
        decode_frame({**msg, "encoding": "rgb16"})
    with pytest.raises(FrameError, match="missing field 'data'"):
        decode_frame({k: v for k, v in msg.items() if k != "data"})
    with pytest.raises(FrameError, match="quality"):
        encode_frame(image, 0, 0, "jpeg", jpeg_quality=0)


def test_images_source_in_order_with_sim_stamps_and_loop(tmp_path, image):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((4, 6, 3), i * 50, np.uint8))
    opts = sources.SourceOptions(fps=10.0, stamps="sim", realtime=False, loop=True)
    it = sources.open_source(f"images:{tmp_path}/*.png", opts)
    got = [next(it) for _ in range(5)]
    assert [int(img[0, 0, 0]) for img, _ in got] == [0, 50, 100, 0, 50]
    assert [s for _, s in got] == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]
    once = list(sources.open_source(f"images:{tmp_path}/*.png", sources.SourceOptions(realtime=False)))
    assert len(once) == 3
    with pytest.raises(sources.SourceError, match="no file matches"):
        sources.open_source(f"images:{tmp_path}/*.jpg", opts)


def test_video_source_plays_and_loops(tmp_path):
    path = str(tmp_path / "clip.avi")
    write_mjpg(path, [np.full((48, 64, 3), 40 + i * 50, np.uint8) for i in range(4)], 20.0)
    frames = list(sources.open_source(f"video:{path}", sources.SourceOptions(realtime=False, stamps="sim")))
    assert len(frames) == 4
    assert [round(float(f.mean()) / 50) for f, _ in frames] == [1, 2, 3, 4]
    assert [s for _, s in frames] == [0, 50_000_000, 100_000_000, 150_000_000]   # the file's own 20 fps
    it = sources.open_source(f"video:{path}", sources.SourceOptions(realtime=False, loop=True))
    assert len([next(it) for _ in range(10)]) == 10
    with pytest.raises(sources.SourceError, match="cannot be opened"):
        list(sources.open_source(f"video:{tmp_path}/missing.avi", sources.SourceOptions()))


def test_camera_that_does_not_open_is_a_named_error_at_once():
    t0 = time.monotonic()
    with pytest.raises(sources.SourceError, match="camera 97 does not open"):
        sources.open_source("camera:97")
    assert time.monotonic() - t0 < 5


def test_camera_that_disappears_mid_stream_reconnects_with_back_off(tmp_path):
    """A capture that delivers frames and then fails (a file standing in for the device) is reopened: the wait
    doubles while it stays away and starts over once frames come back; a stop ends the wait."""
    path = str(tmp_path / "cam.avi")
    write_mjpg(path, [np.zeros((24, 32, 3), np.uint8)] * 2, 30.0)
    said, waited, opens = [], [], []

    def opener(i):
        opens.append(i)
        return cv2.VideoCapture(path if len(opens) in (1, 4) else str(tmp_path / "gone.avi"))

    state = sources.SourceState()
    opts = sources.SourceOptions(stamps="sim", reconnect_min_s=0.5, reconnect_max_s=2.0)
    it = sources.camera_source(0, opts, opener=opener, wait=lambda s: waited.append(s) or False,
                               say=said.append, state=state)
    got = [x for x in (next(it) for _ in range(40)) if x is not None]
    assert len(got) >= 4 and state.lost >= 1 and state.reconnects == 1
    assert any("camera 0 lost" in s for s in said) and any("back after 3 attempt(s)" in s for s in said)
    delays = [s for s in said if "reconnecting in" in s]
    assert delays[:3] == ["camera 0: reconnecting in 0.5 s (attempt 1)", "camera 0: reconnecting in 1 s (attempt 2)",
                          "camera 0: reconnecting in 2 s (attempt 3)"]
    stopped = sources.camera_source(0, opts, opener=lambda i: cv2.VideoCapture(path), wait=lambda s: True,
                                    say=said.append)
    assert len([x for x in stopped if x is not None]) == 2     # the stop ends the reconnect wait: the source ends


def test_unknown_source_is_named():
    with pytest.raises(sources.SourceError, match="expected camera:N"):
        sources.open_source("tape:1")
    with pytest.raises(sources.SourceError, match="integer"):
        sources.open_source("camera:front")


def test_a_live_source_gives_its_newest_frame_never_a_backlog(tmp_path):
    """A camera faster than its reader (a file read as fast as it decodes, standing in for a stream whose frames
    pile up in the socket): the reader gets the frame of now, the ones in between are dropped and counted, and
    the source's failure still reaches the reader."""
    path = str(tmp_path / "cam.avi")
    frames = [np.full((24, 32, 3), i, np.uint8) for i in range(200)]
    write_mjpg(path, frames, 30.0)
    opts = sources.SourceOptions(stamps="sim", fps=30.0, max_reconnects=0)
    live = sources.NewestOnly(sources.camera_source(0, opts, opener=lambda i: cv2.VideoCapture(path),
                                                    say=lambda s: None))
    first = next(x for x in live if x is not None)
    time.sleep(0.5)                     # the reader is busy: the camera goes on
    index = round(next(live)[1] * 30.0 / 1e9)
    assert index >= 150 and index > round(first[1] * 30.0 / 1e9) + 100, index   # now, not the next in line
    assert live.dropped >= 100
    with pytest.raises(sources.SourceError, match="gave up"):
        for _ in live:
            pass


def test_jpeg_size_reads_the_frame_header_without_decoding():
    from swarmlight.frames import jpeg_frame, jpeg_size
    for w, h, params in ((640, 480, []), (33, 17, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), (1920, 1080, [])):
        data = cv2.imencode(".jpg", np.zeros((h, w, 3), np.uint8), params)[1]
        assert jpeg_size(data.tobytes()) == (w, h) and jpeg_size(data.reshape(1, -1)) == (w, h)
        msg = jpeg_frame(data.reshape(1, -1), 5, 2)
        assert (msg["width"], msg["height"], msg["encoding"]) == (w, h, "jpeg") and msg["data"] == data.tobytes()
        assert jpeg_size(data.tobytes()[:20]) is None                 # cut before its frame header
    assert jpeg_size(b"\x00\x00\x01\x67" + bytes(100)) is None     # an H.264 packet: no JPEG
    assert jpeg_frame(b"not a jpeg", 0, 0) is None
