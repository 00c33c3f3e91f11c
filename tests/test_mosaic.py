"""A tiled arena's picture (swarmlight/mosaic.py): each cell from its own camera through its floor homography, the
seams drawn, fuse's markers scaled onto it; the frames of a stamp collected from every tile."""
from __future__ import annotations

import numpy as np

from swarmlight.mosaic import FIELD_BGR, SEAM_BGR, Mosaic
from swarmlight.tiles import Grid

GRID = Grid(2, 2, 2.0, 1.5, 0.2)
CAM = (640, 480)


def cam_to_floor(k: int) -> np.ndarray:
    """Camera k sees its field (the cell grown by the overlap) across its whole image, y down the floor."""
    x0, y0, x1, y1 = GRID.field(k)
    return np.array([[(x1 - x0) / CAM[0], 0, x0], [0, (y1 - y0) / CAM[1], y0], [0, 0, 1]], float)


def test_each_cell_is_its_own_cameras_and_the_seams_are_drawn():
    m = Mosaic(GRID, [cam_to_floor(k) for k in range(4)], width_px=800)
    assert m.size == (800, 600) and m.scale == 0.4
    images = {k: np.full((CAM[1], CAM[0], 3), 40 * (k + 1), np.uint8) for k in range(4)}
    img = m.compose(images)
    assert img.shape == (600, 800, 3)
    for k in range(4):                                   # a cell's inside: its own camera's grey
        x0, y0, x1, y1 = m.boxes[k]
        assert (img[(y0 + y1) // 2, (x0 + x1) // 2] == 40 * (k + 1)).all(), k
    assert tuple(img[150, 399]) == SEAM_BGR and tuple(img[299, 200]) == SEAM_BGR      # the seams at x 1 m, y 0.75 m
    # each field's border, dashed, 0.2 m past the seam: tile 0's right edge at 1.2 m (480 px)
    assert any(tuple(img[y, 479]) == FIELD_BGR for y in range(0, 300))
    missing = m.compose({0: images[0]})                  # a tile with no frame: its cell black but for the lines
    x0, y0, x1, y1 = m.boxes[3]
    assert (missing[(y0 + y1) // 2, (x0 + x1) // 2] == 0).all()


def test_a_camera_point_lands_where_its_floor_homography_puts_it():
    m = Mosaic(GRID, [cam_to_floor(k) for k in range(4)], width_px=800)
    img = np.zeros((CAM[1], CAM[0]), np.uint8)           # a mono camera: a bright dot at floor (1.5, 1.0) m
    H = np.linalg.inv(cam_to_floor(3))
    u, v, w = H @ [1.5, 1.0, 1.0]
    img[int(round(v / w)) - 2:int(round(v / w)) + 3, int(round(u / w)) - 2:int(round(u / w)) + 3] = 255
    out = m.compose({3: img})
    ys, xs = np.nonzero((out == 255).all(axis=2))
    assert abs(xs.mean() - 1.5 * 400) < 1.5 and abs(ys.mean() - 1.0 * 400) < 1.5


def test_fuses_markers_are_scaled_onto_the_picture():
    m = Mosaic(GRID, [cam_to_floor(k) for k in range(4)], width_px=800)
    det = {"stamp_ns": 5, "width": 2000, "height": 1500, "markers": [
        {"id": 3, "centre": [1000.0, 500.0], "corners": [[990, 490], [1010, 490], [1010, 510], [990, 510]],
         "spot": {"centre": [1000.0, 470.0], "outline": [[995, 465], [1005, 475]], "panel_radius": 5.0},
         "led": {"colour": "red", "centre": [1000.0, 530.0]}}]}
    o = m.overlay(det)
    mk = o["markers"][0]
    assert (o["width"], o["height"]) == (800, 600)
    assert mk["centre"] == [400.0, 200.0] and mk["corners"][0] == [396.0, 196.0]
    assert mk["spot"]["outline"][1] == [402.0, 190.0] and mk["led"]["centre"] == [400.0, 212.0]
    assert det["markers"][0]["centre"] == [1000.0, 500.0]                 # the message itself is left as it was


def test_a_lens_is_undone_a_point_near_the_image_corner_lands_where_the_floor_has_it():
    """A tile camera's homography is of pixels undistorted by its lens (swarmlight.tiles.lenses): the picture looks
    each pixel up where the lens put it. A dot the lens moved by ~10 px, judged by OpenCV's own undistortPoints."""
    import cv2
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    dist = [-0.25, 0.08, 0, 0, 0]                          # barrel, as a webcam's
    lenses = [{"camera_matrix": K.tolist(), "dist_coeffs": dist}] * 4
    m = Mosaic(GRID, [cam_to_floor(k) for k in range(4)], width_px=800, lenses=lenses)
    plain = Mosaic(GRID, [cam_to_floor(k) for k in range(4)], width_px=800)
    d = np.array([590.0, 440.0])                            # a dot near camera 3's lower right corner, as imaged
    img = np.zeros((CAM[1], CAM[0]), np.uint8)
    cv2.circle(img, (int(d[0]), int(d[1])), 3, 255, -1)
    und = cv2.undistortPoints(d.reshape(1, 1, 2), K, np.array(dist), P=K).reshape(2)
    assert np.hypot(*(und - d)) > 10                        # the lens matters here
    want = cam_to_floor(3) @ [und[0], und[1], 1.0]
    want = want[:2] / want[2] * 400                         # floor m -> picture px (800 px / 2 m)
    for mosaic, off in ((m, False), (plain, True)):
        out = mosaic.compose({3: img})
        ys, xs = np.nonzero(out.min(axis=2) > 128)      # the white dot (every line drawn has a dark channel)
        err = np.hypot(xs.mean() - want[0], ys.mean() - want[1])
        assert (err > 3) if off else (err < 1.0), (off, err)
