"""Tag tracking: find this frame's tags around where they were in the last one, instead of searching the
whole frame (pure: numpy and OpenCV on the images given, no state here; DetectCore keeps the tracks).

For each tag of the last frame, in one batch:
1. start from its last corners moved on by its move between the two frames before (`predict`: constant
   velocity, at most two cells; a tag new to the last frame starts where it was),
2. refine them on the new frame with cv2.cornerSubPix (`follow`): a pass with a window of 0.6 cells
   (accurate: the tag's inner cells stay out of it); a tag that then fails step 3 (its prediction more than
   about half a cell off) again from its prediction, a pass with a window of 1.2 cells (it pulls in corners up
   to about a cell away) then the fine one; one call per window size,
3. verify: sample the tag's cells through the corners' homography (one cv2.remap for every tag) and
   check that the border is dark against the quiet zone around it and that the inner cells read the
   tag's own code word (at most `max_bit_errors` cells wrong), that its four corners moved together
   (`consistent`: a shift and a turn, each corner within a third of a cell of that; a corner pulled onto an
   inner cell's corner can leave the code word readable); after the fine pass, also that they form a
   parallelogram, as a small square's image does (`parallelogram`: a corner slid along an edge reads and moves
   with the others), else the tag goes on to the coarse pass.
A tag that fails is followed again from where its centre's optical flow from the last frame puts it (`flow`: a tag
new to the last frame has no move to go on yet; a tag that turned back). One that fails that too is searched for
with the full ArUco detector in a small window around its predicted
corners; one that is not there either is lost, and DetectCore searches for it in a wider window there in the next
frames (LOST_MARGIN, LOST_FRAMES), then leaves it to the search for new tags. Tags that come into view are found by
DetectCore's search for new tags, of the frame with the tracked tags filled in (`mask_tags`: the search then costs a
fraction of a whole one), one band of the frame at a time (`band`: [detect] search_slices).
"""
from __future__ import annotations

import cv2
import numpy as np

from . import geometry as geo


# The white square around a tag, in tag sides: as the arena renders it ([arena] tag_quiet_zone) and the bench's
# synthetic frames draw it; a narrower one (srcImg.jpg's) is covered by the same fill.
QUIET_ZONE = 1.5


def square_ring(dist: float, count: int, extent: float | None = None) -> np.ndarray:
    """(4*count, 2) points in the tag frame on the four lines at `dist` from the centre, `count` a side spread
    evenly over [-extent, extent) (extent: dist) along it, clockwise from the top side."""
    e = dist if extent is None else extent
    ring = np.linspace(-e, e, count + 1)[:-1]
    side = np.full_like(ring, dist)
    return np.vstack([np.column_stack([ring, -side]), np.column_stack([side, ring]),
                      np.column_stack([-ring, side]), np.column_stack([-side, -ring])])


