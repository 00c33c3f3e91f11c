"""Capture from devices through cv2.VideoCapture: a stream URL served by a real MJPEG HTTP server in the test
(multipart JPEGs, as an IP camera or `swarmlight emulate` serves them), stopped and restarted under a running
capture service; a camera and a stream that do not open."""
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from swarmlight.frames import decode_frame
from tests.conftest import bus_args, free_port, wait_until

pytestmark = pytest.mark.realtime   # paced by the wall clock: run alone (make test), never beside other tests

BOUNDARY = "frame"


class MjpegServer:
    """http://127.0.0.1:PORT/camera.mjpg: a 64x48 image (its grey level counts frames) at ~30 fps."""

    def __init__(self, port: int):
        self.port, self.sent, self.httpd = port, 0, None
        self.jpegs: set[bytes] = set()

    def start(self) -> "MjpegServer":
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_GET(self):
                if self.path != "/camera.mjpg":
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
                self.end_headers()
                try:
                    while owner.httpd is not None and not owner.stopping:
                        img = np.full((48, 64, 3), owner.sent % 200 + 20, np.uint8)
                        jpg = cv2.imencode(".jpg", img)[1].tobytes()
                        owner.jpegs.add(jpg)
                        self.wfile.write(f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                         f"{len(jpg)}\r\n\r\n".encode() + jpg + b"\r\n")
                        owner.sent += 1
                        time.sleep(1 / 30)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        ThreadingHTTPServer.allow_reuse_address = True
        self.stopping = False
        self.httpd = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stopping = True
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(5)
        time.sleep(0.2)       # the streaming handlers see `stopping` and close their connections
        self.httpd = None


def test_stream_lost_mid_run_reconnects_and_sigterm_ends_the_wait(hub, endpoint, procs):
    port = free_port()
    server = MjpegServer(port).start()
    frames, tel, configs = [], [], []
    hub.subscribe("swarm/capture/frame", lambda t, m: frames.append(m))
    hub.subscribe("swarm/telemetry/capture", lambda t, m: tel.append(m["counters"]))
    hub.subscribe("swarm/capture/config", lambda t, m: configs.append(m["config"]))
    url = f"http://127.0.0.1:{port}/camera.mjpg"
    p = procs.swarmlight("service", "capture", *bus_args(endpoint), "--source", url,
                         "--set", "capture.reconnect_min_s=0.3", "--set", "capture.reconnect_max_s=1.0", name="capture")
    try:
        assert hub.wait_for(["capture"], 60) == [], procs.output(p)
        wait_until(lambda: len(frames) >= 10, 30, what="frames from the stream")
        img = decode_frame(frames[-1])
        assert img.shape == (48, 64, 3)
        # the stream's JPEGs passed on as it sent them (FFmpeg's raw packets), never decoded and encoded again
        assert frames[-1]["encoding"] == "jpeg" and frames[-1]["data"] in server.jpegs
        assert configs and configs[0]["source"] == url and (configs[0]["width"], configs[0]["height"]) == (64, 48)
        assert configs[0]["requested"]["fourcc"] == "MJPG" and configs[0]["requested"]["buffer_size"] == 1
        server.stop()                                    # the camera is lost
        wait_until(lambda: tel and tel[-1]["source_connected"] == 0, 30, what="telemetry: source lost")
        n_lost = len(frames)
        time.sleep(1.5)
        assert len(frames) == n_lost
        server = MjpegServer(port).start()               # ... and back
        wait_until(lambda: len(frames) >= n_lost + 10, 30, what="frames after the reconnect")
        wait_until(lambda: tel[-1]["source_connected"] == 1 and tel[-1]["reconnects"] >= 1, 10,
                   what="telemetry: reconnected")
        assert tel[-1]["source_lost"] >= 1
        idx = [m["frame_index"] for m in frames]
        assert idx == list(range(len(idx)))              # the frame count runs on over the gap
        out = procs.output(p)
        assert f"stream {url} lost" in out and "reconnecting in" in out and "back after" in out
        server.stop()                                    # lost again: SIGTERM ends the back-off wait at once
        wait_until(lambda: tel[-1]["source_connected"] == 0, 30, what="telemetry: lost again")
        t0 = time.monotonic()
        assert procs.stop(p) == 0
        assert time.monotonic() - t0 < 3.0
    finally:
        if server.httpd is not None:
            server.stop()


def test_sigterm_while_the_stream_delivers_ends_capture_cleanly(hub, endpoint, procs):
    """Stopped mid-stream, the grabber thread is inside OpenCV's read: it is ended and the device released before
    the interpreter exits (torn down in the read, glibc aborted the service: "FATAL: exception not rethrown")."""
    server = MjpegServer(free_port()).start()
    frames = []
    hub.subscribe("swarm/capture/frame", lambda t, m: frames.append(m))
    try:
        p = procs.swarmlight("service", "capture", *bus_args(endpoint), "--source",
                             f"http://127.0.0.1:{server.port}/camera.mjpg", name="capture")
        assert hub.wait_for(["capture"], 60) == [], procs.output(p)
        wait_until(lambda: len(frames) >= 10, 30, what="frames from the stream")
        assert procs.stop(p) == 0, procs.output(p)
        assert "exception not rethrown" not in procs.output(p) and "Traceback" not in procs.output(p)
    finally:
        server.stop()


def test_camera_or_stream_that_does_not_open_is_a_named_error_before_it_is_live(hub, endpoint, procs):
    for source, said in (("camera:57", "camera 57 does not open"),
                         (f"http://127.0.0.1:{free_port()}/camera.mjpg", "does not open (is anything serving it?)")):
        t0 = time.monotonic()
        p = procs.swarmlight("service", "capture", *bus_args(endpoint), "--source", source, name="capture")
        while p.poll() is None and time.monotonic() - t0 < 30:
            assert "capture" not in {r["service"] for r in hub.alive(0.3)}
        assert p.wait(5) == 2
        assert time.monotonic() - t0 < 15
        out = procs.output(p)
        assert said in out and "Traceback" not in out


def test_up_on_a_camera_that_does_not_open_says_so_at_once(tmp_path):
    """`up --camera` on no camera: capture's named error, through up, within seconds (not up's 90 s wait)."""
    import subprocess
    import sys
    from tests.conftest import ROOT
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--camera", "camera:57", "--display", "null",
                        "--no-view", "--no-record", "--duration", "5", "--logs", str(tmp_path / "logs")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stderr
    assert "capture exited during its start-up (exit 2): capture: camera 57 does not open" in p.stderr, p.stderr
    assert time.monotonic() - t0 < 60
