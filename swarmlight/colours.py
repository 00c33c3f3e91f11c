"""The uplink: LED colours the camera reads (paper V.A).

Status colours (shown 1 s every 5 s when not in a transfer) and the checksum palette (shown while a robot
waits for the ACK) are disjoint, so a status pulse is never taken for a checksum. All colours are RGB as
the LED emits them, chosen far apart in chromaticity (r, g, b) / (r + g + b), which does not change with
brightness: the nearest pair is orange-yellow, the paper's own (0.24); every checksum colour is at least
0.35 from every other colour.

The checksum colour is a linear map over GF(2): two checks, each the parity of the data bits under a mask,
give one of 4 colours. Together with the frame's even parity (which alone catches every odd number of bit
errors) the masks were chosen by exhaustive search to pass the fewest 2-bit errors, then no error in two
adjacent slots, then the fewest 4-bit errors (`python -m swarmlight.colours` prints the figures).
"""
from __future__ import annotations

from itertools import combinations

import numpy as np

STATUS_COLOURS = {"low_battery": "red", "idle": "green", "lost": "blue", "doing_action": "yellow",
                  "charging": "orange", "asleep": "purple"}
STATUS_RGB = {"red": (255, 0, 0), "green": (0, 255, 0), "blue": (0, 0, 255), "yellow": (255, 255, 0),
              "orange": (255, 128, 0), "purple": (128, 0, 255)}
CHECKSUM_PALETTE = ("cyan", "rose", "chartreuse", "white")        # index = checksum value 0..3
CHECKSUM_RGB = {"cyan": (0, 255, 255), "rose": (255, 0, 128), "chartreuse": (85, 255, 0),
                "white": (255, 255, 255)}
RGB = {**STATUS_RGB, **CHECKSUM_RGB}
OFF = "off"
OFF_LEVEL = 40          # an LED sample whose brightest channel is below this (0..255) is off

# Per data-bit count: for each data bit (in slot order), its 2-bit column of the checksum map.
# Found by the search in `best_columns` (motion8: 8 bits, wheels11: 11 bits).
CHECKSUM_COLUMNS = {8: (0, 1, 0, 1, 2, 3, 2, 3), 11: (1, 0, 1, 0, 1, 2, 3, 2, 3, 2, 3)}
# The seq slot's column (the exactly-once protocol's control bit, after the data): not 0, so a seq misread together
# with the parity bit changes the colour (with column 0 that double error passed both checks: the robot took a new
# command for a repeat and confirmed it without driving, 2 acked commands never run in 2,470 packets with LEDs
# missed half the time), and not the last data bit's column 3, its neighbour.
SEQ_COLUMN = 1


def rgb(name: str) -> tuple[int, int, int]:
    """The RGB the LED emits for a colour name (status, checksum); (0, 0, 0) for off."""
    if name == OFF:
        return (0, 0, 0)
    try:
        return RGB[name]
    except KeyError:
        raise ValueError(f"unknown colour {name!r}: the colours are {', '.join(RGB)}") from None


def status_colour(status: str) -> str:
    """`idle` -> `green`; a colour name of the status palette is accepted as it is."""
    if status in STATUS_COLOURS:
        return STATUS_COLOURS[status]
    if status in STATUS_RGB:
        return status
    raise ValueError(f"unknown status {status!r}: the statuses are {', '.join(STATUS_COLOURS)}")


def checksum_index(data_bits, seq: int | None = None) -> int:
    """The checksum map's index of a frame's data bits and its seq (None: a layout without one)."""
    bits = list(data_bits)
    try:
        cols = CHECKSUM_COLUMNS[len(bits)]
    except KeyError:
        raise ValueError(f"no checksum map for {len(bits)} data bits (have {sorted(CHECKSUM_COLUMNS)})") from None
    s = SEQ_COLUMN if seq else 0
    for b, c in zip(bits, cols):
        if b:
            s ^= c
    return s


def checksum_colour(data_bits, seq: int | None = None) -> str:
    """The colour a robot shows for a frame's data bits (in slot order) and its seq."""
    return CHECKSUM_PALETTE[checksum_index(data_bits, seq)]


# ---------------------------------------------------------------- the camera side
def chromaticity(c) -> tuple[float, float, float]:
    r, g, b = (float(v) for v in c)
    s = r + g + b
    return (r / s, g / s, b / s) if s > 0 else (1 / 3, 1 / 3, 1 / 3)


_CHROMA = {name: chromaticity(v) for name, v in RGB.items()}


WHITE_LEVEL = 150      # a grey sample at least this bright (0..255) is the white LED; dimmer grey is off
CHROMA_MIN = 35        # below this spread between channels a sample is grey (white or off)
_HUED = {name: c for name, c in _CHROMA.items() if name != "white"}


