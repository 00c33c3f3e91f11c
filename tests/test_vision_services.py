"""Capture from an image folder and from a video file as a real process over the bus, and detect turning its
frames into detections in another process: the authors' real frame, the tags they really had."""
from __future__ import annotations

import shutil

import cv2

from conftest import SHARED_DATA, bus_args, wait_until, write_mjpg

REAL_TAGS = {1, 2, 4, 5, 6, 8, 9, 10}
SRC = SHARED_DATA / "srcImg.jpg"


def _detections_from(procs, endpoint, hub, source_args):
    got = []
    hub.subscribe("swarm/detect/markers", lambda t, m: got.append(m))
    det = procs.swarmlight("service", "detect", *bus_args(endpoint), name="detect")
    wait_until(lambda: any(r["service"] == "detect" for r in hub.alive(0.3)), 30, what="detect alive")
    cap = procs.swarmlight("service", "capture", *bus_args(endpoint), *source_args, name="capture")
    wait_until(lambda: len(got) >= 3, 60, what="detections from the capture process")
    assert det.poll() is None and (cap.poll() is None or cap.returncode == 0), procs.output(cap)
    return got


def test_images_folder_to_detections(procs, endpoint, hub, tmp_path):
    for i in range(3):
        shutil.copy(SRC, tmp_path / f"frame{i}.jpg")
    got = _detections_from(procs, endpoint, hub, ["--source", f"images:{tmp_path}/*.jpg", "--fps", "10", "--loop"])
    for m in got[:3]:
        assert {mk["id"] for mk in m["markers"]} == REAL_TAGS
        assert m["width"] == 640 and m["height"] == 480


def test_video_file_as_jpeg_to_detections(procs, endpoint, hub, tmp_path):
    img = cv2.imread(str(SRC))
    path = tmp_path / "arena.avi"
    write_mjpg(path, [img] * 10, 10)
    got = _detections_from(procs, endpoint, hub, ["--source", f"video:{path}", "--loop", "--jpeg", "85"])
    assert {mk["id"] for mk in got[0]["markers"]} == REAL_TAGS


def test_bad_source_is_a_clear_error(procs, endpoint):
    p = procs.swarmlight("service", "capture", *bus_args(endpoint), "--source", "webcam", name="capture")
    assert p.wait(30) == 2
    assert ("source 'webcam': expected camera:N, a stream URL (http://host:port/camera.mjpg), video:PATH or images:GLOB"
            in procs.output(p))
