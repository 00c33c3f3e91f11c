"""The projector image of one `swarm/project/frame` message: black, then each level-1 spot filled white; and the
frame code drawn over it.

This is the single definition of what the projector shows: the project service's window shows it, the arena lights
the floor and the panels with it, the emulator reads the frame code back from the grabbed window.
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


# ---------------------------------------------------------------- bit-plane mode
# A DLP module in pattern mode (docs/projector.md) shows a 60 Hz RGB888 frame as 24 1-bit patterns, one after another:
# slot i of a refresh is the bit of every pixel that [projector] plane_order names ("G0": bit 0 of green). A pixel's
# packed value is 0xRRGGBB, so G0 is bit 8, R0 bit 16, B0 bit 0.
CHANNEL_SHIFT = {"R": 16, "G": 8, "B": 0}


def plane_bits(order) -> list[int]:
    """The bit of the packed 0xRRGGBB value each slot of a refresh is, in slot order (ValueError for a bad name)."""
    if not order:
        raise ValueError("[projector] plane_order is empty: name the module's patterns, G0 .. B7")
    bits = []
    for name in order:
        if len(name) != 2 or name[0] not in CHANNEL_SHIFT or not name[1].isdigit() or int(name[1]) > 7:
            raise ValueError(f"[projector] plane_order: {name!r} is no bit-plane (R0..R7, G0..G7, B0..B7)")
        bits.append(CHANNEL_SHIFT[name[0]] + int(name[1]))
    if len(set(bits)) != len(bits):
        raise ValueError(f"[projector] plane_order names a bit-plane twice: {list(order)}")
    return bits


def pack_planes(levels, bits) -> int:
    """One pixel's packed value for a refresh's slots (levels 0/1 in slot order)."""
    return sum(1 << b for v, b in zip(levels, bits) if v)


def unpack_planes(values: np.ndarray, bits) -> np.ndarray:
    """The slots (..., len(bits)) of packed values (any shape, int): 1 where the slot is lit."""
    v = np.asarray(values, np.int64)[..., None]
    return ((v >> np.asarray(bits, np.int64)) & 1).astype(np.uint8)


def packed_values(img: np.ndarray) -> np.ndarray:
    """The packed 0xRRGGBB value of each pixel of an RGB image (H x W x 3, uint8), as int64."""
    a = np.asarray(img, np.int64)
    return (a[..., 0] << 16) | (a[..., 1] << 8) | a[..., 2]


def render_planes(msg: dict) -> np.ndarray:
    """Bit-plane mode: the RGB888 image (height x width x 3, uint8) of a frame message: 0 everywhere, every spot's
    pixels its packed `planes` value (two spots on a pixel: their bits OR'ed). A board is shown as it is, grey in
    every channel: black and white cells are dark or lit in all 24 planes, so the module's light is the board."""
    try:
        w, h = int(msg["width"]), int(msg["height"])
        spots = msg["spots"]
    except KeyError as e:
        raise ValueError(f"projector_frame: missing field {e.args[0]!r}") from None
    if msg.get("board"):
        return np.repeat(board_image(msg["board"], w, h)[:, :, None], 3, axis=2)
    img = np.zeros((h, w, 3), np.uint8)
    for i, spot in enumerate(spots):
        value = int(spot.get("planes", 0))
        if not 0 <= value < 1 << 24:
            raise ValueError(f"projector_frame spot {i} (robot {spot.get('robot')}): planes {value} is not 24 bits")
        pts = np.asarray(spot.get("outline", []), np.float64)
        if value == 0 or pts.ndim != 2 or len(pts) < 3 or not np.all(np.isfinite(pts)):
            continue
        x0, y0 = max(int(np.floor(pts[:, 0].min())) - 1, 0), max(int(np.floor(pts[:, 1].min())) - 1, 0)
        x1, y1 = min(int(np.ceil(pts[:, 0].max())) + 2, w), min(int(np.ceil(pts[:, 1].max())) + 2, h)
        if x1 <= x0 or y1 <= y0:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)   # the spot drawn as render draws it, in its box
        poly = np.round((pts - [x0, y0]) * (1 << SUBPIXEL_BITS)).astype(np.int32)
        cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
        rgb = np.array([value >> 16 & 255, value >> 8 & 255, value & 255], np.uint8)
        img[y0:y1, x0:x1] |= mask[:, :, None] * rgb
    return img


