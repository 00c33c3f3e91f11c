"""The projector image of one `swarm/project/frame` message: black, then each level-1 spot filled white.

This is the single definition of what the projector shows; the arena lights the floor and the panels with it.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

SUBPIXEL_BITS = 4  # cv2.fillPoly `shift`: outlines are drawn at 1/16 px precision


def render(msg: dict) -> np.ndarray:
    """uint8 image (height x width): 0 everywhere, 255 inside every spot whose level is 1.

    Outlines are polygons in projector pixels (x right, y down, pixel centres at integers)."""
    try:
        w, h = int(msg["width"]), int(msg["height"])
        spots = msg["spots"]
    except KeyError as e:
        raise ValueError(f"projector_frame: missing field {e.args[0]!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"projector_frame: size {w}x{h} is not positive")
    if msg.get("board"):
        return board_image(msg["board"], w, h).copy()
    img = np.zeros((h, w), np.uint8)
    polys = []
    for i, spot in enumerate(spots):
        level = spot.get("level")
        if level not in (0, 1):
            raise ValueError(f"projector_frame spot {i} (robot {spot.get('robot')}): level {level!r} is not 0 or 1")
        if level == 0:
            continue
        pts = np.asarray(spot.get("outline", []), np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ValueError(f"projector_frame spot {i} (robot {spot.get('robot')}): outline must be 3 or more [x, y]")
        if not np.all(np.isfinite(pts)):
            continue
        polys.append(np.round(pts * (1 << SUBPIXEL_BITS)).astype(np.int32))
    for poly in polys:  # one call each: a single call with several polygons fills their overlap even-odd
        cv2.fillPoly(img, [poly], 255, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
    return img


@lru_cache(maxsize=4)
def _board(cols: int, rows: int, square: float, marker: float, dictionary: str, first_id: int, w: int,
           h: int) -> np.ndarray:
    from swarmlight.calibration import BoardSpec, aruco_dictionary_name, make_board_image
    return make_board_image(BoardSpec("charuco", cols, rows, square, marker, aruco_dictionary_name(dictionary),
                                      first_id), (w, h))


def board_image(board: dict, w: int, h: int) -> np.ndarray:
    """The ChArUco board a `board` field asks for, centred in the projector frame (one board unit = one pixel)."""
    return _board(int(board["cols"]), int(board["rows"]), float(board["square_px"]), float(board["marker_px"]),
                  str(board["dictionary"]), int(board.get("first_id", 0)), w, h)
