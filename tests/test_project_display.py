"""The projector window: pygame-ce on SDL2, full-screen with vsync, tested with SDL's dummy video driver."""


from services.project.__main__ import Window
from services.project.core import render


def test_window_shows_a_frame_with_the_dummy_driver(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    w = Window(0, (1024, 768))
    msg = {"frame_index": 0, "width": 1024, "height": 768,
           "spots": [{"robot": 1, "level": 1, "outline": [[100, 100], [200, 100], [200, 200], [100, 200]]}]}
    img = render(msg)
    w.show(img)
    shown = w.pg.surfarray.array3d(w.screen)            # (w, h, 3)
    assert shown.shape[:2] == (1024, 768)
    assert shown[150, 150].tolist() == [255, 255, 255] and shown[50, 50].tolist() == [0, 0, 0]
    w.pg.display.quit()