def classify(sample, off_level: float = OFF_LEVEL) -> tuple[str, float]:
    """Nearest colour (status, checksum or off) of an LED sample (RGB 0..255) and a confidence 0..1.

    The camera sees the LED's colour plus grey light: ambient and projector light on the robot, the LED's
    own bloom into its surroundings. So the grey part (the smallest channel) is taken off first and the rest
    is compared in chromaticity, which does not change with brightness. A sample that is nearly grey is the
    white LED when bright, else off. Confidence is 1 - d1/d2 (nearest and second-nearest distances), scaled
    down near the decision levels. (One sample of classify_many: there is one implementation.)"""
    names, conf = classify_many([sample], off_level)
    return names[0], float(conf[0])


_HUED_NAMES = list(_HUED)                                        # the hued colours (every colour but white)
_HUED_CHROMA = np.array([_HUED[n] for n in _HUED_NAMES])         # (K, 3)
_BY_NAME = np.argsort(np.array(_HUED_NAMES))                     # ties in distance go to the smaller name


def classify_many(rgb: np.ndarray, off_level: float = OFF_LEVEL) -> tuple[list[str], np.ndarray]:
    """(N,3) RGB samples 0..255 -> (names, confidences (N,) rounded to 4 digits): classify, for many samples at
    once (detect classifies every LED of a frame in one call)."""
    rgb = np.asarray(rgb, np.float64).reshape(-1, 3)
    n = len(rgb)
    if n == 0:
        return [], np.zeros(0)
    top, low = rgb.max(axis=1), rgb.min(axis=1)
    chroma = top - low
    names = np.full(n, OFF, dtype=object)
    conf = np.zeros(n)
    off = top < off_level
    conf[off] = 1.0 - top[off] / off_level
    grey = ~off & (chroma < CHROMA_MIN)
    white = grey & (top >= WHITE_LEVEL)
    names[white] = "white"
    fade = 1 - chroma / CHROMA_MIN
    conf[white] = np.minimum(1.0, (top[white] - WHITE_LEVEL) / 40 + 0.5) * fade[white]
    dim = grey & ~white
    conf[dim] = np.minimum(1.0, (WHITE_LEVEL - top[dim]) / 40 + 0.5) * fade[dim]
    hued = ~off & ~grey
    if hued.any():
        q = rgb[hued] - low[hued, None]
        x = q / q.sum(axis=1, keepdims=True)
        d = np.sqrt(((x[:, None, :] - _HUED_CHROMA[None]) ** 2).sum(axis=2))      # (M,K)
        # nearest by (distance, name): a stable sort by distance of the columns in name order
        dn = d[:, _BY_NAME]
        order = np.argsort(dn, axis=1, kind="stable")
        first, second = order[:, 0], order[:, 1]
        rows = np.arange(len(d))
        d1, d2 = dn[rows, first], dn[rows, second]
        c = np.where(d2 > 0, 1.0 - d1 / np.where(d2 > 0, d2, 1.0), 0.0)
        c *= np.minimum(1.0, (chroma[hued] - CHROMA_MIN) / CHROMA_MIN)
        conf[hued] = c
        names[hued] = np.array(_HUED_NAMES, dtype=object)[_BY_NAME[first]]
    return names.tolist(), np.round(conf, 4)


# ---------------------------------------------------------------- detection power
def undetected_fraction(n_data: int, weight: int, n_control: int = 1) -> float:
    """Of all error patterns flipping `weight` of the n_data + n_control + 1 data, control (seq) and parity
    slots, the fraction that passes parity and the colour check (the same for every message: both checks
    are linear). The seq slot enters the colour (SEQ_COLUMN), the parity slot does not."""
    cols = list(CHECKSUM_COLUMNS[n_data]) + [SEQ_COLUMN] * n_control + [0]
    n, bad, total = len(cols), 0, 0
    for pos in combinations(range(n), weight):
        total += 1
        x = 0
        for p in pos:
            x ^= cols[p]
        bad += (weight % 2 == 0 and x == 0)
    return bad / total


def detection_table(n_data: int, weights=(1, 2, 3, 4), n_control: int = 1) -> dict[int, float]:
    return {w: undetected_fraction(n_data, w, n_control) for w in weights}


def best_columns(n_data: int) -> tuple[tuple[int, int, int], tuple[int, ...]]:
    """Exhaustive search of the checksum columns: (fewest undetected 2-bit, adjacent-pair, 4-bit) patterns."""
    from itertools import product
    best = None
    n = n_data + 1
    pairs = list(combinations(range(n), 2))
    quads = list(combinations(range(n), 4))
    for cols in product(range(4), repeat=n_data):
        if cols[0] > 1:                     # colour values 1, 2, 3 are interchangeable
            continue
        c = list(cols) + [0]
        u2 = sum(c[i] == c[j] for i, j in pairs)
        if best is not None and u2 > best[0][0]:
            continue
        adj = sum(c[i] == c[i + 1] for i in range(n - 1))
        u4 = sum(c[i] ^ c[j] ^ c[k] ^ c[m] == 0 for i, j, k, m in quads)
        if best is None or (u2, adj, u4) < best[0]:
            best = ((u2, adj, u4), cols)
    return best


if __name__ == "__main__":
    for n, name in ((8, "motion8"), (11, "wheels11")):
        print(name, {w: f"{p:.4f}" for w, p in detection_table(n).items()})
