"""swarmlight.colours.classify of many LED samples at once (numpy): the same names and confidences, batched.

Kept equal to classify by tests/test_detect.py (random samples through both); the levels and palette are
classify's own (swarmlight.colours), only the arithmetic is vectorised.
"""
from __future__ import annotations

import numpy as np

from swarmlight import colours as C

_NAMES = [n for n in C.RGB if n != "white"]                       # the hued colours, classify's _HUED order
_CHROMA = np.array([C.chromaticity(C.RGB[n]) for n in _NAMES])   # (K,3)
_BY_NAME = np.argsort(np.array(_NAMES))                          # ties in distance go to the smaller name


def classify_many(rgb: np.ndarray, off_level: float = C.OFF_LEVEL) -> tuple[list[str], np.ndarray]:
    """(N,3) RGB samples 0..255 -> (names, confidences (N,) rounded to 4 digits), as classify gives each."""
    rgb = np.asarray(rgb, np.float64).reshape(-1, 3)
    n = len(rgb)
    if n == 0:
        return [], np.zeros(0)
    top, low = rgb.max(axis=1), rgb.min(axis=1)
    chroma = top - low
    names = np.full(n, C.OFF, dtype=object)
    conf = np.zeros(n)
    off = top < off_level
    conf[off] = 1.0 - top[off] / off_level
    grey = ~off & (chroma < C.CHROMA_MIN)
    white = grey & (top >= C.WHITE_LEVEL)
    names[white] = "white"
    fade = 1 - chroma / C.CHROMA_MIN
    conf[white] = np.minimum(1.0, (top[white] - C.WHITE_LEVEL) / 40 + 0.5) * fade[white]
    dim = grey & ~white
    conf[dim] = np.minimum(1.0, (C.WHITE_LEVEL - top[dim]) / 40 + 0.5) * fade[dim]
    hued = ~off & ~grey
    if hued.any():
        q = rgb[hued] - low[hued, None]
        x = q / q.sum(axis=1, keepdims=True)
        d = np.sqrt(((x[:, None, :] - _CHROMA[None]) ** 2).sum(axis=2))      # (M,K)
        # sorted by (distance, name) as classify does: stable sort by name first, then by distance
        dn = d[:, _BY_NAME]
        order = np.argsort(dn, axis=1, kind="stable")
        first, second = order[:, 0], order[:, 1]
        rows = np.arange(len(d))
        d1, d2 = dn[rows, first], dn[rows, second]
        c = np.where(d2 > 0, 1.0 - d1 / np.where(d2 > 0, d2, 1.0), 0.0)
        c *= np.minimum(1.0, (chroma[hued] - C.CHROMA_MIN) / C.CHROMA_MIN)
        conf[hued] = c
        names[hued] = np.array(_NAMES, dtype=object)[_BY_NAME[first]]
    return names.tolist(), np.round(conf, 4)
