"""The projector window: pygame-ce on SDL2 on a real X server (Xvfb, started by the test), read back from the X
server by a screen grab (mss); and `--display window` with no display, a named error."""
import json
import re
import time

import mss
import numpy as np
import pytest

from services.project.__main__ import Window
from services.project.core import VSYNC_TOLERANCE
from swarmlight.projector_image import draw_frame_code, read_frame_code, render
from tests.conftest import bus_args, wait_until

pytestmark = pytest.mark.realtime   # paced by the wall clock: run alone (make test), never beside other tests

IDENTITY = {"homography_cam_to_proj": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}


def grab(display: str) -> np.ndarray:
    with mss.MSS(display=display) as sct:
        return np.asarray(sct.grab(sct.monitors[1]))[:, :, :3]


def test_window_shows_a_frame_on_a_real_x_server(xvfb, monkeypatch):
    monkeypatch.setenv("DISPLAY", xvfb)
    w = Window(0, (1024, 768))
    # Xvfb has no vsync, so the clock paces the frames; where the GL stack throttles its flips to the refresh, they
    # count as vsync, and only then: a steady period within 5 % of the nominal one
    period = w.vsync_period_ns(1e9 / 60)
    assert period is None or abs(period * 60 / 1e9 - 1) < VSYNC_TOLERANCE, period
    msg = {"frame_index": 0, "width": 1024, "height": 768,
           "spots": [{"robot": 1, "level": 1, "outline": [[100, 100], [200, 100], [200, 200], [100, 200]]}]}
    for k in (41, 42):
        w.show(draw_frame_code(render(msg), k))
        shown = grab(xvfb)
        assert shown.shape[:2] == (768, 1024)
        assert shown[150, 150].tolist() == [255, 255, 255] and shown[50, 50].tolist() == [0, 0, 0]
        assert read_frame_code(shown) == k              # the frame reached the X server
    w.close()


def test_realtime_window_presents_every_index_once(xvfb, hub, endpoint, procs, tmp_path, monkeypatch):
    """Real time on Xvfb: the published frame indices run on by one (none twice, none skipped), each with when it
    went on screen and the refreshes missed before it; the frame code grabbed from the screen names published
    frames, in order."""
    calib = tmp_path / "projector.json"
    calib.write_text(json.dumps(IDENTITY))
    frames = []
    hub.subscribe("swarm/project/frame", lambda t, m: frames.append(m))
    monkeypatch.setenv("DISPLAY", xvfb)
    p = procs.swarmlight("service", "project", *bus_args(endpoint), "--display", "window", "--realtime",
                         "--calibration", str(calib), "--epoch", "start", name="project")
    assert hub.wait_for(["project"], 60) == [], procs.output(p)
    wait_until(lambda: len(frames) >= 10, 30, what="projector frames")
    codes = []
    for _ in range(20):
        codes.append(read_frame_code(grab(xvfb)))
        time.sleep(0.05)
    wait_until(lambda: len(frames) >= 150, 60, what="150 projector frames")
    assert procs.stop(p) == 0
    idx = [m["frame_index"] for m in frames]
    assert idx == list(range(idx[0], idx[0] + len(idx)))
    presented = [m["presented_ns"] for m in frames]
    assert all(b > a for a, b in zip(presented, presented[1:]))
    assert all(m["missed"] >= 0 for m in frames)
    seen = [c for c in codes if c is not None]
    assert len(seen) >= 15 and set(seen) <= set(idx) and seen == sorted(seen)
    # Xvfb has no vsync; where its GL stack throttles flips to a steady period near the refresh, that counts as vsync
    # (the first test's rule: its period within VSYNC_TOLERANCE of the nominal one), and the frames follow it
    paced = re.search(r"paced by (the clock at 60 Hz|vsync at ([0-9.]+) Hz)", procs.output(p))
    assert paced, procs.output(p)
    assert paced.group(2) is None or abs(60 / float(paced.group(2)) - 1) < VSYNC_TOLERANCE, paced.group(0)  # a period


def test_window_without_a_display_is_a_named_error_before_it_is_live(hub, endpoint, procs, tmp_path, monkeypatch):
    calib = tmp_path / "projector.json"
    calib.write_text(json.dumps(IDENTITY))
    for env, said in (({"DISPLAY": None}, "shows nothing"), ({"SDL_VIDEODRIVER": "dummy"}, "SDL_VIDEODRIVER=dummy")):
        for k, v in env.items():
            monkeypatch.delenv(k, raising=False) if v is None else monkeypatch.setenv(k, v)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        p = procs.swarmlight("service", "project", *bus_args(endpoint), "--display", "window", "--realtime",
                             "--calibration", str(calib), name="project")
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 30:
            assert "project" not in {r["service"] for r in hub.alive(0.3)}
        assert p.wait(5) == 2
        out = procs.output(p)
        assert "--display window" in out and said in out and "Traceback" not in out
        monkeypatch.undo()