class TagCodes:
    """The code word of every tag id of a dictionary, as its (m x m) bit matrix in ArUco's corner order."""

    def __init__(self, dictionary):
        self.dictionary = dictionary
        self.m = int(dictionary.markerSize)
        self.n_ids = int(dictionary.bytesList.shape[0])
        self._bits: dict[int, np.ndarray] = {}
        self._table = np.zeros((self.n_ids, self.m * self.m), bool)     # bits_of: row i = bits(i) once known
        self._known = np.zeros(self.n_ids, bool)
        n = self.m + 2                                   # cells across the tag: the bits + the black border
        c = -0.5 + (np.arange(n) + 0.5) / n              # cell centres, tag frame
        sub = np.array([-0.22, 0.22]) / n                # four samples a cell
        cy, cx = np.meshgrid(c, c, indexing="ij")
        sy, sx = np.meshgrid(sub, sub, indexing="ij")
        cells = np.stack([cx.ravel()[None] + sx.ravel()[:, None], cy.ravel()[None] + sy.ravel()[:, None]], -1)
        # (4*n*n, 2): the first sample of every cell, then the second, ..
        self.cell_points = cells.reshape(-1, 2)
        self.quiet_points = square_ring(0.5 + 0.45 / n, 4 * n, 0.5)   # half a cell outside the border
        self.sample_points = np.vstack([self.cell_points, self.quiet_points])
        self.around_points = square_ring(QUIET_ZONE / 2 + 1.0 / n, 4 * n)   # a cell outside the quiet zone
        border = np.zeros((n, n), bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        self.border = border.ravel()
        self.n_cells = n * n

    def bits_of(self, ids) -> np.ndarray:
        """(N, m*m) bool: the bits of each of these ids (one row a tag, from a table filled as ids are first seen)."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        if len(ids) and (ids.min() < 0 or ids.max() >= self.n_ids):
            bad = int(ids[(ids < 0) | (ids >= self.n_ids)][0])
            raise ValueError(f"tag id {bad} is not in a dictionary of {self.n_ids} ids")
        for i in np.unique(ids[~self._known[ids]]).tolist():
            self._table[i] = self.bits(i)
            self._known[i] = True
        return self._table[ids]

    def bits(self, tag_id: int) -> np.ndarray:
        """(m*m,) bool, True = white, row-major from corner 0."""
        b = self._bits.get(tag_id)
        if b is None:
            if not 0 <= tag_id < self.n_ids:
                raise ValueError(f"tag id {tag_id} is not in a dictionary of {self.n_ids} ids")
            img = cv2.aruco.generateImageMarker(self.dictionary, int(tag_id), self.m + 2, borderBits=1)
            b = self._bits[tag_id] = (img[1:-1, 1:-1] > 127).ravel()
        return b


def predict(ids: np.ndarray, corners: np.ndarray, before: tuple | None, cells_across: int,
            max_cells: float = 2.0) -> np.ndarray:
    """Where each tag of the last frame is now: its last corners moved on by its move between the two frames
    before (constant velocity; at most max_cells cells, no move for a tag not in the frame before). The move is
    the tag's, as a rigid square's: the shift of its centre and the turn that best fits its four corners
    (`best_turn`, as `consistent` fits it), so a corner set right (a refinement or the detector's re-anchoring
    putting back a corner that had slid along an edge) moves the prediction a quarter of as much, not all of it
    again: moved on corner by corner, a corner overshot past the fine pass's window and stayed there. Why, in
    figures: docs/benchmarks.md "Why the detector is built as it is"."""
    out = np.asarray(corners, np.float64).copy()
    if before is None or not len(out) or not len(before[0]):
        return out
    b_ids, b_c = np.asarray(before[0], np.int64), np.asarray(before[1], np.float64)
    ids = np.asarray(ids, np.int64)
    # each tag's place in the frame before (the last of an id found twice there), by a search of the sorted ids
    order = np.argsort(b_ids, kind="stable")
    sb = b_ids[order]
    at = np.searchsorted(sb, ids, side="right") - 1
    there = (at >= 0) & (sb[np.maximum(at, 0)] == ids)
    if not there.any():
        return out
    k, j = np.flatnonzero(there), order[at[there]]
    last, prev = out[k], b_c[j]
    c_last, c_prev = last.mean(axis=1), prev.mean(axis=1)          # (M, 2) centres
    b = last - c_last[:, None]                                      # the last square about its centre
    turn = best_turn(prev, last)
    cs, sn = np.cos(turn)[:, None], np.sin(turn)[:, None]
    nxt = np.stack([cs * b[..., 0] - sn * b[..., 1], sn * b[..., 0] + cs * b[..., 1]], axis=-1) \
        + (2 * c_last - c_prev)[:, None]                            # turned again, shifted again
    cell = geo.side_px(last) / cells_across
    ok = np.abs(nxt - last).reshape(-1, 8).max(axis=1) <= max_cells * cell
    out[k[ok]] = nxt[ok]
    return out


# cornerSubPix passes: (window half-width in cells of its tag, iterations, epsilon px)
FINE = ((0.6, 10, 0.05),)          # accurate: the tag's inner cells stay out of the window; its corners end
                                   # within 0.07 px of where 40 iterations to 0.001 px take them (0.01: 0.016 px,
                                   # 15 % more CPU)
COARSE = ((1.2, 8, 0.05),)         # pulls in corners up to about a cell away


def follow(gray: np.ndarray, ids: np.ndarray, predicted: np.ndarray, codes: "TagCodes",
           last: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(corners (N,4,2), ok (N,)): each tag refined from its predicted corners and checked (`verify`,
    `consistent`). The fine pass alone first (most tags are where they were predicted, within its window); a
    tag that fails it and was predicted to move is refined by the fine pass from its `last` corners (it stopped
    or turned back: a robot told to stop, one that met another; in the bench's scene every tag at the ends of
    its back and forth), and one that fails that too from its prediction by the coarse pass, then the fine one
    (a coarse pass costs about five fine ones)."""
    cells = codes.m + 2

    def good(ids_, start, ref_):
        return verify(gray, ids_, ref_, codes) & consistent(start, ref_, cells)
    ref = refine(gray, predicted, cells, FINE)
    ok = good(ids, predicted, ref) & parallelogram(ref, cells)
    if last is not None:
        bad = np.flatnonzero(~ok & np.any(predicted != last, axis=(1, 2)))
        if len(bad):
            still = refine(gray, last[bad], cells, FINE)
            fine = good(ids[bad], last[bad], still) & parallelogram(still, cells)
            ref[bad[fine]] = still[fine]
            ok[bad[fine]] = True
    bad = np.flatnonzero(~ok)
    if len(bad):
        # the coarse pass's window reaches a corner slid along an edge; what it gives is kept if it reads and moved
        # with the rest, parallelogram or not (a small tag in heavy JPEG can be none: sent on to the detector in a
        # window, ten fine passes' cost, such tags made a 256-tag frame 6 % dearer)
        again = refine(gray, predicted[bad], cells, COARSE + FINE)
        ref[bad] = again
        ok[bad] = good(ids[bad], predicted[bad], again)
    return ref, ok


def flow(last_gray: np.ndarray, gray: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(N,4,2): each tag's last corners shifted by its centre's optical flow from the last frame to this one
    (pyramidal Lucas-Kanade on a window of the tag and half a side round it: the pyramid of that window, not of the
    whole frame, 0.15 ms a tag where a window's search with the detector costs 0.6); a tag whose flow is not found
    keeps its corners. For `follow` to refine from."""
    out = np.asarray(corners, np.float64).copy()
    for k, c in enumerate(out):
        if not np.all(np.isfinite(c)):
            continue
        x0, y0, x1, y1 = window(c, gray.shape, 0.5)
        if x1 - x0 < 8 or y1 - y0 < 8:
            continue
        at = (c.mean(axis=0) - (x0, y0)).reshape(1, 1, 2).astype(np.float32)
        to, found, _ = cv2.calcOpticalFlowPyrLK(last_gray[y0:y1, x0:x1], gray[y0:y1, x0:x1], at, None,
                                                winSize=(21, 21), maxLevel=2)
        if found[0, 0]:
            out[k] += (to - at).reshape(2)
    return out


def in_image(corners: np.ndarray, shape) -> np.ndarray:
    """(N,) bool: all four corners of each tag finite and on the image, within [0, w-1] x [0, h-1]."""
    c = np.asarray(corners, np.float64)
    h, w = shape[:2]
    with np.errstate(invalid="ignore"):
        return np.all((c[..., 0] >= 0) & (c[..., 0] <= w - 1) & (c[..., 1] >= 0) & (c[..., 1] <= h - 1), axis=1)


def refine(gray: np.ndarray, corners: np.ndarray, cells_across: int, passes=COARSE + FINE) -> np.ndarray:
    """cornerSubPix of every corner; passes of (window half-width in cells of its tag, iterations, epsilon px).

    A tag with a corner off the image (predicted past its edge, or moved off it by a pass before) is left as it
    is by the pass: cornerSubPix raises on such a corner for the whole call, and `verify` then fails the tag
    alone, which goes on to the search."""
    out = np.asarray(corners, np.float32).copy()
    if not len(out):
        return out.astype(np.float64)
    with np.errstate(invalid="ignore"):
        cell = geo.side_px(corners) / cells_across
    for f, iters, eps in passes:
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, iters, eps)
        on = in_image(out, gray.shape) & np.isfinite(cell)
        half = np.clip(np.round(np.where(on, f * cell, 0)), 2, 12).astype(int)
        for w in np.unique(half[on]):
            sel = np.flatnonzero(on & (half == w))
            pts = out[sel].reshape(-1, 1, 2)
            cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), crit)
            out[sel] = pts.reshape(-1, 4, 2)
    return out.astype(np.float64)


def best_turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) the angle that best turns each square of a (N,4,2), about its centre, onto b's about its own (2-D
    Procrustes): how a tag turned between two frames."""
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    return np.arctan2((a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).sum(axis=1),
                      (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]).sum(axis=1))


def consistent(last: np.ndarray, new: np.ndarray, cells_across: int, tolerance: float = 0.35) -> np.ndarray:
    """(N,) bool: the refined corners moved together, as a tag moves between two frames: each corner's move
    differs from the four corners' mean move (a shift) by at most `tolerance` cells plus what the turn of a
    rigid square explains. A corner pulled onto an inner cell's corner (a refinement gone wrong, which the
    code word may not show) fails."""
    last, new = np.asarray(last, np.float64), np.asarray(new, np.float64)
    if not len(last):
        return np.zeros(0, bool)
    cell = geo.side_px(last) / cells_across
    # each square about its centre, as x and y arrays (N,4)
    ax, ay, bx, by = (v - 0.25 * (v[:, 0] + v[:, 1] + v[:, 2] + v[:, 3])[:, None]
                      for v in (last[..., 0], last[..., 1], new[..., 0], new[..., 1]))
    # the best rotation of the last square onto the new one, then what is left over
    ang = best_turn(last, new)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    dx, dy = bx - (c * ax - s * ay), by - (s * ax + c * ay)
    return np.sqrt(dx * dx + dy * dy).max(axis=1) <= tolerance * cell


# how far a tracked tag's corners may be from a parallelogram (|c0 + c2 - c1 - c3|, in cells of the tag) before the
# coarse pass refines it again: a square seen from above is one to within 0.06 cells (median of an emulated run;
# 0.3 under sensor noise, up to 0.75 in heavy JPEG, the authors' frame 0.17 at most); a corner slid 3 px along an
# edge of a 19 px tag is 0.95 off. At 0.75, 0.9 % of the bench's tracked 256 tags take the coarse pass for it
PARALLELOGRAM_CELLS = 0.75


def parallelogram(corners: np.ndarray, cells_across: int, tolerance: float = PARALLELOGRAM_CELLS) -> np.ndarray:
    """(N,) bool: each tag's corners form a parallelogram, as a small square's image does, to within `tolerance`
    cells. A corner that the fine pass slid along an edge, off the tag's corner, can still read the code word and
    move with the other three (`consistent`) frame after frame: it fails this (a 19 px tag held that way had its
    LED sampled 3-5 px off for 0.8 s, until its re-anchoring)."""
    c = np.asarray(corners, np.float64)
    if not len(c):
        return np.zeros(0, bool)
    off = np.linalg.norm(c[:, 0] + c[:, 2] - c[:, 1] - c[:, 3], axis=1)
    return off <= tolerance * geo.side_px(c) / cells_across


def sample(gray: np.ndarray, corners: np.ndarray, codes: TagCodes) -> tuple[np.ndarray, np.ndarray]:
    """(cells (N, cells), quiet (N, Q)): each tag's cells (the mean of four samples about each cell's centre) and
    its quiet zone's ring of samples, through the corners' homography (one cv2.remap for every tag)."""
    n = len(corners)
    hs = geo.tag_homographies(corners)
    x, y = geo.map_points_xy(hs, codes.sample_points)                  # (N, P) each
    vals = cv2.remap(gray, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    vals = vals.reshape(n, -1).astype(np.float32)
    k = codes.n_cells
    # a cell's four samples summed as four blocks (a mean over a last axis of 4 costs numpy 4x as much)
    return (vals[:, :k] + vals[:, k:2 * k] + vals[:, 2 * k:3 * k] + vals[:, 3 * k:4 * k]) * 0.25, vals[:, 4 * k:]


def row_median(a: np.ndarray) -> np.ndarray:
    """np.median(a, axis=1) of a 2-D array, the same numbers: each row's middle by np.partition (np.median's
    own machinery costs about 8 times as much on a frame's (256, 96) quiet zones)."""
    k = a.shape[1]
    h = k // 2
    if k % 2:
        return np.partition(a, h, axis=1)[:, h]
    p = np.partition(a, (h - 1, h), axis=1)
    return (p[:, h - 1] + p[:, h]) / 2


def verify(gray: np.ndarray, ids: np.ndarray, corners: np.ndarray, codes: TagCodes, max_bit_errors: int = 1,
           min_contrast: float = 12.0) -> np.ndarray:
    """(N,) bool: the tag with this id is at these corners (border dark against the quiet zone, code word read)."""
    n = len(ids)
    if n == 0:
        return np.zeros(0, bool)
    cells, quiet = sample(gray, corners, codes)
    black = cells[:, codes.border].mean(axis=1)
    white = row_median(quiet)
    thr = 0.5 * (black + white)
    ok = (white - black) >= min_contrast
    ok &= (cells[:, codes.border] >= thr[:, None]).sum(axis=1) <= 1    # at most one border cell not dark
    inner = cells[:, ~codes.border] > thr[:, None]
    expected = codes.bits_of(ids)
    ok &= (inner != expected).sum(axis=1) <= max_bit_errors
    return ok & in_image(corners, gray.shape)


def mask_tags(gray: np.ndarray, corners: np.ndarray, codes: TagCodes) -> np.ndarray:
    """A copy of the frame with each of these tags and its white quiet zone (a square of QUIET_ZONE tag sides,
    half a cell more for blur) filled with the level around it (the median of a ring a cell outside the quiet
    zone): a search of it finds only the tags that are not these, and no candidate where they were. ArUco's
    cost is mostly its candidates', and a quiet zone left white on a darker body is one it warps and rejects:
    at 256 tags 1920x1080 a search of the whole frame costs 140-150 ms, of the frame with the tags alone filled
    55-60, with their quiet zones too 15-20 (the frame's thresholds and contours)."""
    out = gray.copy()
    if not len(corners):
        return out
    n = codes.m + 2
    hs = geo.tag_homographies(corners)
    x, y = geo.map_points_xy(hs, codes.around_points)
    around = cv2.remap(gray, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    level = np.round(row_median(around)).astype(int).tolist()
    half = QUIET_ZONE / 2 + 0.5 / n
    for poly, v in zip(np.round(geo.map_points(hs, geo.TAG_CORNERS * (2 * half))).astype(np.int32), level):
        cv2.fillConvexPoly(out, poly, v)
    return out


# a lost tag's window the frame after, in tag sides on every side of its predicted corners: it moved on another frame
# (a tag moves at most a fifth of its side a frame in the scenes) and its prediction was off by what lost it
LOST_MARGIN = 2.0
# ... searched for there in each of this many frames until found (a tag under its own spot's bits, then beside its
# checksum colour, was unreadable for up to 11 frames at 3 px a cell)
LOST_FRAMES = 10


def window(corners: np.ndarray, shape, margin: float = 1.0) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the corners' box grown by margin x the tag side on every side, within the image."""
    side = float(geo.side_px(corners[None])[0])
    x0, y0 = corners.min(axis=0) - margin * side - 2
    x1, y1 = corners.max(axis=0) + margin * side + 2
    h, w = shape[:2]
    return max(0, int(x0)), max(0, int(y0)), min(w, int(np.ceil(x1)) + 1), min(h, int(np.ceil(y1)) + 1)


def search_windows(find, gray: np.ndarray, predicted: np.ndarray, margin: float = 1.0
                   ) -> tuple[list[int], list[np.ndarray]]:
    """The full detector `find(image) -> (ids, corners)` in a window around each predicted tag (`window`, margin
    tag sides); every tag it finds there, in frame coordinates."""
    ids_out: list[int] = []
    corners_out: list[np.ndarray] = []
    for c in predicted:
        if not np.all(np.isfinite(c)):
            continue
        x0, y0, x1, y1 = window(c, gray.shape, margin)
        if x1 - x0 < 8 or y1 - y0 < 8:
            continue
        ids, cs = find(gray[y0:y1, x0:x1])
        for i, q in zip(ids, cs):
            ids_out.append(int(i))
            corners_out.append(q + (x0, y0))
    return ids_out, corners_out


def band(k: int, slices: int, height: int, overlap: int) -> tuple[int, int]:
    """(y0, y1): the rows of band k of `slices` equal bands of a frame `height` rows high, each grown by `overlap`
    rows on the sides it shares with a neighbour (a tag with its quiet zone across two bands is whole in one)."""
    y0, y1 = k * height // slices, (k + 1) * height // slices
    return max(0, y0 - overlap), min(height, y1 + overlap)