def time_average(img: np.ndarray, weights_by_bit: dict[int, float]) -> np.ndarray:
    """What a slow eye (a camera) sees of a packed RGB image: each pixel the sum of its lit planes' weights (a plane's
    share of the time it is exposed: bit -> weight), float32 H x W. Three 256-entry tables, one a channel, looked up
    at the lit pixels only (a frame of spots is mostly black, and a black pixel lights no plane)."""
    out = np.zeros(img.shape[:2], np.float32)
    chans = cv2.split(np.ascontiguousarray(img))
    lit = np.flatnonzero(cv2.max(cv2.max(chans[0], chans[1]), chans[2]))
    if len(lit) == 0:
        return out
    acc = np.zeros(len(lit), np.float32)
    for c, shift in enumerate((16, 8, 0)):
        lut = np.zeros(256, np.float32)
        for k in range(8):
            wgt = weights_by_bit.get(shift + k, 0.0)
            if wgt:
                lut[(np.arange(256) >> k) & 1 == 1] += wgt
        if lut.any():
            acc += lut[chans[c].ravel()[lit]]
    out.ravel()[lit] = acc
    return out


@lru_cache(maxsize=4)
def _board(cols: int, rows: int, square: float, marker: float, dictionary: str, first_id: int, w: int,
           h: int) -> np.ndarray:
    from .calibration import BoardSpec, aruco_dictionary_name, make_board_image
    return make_board_image(BoardSpec("charuco", cols, rows, square, marker, aruco_dictionary_name(dictionary),
                                      first_id), (w, h))


def board_image(board: dict, w: int, h: int) -> np.ndarray:
    """The ChArUco board a `board` field asks for, centred in the projector frame (one board unit = one pixel)."""
    return _board(int(board["cols"]), int(board["rows"]), float(board["square_px"]), float(board["marker_px"]),
                  str(board["dictionary"]), int(board.get("first_id", 0)), w, h)


# ---------------------------------------------------------------- the frame code
# A strip of cells in the projector image's top-left corner that says which projector frame index is on screen:
# a start cell (always lit), FRAME_CODE_BITS bits of the index (least significant first), an even-parity cell.
# The window draws it over every frame it presents; whoever sees the projector's light (the emulator grabbing the
# window, a photodiode on a real rig) reads which frame was presented, so repeated and missing frames are counted
# from what was really shown, not from what the project service believes it showed.
FRAME_CODE_BITS = 24
FRAME_CODE_CELL = 6            # cell side, projector px
FRAME_CODE_CELLS = FRAME_CODE_BITS + 2


def frame_code_box() -> tuple[int, int]:
    """(width, height) in projector px of the frame code's strip, from (0, 0)."""
    return FRAME_CODE_CELLS * FRAME_CODE_CELL, FRAME_CODE_CELL


def draw_frame_code(img: np.ndarray, index: int) -> np.ndarray:
    """Draw frame `index`'s code into img (uint8, H x W, in place) and return it."""
    c = FRAME_CODE_CELL
    value = int(index) % (1 << FRAME_CODE_BITS)
    bits = [1] + [(value >> k) & 1 for k in range(FRAME_CODE_BITS)]
    bits.append(sum(bits[1:]) & 1)
    strip = np.repeat(np.asarray(bits, np.uint8) * 255, c)
    img[:c, :len(strip)] = strip[:, None] if img.ndim == 3 else strip     # RGB: lit in every plane
    return img


def read_frame_code(img: np.ndarray) -> int | None:
    """The frame index a projector image's code says (modulo 2**FRAME_CODE_BITS), or None when the strip is not
    a valid code (no start cell, parity wrong, or cells neither clearly lit nor dark). Each cell is read at its
    centre block, so a grab scaled by a pixel or blurred a little still reads."""
    c = FRAME_CODE_CELL
    w, h = frame_code_box()
    if img.shape[0] < h or img.shape[1] < w:
        return None
    if img.ndim == 3:            # the strip's own pixels only (the whole screen's mean took 15 ms of a 16.7 refresh)
        img = img[:h, :w].mean(axis=2)
    strip = np.asarray(img[c // 4: c - c // 4, :w], np.float64)
    cells = strip.reshape(strip.shape[0], FRAME_CODE_CELLS, c)[:, :, c // 4: c - c // 4].mean(axis=(0, 2))
    if np.any((cells > 64) & (cells < 192)):
        return None
    bits = (cells >= 128).astype(int)
    if bits[0] != 1 or (int(bits[1:-1].sum()) & 1) != bits[-1]:
        return None
    return int(sum(int(b) << k for k, b in enumerate(bits[1:-1])))
