"""Detect's pure core: one camera frame -> the detections of that frame (schemas/detections.json).

Per tag: id, corners, centre and heading in the image; the pose on the arena plane (solvePnP from the camera
intrinsics and the tag side); the panel spot (centre + outline, camera px) at the robot type's panel offset in
the tag's own frame, its radius [detect] spot_radius panel radii, mapped through the tag's corner
homography; the LED colour sampled at the LED offset, as raw RGB and as the nearest colour with a confidence
(swarmlight.colours.classify_many). Each spot is clipped off every other robot's panel ([detect] spot_clearance,
geometry.clip_spots), and the message gives the panel's radius in camera px beside it (spot.panel_radius).
Small tags are searched for once more on the frame upsampled ([detect] upsample); every tag found is verified by
its own code word read at its cells' centres (`find_tags`).
Every stage runs on all tags of the frame at once (numpy arrays; the message's lists rounded in bulk).

Tracking ([detect] tracking = true, the default): `step` finds each tag of the last frame around its last corners
moved on by its last move (services/detect/tracking.py); once in `full_search_every` frames it searches the frame
for tags new to it, with the tracked ones filled in (cheap: ArUco's cost is in its candidates), one of
`search_slices` bands at a time (spread over those frames), and finds each tracked tag again with the detector in a
window round it once in that many frames (a track cannot lock off its tag for good); a tag lost is searched for in
a wider window where it was lost, the next frame. It searches the whole frame only on the first frame, when no tag is
left to track, and when a frame is not later than the last one (a replay restarting, a video looping): no frame of a
steady run costs a whole search (a 2986x1680 frame's is ~150 ms, its camera period 33). The detections are
then a function of the config and the ordered sequence of frames (with several workers, [detect] worker = K of
workers = N, of the frames this worker takes: frame_index % N == K, so each worker's tracking is deterministic for its
ordered subsequence); with tracking = false, and in `detect_image` without a stamp, of the frame alone. The stage times
(detect, pose, colour, ms) are measured but kept out of the message: they are in `last_times_ms` for the shell's
telemetry.

Config: the full config dict (config/swarmlight.toml). It reads [detect], [camera] (`dictionary`, and
`intrinsics`: the calibration's numbers, filled in by the shell from `camera.calibration` with
swarmlight.calibration.embed_camera_calibration so the core reads no file) and [robot_types].
"""
from __future__ import annotations

import copy
import gc
import time
from dataclasses import dataclass

import cv2
import numpy as np

from swarmlight import colours
from swarmlight.lockstep import LatestAnswer
from swarmlight.calibration import aruco_dictionary, aruco_dictionary_name, scaled_intrinsics
from swarmlight.frames import FrameError, decode_frame
from swarmlight import topics

from . import geometry as geo
from . import tracking

INPUT = topics.CAPTURE_FRAME
OUTPUT = topics.DETECT_MARKERS
LEDS = topics.DETECT_LEDS      # real time: each tracked tag's LED, read before the frame's tags are (`early`)

REFINEMENTS = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
               "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}

DEFAULT_ROBOT = {"tag_size_m": 0.04, "panel_offset": [0.0, -1.6], "panel_radius": 0.75,
                 "led_offset": [0.0, 1.1], "led_radius": 0.12}


SEARCH_PAD = 16          # px of repeated edge round an image searched (`_search`)


# the window round a tracked tag found again (_reanchor), in tag sides each way: its corners are this frame's, a cell
# off at worst, so half a side holds it and enough of its quiet zone (the same 299 of 300 tags of a 2986x1680 tile
# found, at the same corners, as at 1 side; 0.19 ms a window where 1 side took 0.29)
REANCHOR_MARGIN = 0.5


class DetectConfigError(ValueError):
    pass


@dataclass(frozen=True)
class RobotGeometry:
    tag_size_m: float
    panel_offset: tuple[float, float]
    panel_radius: float
    led_offset: tuple[float, float]
    led_radius: float

    @classmethod
    def from_config(cls, d: dict, where: str) -> "RobotGeometry":
        v = {**DEFAULT_ROBOT, **d}
        try:
            return cls(float(v["tag_size_m"]), (float(v["panel_offset"][0]), float(v["panel_offset"][1])),
                       float(v["panel_radius"]), (float(v["led_offset"][0]), float(v["led_offset"][1])),
                       float(v["led_radius"]))
        except (TypeError, ValueError, IndexError) as e:
            raise DetectConfigError(f"{where}: {e}") from None


def detector_parameters(d: dict) -> cv2.aruco.DetectorParameters:
    p = cv2.aruco.DetectorParameters()
    ref = str(d.get("corner_refinement", "subpix")).lower()
    if ref not in REFINEMENTS:
        raise DetectConfigError(f"detect.corner_refinement = {ref!r}: expected one of {', '.join(REFINEMENTS)}")
    p.cornerRefinementMethod = REFINEMENTS[ref]
    # every other key of [detect.aruco] is a DetectorParameters field, by its OpenCV name
    for k, val in (d.get("aruco") or {}).items():
        if not hasattr(p, k):
            raise DetectConfigError(f"detect.aruco.{k}: no such cv2.aruco.DetectorParameters field")
        setattr(p, k, type(getattr(p, k))(val))
    return p


class DetectCore:
    name = "detect"
    inputs = (INPUT,)
    outputs = (OUTPUT, LEDS)

    def __init__(self, config: dict):
        self.config = config
        det = dict(config.get("detect") or {})
        cam = dict(config.get("camera") or {})
        self.dictionary = aruco_dictionary_name(det.get("dictionary") or cam.get("dictionary") or "DICT_4X4_50")
        self._params = detector_parameters(det)
        self._perimeter_rates = (self._params.minMarkerPerimeterRate, self._params.maxMarkerPerimeterRate)
        self._frame_side = 0          # the larger side of the frame being tracked: its windows' least perimeter
        self.detector = cv2.aruco.ArucoDetector(aruco_dictionary(self.dictionary), self._params)
        types = config.get("robot_types") or {}
        self.robot_types = {n: RobotGeometry.from_config(t, f"robot_types.{n}") for n, t in types.items()}
        self.default_type = det.get("robot_type", "swarmbot")
        if self.default_type not in self.robot_types:
            self.robot_types[self.default_type] = RobotGeometry.from_config({}, "defaults")
        self.tag_types = {int(k): v for k, v in (det.get("tag_types") or {}).items()}
        for tid, t in self.tag_types.items():
            if t not in self.robot_types:
                raise DetectConfigError(f"detect.tag_types.{tid} = {t!r}: no [robot_types.{t}]")
        self.spot_points = int(det.get("spot_points", 16))
        self.spot_radius = float(det.get("spot_radius", 1.0))
        if not 1.0 <= self.spot_radius <= 2.0:
            raise DetectConfigError(f"detect.spot_radius = {self.spot_radius}: the spot's radius in panel radii, "
                                    f"within 1 .. 2")
        # the spot is kept this much (in panel radii) off every other robot's panel; < 0: not clipped
        self.spot_clearance = float(det.get("spot_clearance", 0.2))
        intr = cam.get("intrinsics") or None
        self.intrinsics = None
        if intr:
            self.intrinsics = (np.asarray(intr["camera_matrix"], np.float64).reshape(3, 3),
                               np.asarray(intr.get("dist_coeffs", []), np.float64).ravel(),
                               tuple(intr["image_size"]) if intr.get("image_size") else None)
        rv, tv = det.get("arena_rvec") or [], det.get("arena_tvec") or []
        if bool(rv) != bool(tv) or (rv and (len(rv) != 3 or len(tv) != 3)):
            raise DetectConfigError("detect.arena_rvec and detect.arena_tvec: give both, 3 numbers each, or neither")
        self.extrinsics = (rv, tv) if rv else None
        self._pose_solvers: dict[tuple[int, int], geo.PoseSolver] = {}
        self.last_times_ms: dict[str, float] = {}   # wall clock a stage, of the last frame
        self.last_cpu_ms: dict[str, float] = {}     # this thread's CPU time a stage, of the last frame
        self.tracking = bool(det.get("tracking", False))
        self.full_search_every = int(det.get("full_search_every", 30))
        if self.full_search_every < 1:
            raise DetectConfigError(f"detect.full_search_every = {self.full_search_every}: expected 1 or more")
        self.search_slices = int(det.get("search_slices", 1))
        if not 1 <= self.search_slices <= self.full_search_every:
            raise DetectConfigError(f"detect.search_slices = {self.search_slices}: expected 1 .. full_search_every")
        self.codes = tracking.TagCodes(aruco_dictionary(self.dictionary))
        self.upsample = float(det.get("upsample", 2))
        self.upsample_below_px = float(det.get("upsample_below_px", 48))
        self.upsample_max_pixels = int(det.get("upsample_max_pixels", 1_000_000))
        self.verify_bit_errors = int(det.get("verify_bit_errors", 1))
        if self.upsample < 1:
            raise DetectConfigError(f"detect.upsample = {self.upsample}: expected 1 (off) or more")
        self.last_rejected = 0
        self._tracks: tuple | None = None        # (ids, corners, frame size) of the last frame
        self._prev_tracks: tuple | None = None   # (ids, corners) of the frame before it, for the tags' motion
        self._last_gray: np.ndarray | None = None  # the last frame, for a tag's optical flow (tracking.flow)
        self._last_stamp: int | None = None
        self.latest = LatestAnswer()     # a camera frame sent again (a healed lockstep stall): the same answer
        self._since_full = 0
        self._lost = _no_lost()                  # (ids, corners, frames since) of each place a tag was lost at
        self._slice = 0                          # the band of the frame the next search for new tags takes
        self._anchor = 0                         # the next tracked tag to find again with the detector (_reanchor)
        self._frames_tracked = 0
        self.last_counters: dict[str, int] = {}
        self._decoded: tuple | None = None       # (stamp, image) of the frame `early` decoded, for its `step`
        # several workers sharing the frames: this one takes the frames with frame_index % workers == worker
        self.worker, self.workers = parse_worker(det.get("worker", 0), det.get("workers", 1))

    # ------------------------------------------------------------------------------------------ pieces
    def geometry_of(self, tag_id: int) -> RobotGeometry:
        return self.robot_types[self.tag_types.get(tag_id, self.default_type)]

    def pose_solver(self, size: tuple[int, int]) -> geo.PoseSolver | None:
        if self.intrinsics is None:
            return None
        if size not in self._pose_solvers:
            k, dist, csize = self.intrinsics
            self._pose_solvers[size] = geo.PoseSolver(scaled_intrinsics(k, csize, size), dist, self.extrinsics)
        return self._pose_solvers[size]

    def find_tags(self, gray: np.ndarray, side_px: float | None = None, frame_pixels: int | None = None,
                  any_size: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(ids (N,), corners (N,4,2)) sorted by id, then by position (a deterministic order).

        The search at the frame's own scale; where its tags are small (median side under `upsample_below_px`;
        where it finds none, `side_px`, the tags' side if known, else always) and the frame allows it (at most
        `upsample_max_pixels`; `frame_pixels`: those of the frame this is a window of; any_size: any size), once more
        upsampled `upsample` times (bicubic: a tag of 2-3 px a cell is then found as one of 5-6), its tags taking the
        place of the first search's. Then every tag is verified (its border dark against its quiet zone, its cells
        sampled at their sub-pixel centres read its own code word, tracking.verify) and an id found at two places is
        dropped at both: one of them is false and nothing tells which."""
        ids, c = self._search(gray)
        side = float(np.median(geo.side_px(c))) if len(ids) else side_px
        pixels = frame_pixels or gray.shape[0] * gray.shape[1]
        if (self.upsample > 1 and (any_size or pixels <= self.upsample_max_pixels)
                and (side is None or side < self.upsample_below_px)):
            big = cv2.resize(gray, None, fx=self.upsample, fy=self.upsample, interpolation=cv2.INTER_CUBIC)
            u_ids, u_c = self._search(big)
            u_c = (u_c + 0.5) / self.upsample - 0.5
            keep = ~np.isin(ids, u_ids)
            ids, c = np.concatenate([u_ids, ids[keep]]), np.concatenate([u_c, c[keep]])
        if len(ids) and self.verify_bit_errors >= 0:
            ok = tracking.verify(gray, ids, c, self.codes, self.verify_bit_errors)
            uniq, counts = np.unique(ids, return_counts=True)
            ok &= ~np.isin(ids, uniq[counts > 1])
            self.last_rejected = int((~ok).sum())
            ids, c = ids[ok], c[ok]
        if not len(ids):
            return np.zeros(0, int), np.zeros((0, 4, 2))
        order = np.lexsort((c[:, :, 1].mean(1), c[:, :, 0].mean(1), ids))
        return ids[order], c[order]

    def _search(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ArUco's detector on the image with its edge pixels repeated SEARCH_PAD px further out: a tag whose white
        quiet zone ends a few px before the image's edge, a dark strip between, is otherwise not found (ArUco drops
        the quiet zone's own square as a candidate at the edge, and the tag's square nested in it with it)."""
        p = SEARCH_PAD
        # ArUco's perimeter bounds are rates of the image's larger side: kept to the same px as the image's own, or
        # the padding would raise the least perimeter a tag needs (docs/benchmarks.md, issue 25); a window of the
        # frame (tracking's searches) keeps the frame's least perimeter in px, as a search of the whole frame has it
        # (of a window's own side, a 106 px window took every 2 px contour for a candidate: 1.8 ms a window, 14 to
        # 25 a frame at 400 tags of 2986x1680; 0.9 ms with the frame's)
        big = max(gray.shape[:2])
        least = max(big, self._frame_side)
        self._params.minMarkerPerimeterRate = self._perimeter_rates[0] * least / (big + 2 * p)
        self._params.maxMarkerPerimeterRate = self._perimeter_rates[1] * big / (big + 2 * p)
        self.detector.setDetectorParameters(self._params)
        corners, ids, _ = self.detector.detectMarkers(cv2.copyMakeBorder(gray, p, p, p, p, cv2.BORDER_REPLICATE))
        if ids is None or len(ids) == 0:
            return np.zeros(0, int), np.zeros((0, 4, 2))
        return ids.ravel().astype(int), np.asarray(corners, np.float64).reshape(-1, 4, 2) - p

    def track_tags(self, gray: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """This frame's (ids, corners): tracked from the last frame's, or by a whole search (see the module doc).

        The search for new tags, of the frame with the tracked ones filled in (tracking.mask_tags), takes one of
        `search_slices` bands of it (tracking.band) every full_search_every // search_slices frames, the bands in
        turn; an id found there that is also tracked is dropped at both places (one of them is false) and is lost.
        A tag lost (that, or not found in a window round its prediction) is searched for in a wider window round
        each place it was lost (tracking.LOST_MARGIN) in each of the next tracking.LOST_FRAMES frames until it is
        found, then it is the search for new tags' to find. So no frame but one that starts tracking costs a whole
        search; that one is upsampled where its tags are small, whatever the frame's size (find_tags `any_size`): it
        is the one search of the whole frame at that scale."""
        size = gray.shape[:2]
        self._frame_side = max(size)
        tr = self._tracks
        whole = (tr is None or not len(tr[0]) or tr[2] != size or self._last_stamp is None
                 or stamp_ns <= self._last_stamp)
        new_search = not whole and self._since_full + 1 >= max(1, self.full_search_every // self.search_slices)
        counts = {"full_search": int(whole), "new_search": int(new_search), "tracked": 0, "recovered": 0, "lost": 0,
                  "left": 0, "new": 0, "found_again": 0, "flowed": 0}
        lost_at: list[tuple] = []                 # (id, corners, frames since) of each place a tag is lost at
        if whole:
            ids, corners = self.find_tags(gray, any_size=True)
            self._lost = _no_lost()
        else:
            t_ids, t_c = tr[0], tracking.predict(tr[0], tr[1], self._prev_tracks, self.codes.m + 2)
            ref, ok = tracking.follow(gray, t_ids, t_c, self.codes, tr[1])
            if not ok.all() and self._last_gray is not None and self._last_gray.shape == gray.shape:
                bad = np.flatnonzero(~ok)
                again, ok_again = tracking.follow(gray, t_ids[bad], tracking.flow(self._last_gray, gray, tr[1][bad]),
                                                  self.codes)
                ref[bad[ok_again]] = again[ok_again]
                ok[bad[ok_again]] = True
                counts["flowed"] = int(ok_again.sum())
            counts["tracked"] = int(ok.sum())
            missing = np.flatnonzero(~ok)
            if not len(missing) and not len(self._lost[0]):  # every tag tracked (the common case): no lists to make
                ids, corners = t_ids, ref
            else:
                ids_l, c_l = list(t_ids[ok]), list(ref[ok])

                # a window is upsampled where its tags are small, whatever the frame's size (upsample_max_pixels bounds
                # a whole search's cost, not a window's): at 2986x1680, 5x5 tags of ~21 px (3 px a cell) are found
                # at the frame's scale only now and then, and a tag lost there was not found again for seconds
                f_ids, f_c = tracking.search_windows(self.find_tags, gray, t_c[missing])
                a_ids, a_c = _once(*tracking.search_windows(self.find_tags, gray, self._lost[1], tracking.LOST_MARGIN))
                want = {int(t_ids[k]) for k in missing}
                have = set(int(i) for i in ids_l)
                for i, c in zip(f_ids + a_ids, f_c + a_c):
                    if i not in have:
                        have.add(i)
                        ids_l.append(i)
                        c_l.append(c)
                        counts["recovered"] += int(i in want)
                        counts["found_again"] += int(i not in want and i in a_ids)
                # a tag not found again whose predicted corners are off the image has left it: no reason to search
                # for it again (the search for new tags finds it when it is back in)
                gone = [k for k in missing if int(t_ids[k]) not in have]
                inside = tracking.in_image(t_c[gone], size) if gone else np.zeros(0, bool)
                counts["left"] = int((~inside).sum())
                counts["lost"] = int(inside.sum())
                lost_at += [(int(t_ids[k]), t_c[k], 0) for k, i in zip(gone, inside) if i]
                lost_at += [(int(i), c, int(n) + 1) for i, c, n in zip(*self._lost) if n + 1 < tracking.LOST_FRAMES]
                ids = np.asarray(ids_l, int)
                corners = np.asarray(c_l, np.float64).reshape(-1, 4, 2)
            corners = self._reanchor(gray, ids, corners, new_search)
            if new_search:
                n_ids, n_c = self._search_band(gray, ids, corners)
                twice = np.isin(ids, n_ids)
                counts["lost"] += int(twice.sum())
                counts["new"] = int((~np.isin(n_ids, ids)).sum())
                keep = ~np.isin(n_ids, ids)
                lost_at += [(int(i), c, 0) for i, c in zip(ids[twice], corners[twice])]
                lost_at += [(int(i), c, 0) for i, c in zip(n_ids[~keep], n_c[~keep])]
                ids = np.concatenate([ids[~twice], n_ids[keep]])
                corners = np.concatenate([corners[~twice], n_c[keep]]).reshape(-1, 4, 2)
            if len(ids):
                order = np.lexsort((corners[:, :, 1].mean(1), corners[:, :, 0].mean(1), ids))
                ids, corners = ids[order], corners[order]
            now = set(ids.tolist())
            lost_at = [e for e in lost_at if e[0] not in now]
            self._lost = (np.array([e[0] for e in lost_at], int), np.array([e[1] for e in lost_at], np.float64
                                                                           ).reshape(-1, 4, 2),
                          np.array([e[2] for e in lost_at], int))
        self._since_full = 0 if whole or new_search else self._since_full + 1
        self._prev_tracks = None if whole or tr is None else (tr[0], tr[1])
        self._tracks = (ids, corners, size)
        self._last_gray = gray
        self._last_stamp = int(stamp_ns)
        self.last_counters = counts
        self._frame_side = 0
        return ids, corners

    def _search_band(self, gray: np.ndarray, ids: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The search for new tags in the next band of the frame (tracking.band; the whole frame at search_slices
        = 1), the tracked tags filled in: (ids, corners) in frame coordinates. Neighbouring bands share twice the
        largest tracked tag's quiet zone (3 sides: its square turned 45 degrees spans 2.1), so a tag in view, quiet
        zone and all, is whole in one of them."""
        k, self._slice = self._slice, (self._slice + 1) % self.search_slices
        sides = geo.side_px(corners) if len(ids) else np.zeros(0)
        over = int(np.ceil(tracking.QUIET_ZONE * sides.max())) if len(sides) else 0
        y0, y1 = tracking.band(k, self.search_slices, gray.shape[0], over)
        ys = corners[..., 1] if len(ids) else np.zeros((0, 4))
        near = (ys.max(axis=1) >= y0 - over) & (ys.min(axis=1) < y1 + over)      # tags (and quiet zones) in it
        part = tracking.mask_tags(gray[y0:y1], corners[near] - (0.0, y0), self.codes)
        n_ids, n_c = self.find_tags(part, float(np.median(sides)) if len(sides) else None,
                                    frame_pixels=gray.shape[0] * gray.shape[1])
        return n_ids, n_c + (0.0, y0)

    def _reanchor(self, gray: np.ndarray, ids: np.ndarray, corners: np.ndarray, searching: bool) -> np.ndarray:
        """Tracked tags found again by ArUco's detector in a window round each, in turn, so that each is once every
        `full_search_every` frames (of those that do not search for new tags): its corners are then the detector's,
        refined and verified as a track's. A track can lock on corners a cell off that still read the tag's code
        (turned 12 degrees, after a spin): the periodic search masks tracked tags, so it held for good, and the LED
        sampled 5 px off its place read a checksum colour at confidence 0.1 (a robot at the floor's edge failed 3
        packets of 4 attempts each in a 60 s emulated run). The bare detector, not find_tags: 0.5 ms a window where
        find_tags took 3.3."""
        n = len(ids)
        # not in a frame that searches for new tags (it has that search's cost: 6 ms at 400 tags of 2986x1680, as
        # much as the windows here), so no frame has both: the frames counted are the others
        if searching and self.full_search_every // self.search_slices > 1:
            return corners
        self._frames_tracked += 1
        if not n or self._frames_tracked % max(1, self.full_search_every // n):
            return corners
        pick = [(self._anchor + k) % n for k in range(max(1, -(-n // self.full_search_every)))]
        self._anchor = (pick[-1] + 1) % n
        found: dict[int, np.ndarray] = {}          # id -> its corners in the frame, the first found
        for i, c in zip(*tracking.search_windows(self._search, gray, corners[pick], REANCHOR_MARGIN)):
            found.setdefault(int(i), c)
        ks = np.array([k for k in pick if int(ids[k]) in found], int)
        if not len(ks):
            return corners
        # refined and verified at once (each tag's corners alone, as one at a time: 2.5 ms of 14 a frame, now 0.4)
        cs = tracking.refine(gray, np.array([found[int(ids[k])] for k in ks]).reshape(-1, 4, 2), self.codes.m + 2,
                             tracking.FINE)
        ok = tracking.verify(gray, ids[ks], cs, self.codes)
        if not ok.any():
            return corners
        out = corners.copy()
        out[ks[ok]] = cs[ok]
        return out

    # ------------------------------------------------------------------------------------------ the step
    def detect_image(self, image: np.ndarray, stamp_ns: int | None = None) -> list[dict]:
        """The markers list of one image (mono8 or bgr8). With a stamp and tracking on, the frame is the next of
        a sequence (tags tracked from the last one); without, a full search of this image alone."""
        t0, c0 = time.perf_counter(), time.thread_time()
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if self.tracking and stamp_ns is not None:
            ids, corners = self.track_tags(gray, stamp_ns)
        else:
            ids, corners = self.find_tags(gray)
        t1, c1 = time.perf_counter(), time.thread_time()
        n = len(ids)
        kind, geos = self._kinds(ids)
        solver = self.pose_solver((image.shape[1], image.shape[0]))
        poses = (solver.pose_array(corners, np.array([g.tag_size_m for g in geos])[kind]) if solver and n
                 else None)
        hs = geo.tag_homographies(corners)
        centres = geo.map_points(hs, np.zeros((1, 2)))[:, 0] if n else np.zeros((0, 2))
        headings = geo.image_heading(hs) if n else np.zeros(0)
        # spot centre + outline and LED centre, batched over the tags of each robot type
        spots = np.zeros((n, self.spot_points + 1, 2))
        led_c = np.zeros((n, 2))
        for j, g in enumerate(geos):
            sel = np.flatnonzero(kind == j)
            pts = np.vstack([[g.panel_offset], geo.circle(g.panel_offset, g.panel_radius * self.spot_radius,
                                                            self.spot_points),
                             [g.led_offset]])
            mapped = geo.map_points(hs[sel], pts)
            spots[sel] = mapped[:, :-1]
            led_c[sel] = mapped[:, -1]
        sides = geo.side_px(corners) if n else np.zeros(0)
        panel_r = np.array([g.panel_radius for g in geos])[kind] * sides if n else np.zeros(0)
        if n > 1 and self.spot_clearance >= 0:   # a spot never reaches another robot's panel
            spots[:, 1:] = geo.clip_spots(spots[:, 0], spots[:, 1:], panel_r, self.spot_clearance)
        t2, c2 = time.perf_counter(), time.thread_time()
        rgbs, seen, colour_names, confs = self._read_leds(image, led_c, kind, geos, sides)
        t3, c3 = time.perf_counter(), time.thread_time()
        markers = _markers(ids, corners, centres, headings, poses, spots, panel_r, led_c, rgbs, seen, colour_names,
                           confs)
        t4, c4 = time.perf_counter(), time.thread_time()
        self.last_times_ms = {"detect": (t1 - t0) * 1e3, "pose": (t2 - t1) * 1e3, "colour": (t3 - t2) * 1e3,
                              "message": (t4 - t3) * 1e3}
        self.last_cpu_ms = {"detect": (c1 - c0) * 1e3, "pose": (c2 - c1) * 1e3, "colour": (c3 - c2) * 1e3,
                            "message": (c4 - c3) * 1e3}
        return markers

    def _kinds(self, ids: np.ndarray) -> tuple[np.ndarray, list]:
        """(each tag's robot type index, the types' geometries)."""
        n = len(ids)
        if self.tag_types:
            types = [self.tag_types.get(int(i), self.default_type) for i in ids]
            names = sorted(set(types))
            kind = np.array([names.index(t) for t in types], int)        # robot type index of each tag
        else:                                                             # every tag of the default type
            names = [self.default_type] if n else []
            kind = np.zeros(n, int)
        return kind, [self.robot_types[t] for t in names]

    def _read_leds(self, image: np.ndarray, led_c: np.ndarray, kind: np.ndarray, geos: list, sides: np.ndarray):
        """(rgbs, seen, colour names, confidences) of the LED discs centred at led_c, their radii the types' LED
        radius x each tag's side in px."""
        radii = np.array([g.led_radius for g in geos])[kind] * sides if len(kind) else np.zeros(0)
        rgbs = geo.sample_discs_rgb(image, led_c, radii)
        seen = np.isfinite(rgbs[:, 0])
        names, confs = colours.classify_many(rgbs[seen])
        return rgbs, seen, names, confs

    def leds_first(self, image: np.ndarray, stamp_ns: int, frame_index: int = 0) -> dict:
        """The LEDs message of a frame before its tags are found (one a frame, as its detections: empty when no tag
        is tracked, so that a what-if replay's messages line up with the recording's by seq): each tracked tag's
        LED read where its last corners moved on by its last move put it (tracking.predict, as the tracker starts
        from). A robot waiting for its ACK stands or drives slowly, so its LED is where it was; the protocol
        judges a checksum colour from this and the ACK goes out a tag pass sooner (the figures: docs/benchmarks.md
        "Why the detector is built as it is")."""
        body = {"stamp_ns": int(stamp_ns), "frame_index": int(frame_index), "leds": []}
        tr = self._tracks
        if not self.tracking or tr is None or not len(tr[0]) or tr[2] != image.shape[:2]:
            return body
        ids = tr[0]
        corners = tracking.predict(ids, tr[1], self._prev_tracks, self.codes.m + 2)
        kind, geos = self._kinds(ids)
        hs = geo.tag_homographies(corners)
        led_c = np.zeros((len(ids), 2))
        for j, g in enumerate(geos):
            sel = np.flatnonzero(kind == j)
            led_c[sel] = geo.map_points(hs[sel], np.array([g.led_offset], np.float64))[:, 0]
        rgbs, seen, names, confs = self._read_leds(image, led_c, kind, geos, geo.side_px(corners))
        body["leds"] = [{"id": int(i), "colour": str(c), "confidence": round(float(f), 4)}
                        for i, c, f in zip(ids[seen].tolist(), names, confs)]
        return body

    def detections(self, image: np.ndarray, stamp_ns: int = 0, frame_index: int = 0) -> dict:
        """The detections message body of one image."""
        return {"stamp_ns": int(stamp_ns), "frame_stamp_ns": int(stamp_ns),
                "frame_index": int(frame_index), "width": int(image.shape[1]), "height": int(image.shape[0]),
                "dictionary": self.dictionary, "markers": self.detect_image(image, stamp_ns)}

    def takes(self, msg: dict) -> bool:
        """This worker's frame: frame_index % workers == worker (every frame with one worker)."""
        return self.workers == 1 or int(msg.get("frame_index", 0)) % self.workers == self.worker

    def early(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        """Real time, the shell's first call for a frame, before `step` with the same frame: the LEDs message
        (leds_first), published at once. The frame it decoded is kept for that step."""
        if topic not in topics.FRAME_TOPICS or not self.takes(msg):
            return []
        try:
            image = decode_frame(msg)
        except FrameError:       # `step` says so and counts it, once
            return []
        self._decoded = (msg["stamp_ns"], image)
        return [(LEDS, self.leds_first(image, msg["stamp_ns"], msg.get("frame_index", 0)))]

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic not in topics.FRAME_TOPICS or not self.takes(msg):
            return []
        decoded, self._decoded = self._decoded, None
        if (again := self.latest.again(msg["stamp_ns"])) is not None:
            return again
        # the frame is named by its stamp and frame_index (content), not by its seq on the bus (transport: a
        # re-sent frame shifts the seqs after it)
        image = decoded[1] if decoded is not None and decoded[0] == msg["stamp_ns"] else decode_frame(msg)
        det = self.detections(image, msg["stamp_ns"], msg.get("frame_index", 0))
        return self.latest.answered(msg["stamp_ns"], [(OUTPUT, det)])


def _no_lost() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, int), np.zeros((0, 4, 2)), np.zeros(0, int)


def _once(ids: list[int], corners: list[np.ndarray]) -> tuple[list[int], list[np.ndarray]]:
    """The tags of several windows' searches, an id found at two places (centres half a side apart) dropped at
    both: one of them is false, and nothing tells which (as find_tags does in one image)."""
    drop = set()
    for a in range(len(ids)):
        for b in range(a):
            if ids[a] == ids[b] and (np.linalg.norm(corners[a].mean(0) - corners[b].mean(0))
                                     > 0.5 * float(geo.side_px(corners[a][None])[0])):
                drop.add(ids[a])
    keep = [k for k, i in enumerate(ids) if i not in drop]
    return [ids[k] for k in keep], [corners[k] for k in keep]


def parse_worker(worker, workers=1) -> tuple[int, int]:
    """(K, N) from K and N, or from one "K/N" string (`swarmlight service detect --worker K/N`): 0 <= K < N."""
    try:
        if isinstance(worker, str) and "/" in worker:
            k, n = (int(v) for v in worker.split("/"))
        else:
            k, n = int(worker), int(workers)
    except (TypeError, ValueError):
        raise DetectConfigError(f"detect worker {worker!r}: expected K/N, e.g. 0/2 (worker K of N)") from None
    if n < 1 or not 0 <= k < n:
        raise DetectConfigError(f"detect worker {k}/{n}: expected 0 <= K < N")
    return k, n


def _round(a, digits: int):
    """numpy array -> nested lists of floats rounded to digits (non-finite values kept as they are)."""
    return np.round(np.asarray(a, np.float64), digits).tolist()


def _markers(ids, corners, centres, headings, poses, spots, panel_r, led_c, rgbs, seen, colour_names, confs
             ) -> list[dict]:
    """The message's markers: plain lists rounded in bulk (the rounding is what makes repeated runs compare
    equal), the arrays of the same rounding as one, each field's lists made by one tolist.

    The garbage collector is paused while they are made: they are tens of thousands of small lists (about 30 a
    tag) and dicts of numbers, which hold no reference cycle, yet every 700 of them start a collection, and the
    ones that survive to the older generations one over the whole heap. After the pause one collection of the
    young generation takes them all at once, here, so that its cost stays in this stage."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        n = len(ids)
        p = spots.shape[1] - 1                                          # spot outline points
        r3 = np.round(np.concatenate([np.asarray(a, np.float64).reshape(n, w) for a, w in
                                      ((corners, 8), (centres, 2), (spots, 2 * p + 2), (led_c, 2))], axis=1), 3)
        corners_l = r3[:, :8].reshape(n, 4, 2).tolist()
        centres_l = r3[:, 8:10].tolist()
        spot_c_l = r3[:, 10:12].tolist()
        outline_l = r3[:, 12:12 + 2 * p].reshape(n, p, 2).tolist()
        led_c_l = r3[:, 12 + 2 * p:].tolist()
        headings_l = _round(headings, 6)
        panel_l = _round(panel_r, 3)
        ids_l = ids.tolist()
        if poses is None:
            poses_l = [None] * n
        else:
            ok = np.isfinite(poses).all(axis=1).tolist()
            poses_l = [{"x_m": x, "y_m": y, "heading_rad": h} if good else None
                       for (x, y, h), good in zip(_round(poses, 6), ok)]
        leds_l: list[dict | None] = [None] * n
        for k, rgb, colour, conf in zip(np.flatnonzero(seen).tolist(), _round(rgbs[seen], 2), colour_names,
                                        confs.tolist()):
            leds_l[k] = {"rgb": rgb, "colour": colour, "confidence": conf, "centre": led_c_l[k]}
        return [{"id": i, "corners": c, "centre": ce, "heading_rad": hd, "pose": po,
                 "spot": {"centre": sc, "outline": so, "panel_radius": pr}, "led": le}
                for i, c, ce, hd, po, sc, so, pr, le in zip(ids_l, corners_l, centres_l, headings_l, poses_l,
                                                            spot_c_l, outline_l, panel_l, leds_l)]
    finally:
        if was_enabled:
            gc.enable()
            gc.collect(0)


def core_config(cfg: dict, dictionary: str | None = None, worker: str | None = None) -> dict:
    """The core's config from the whole configuration (the camera calibration embedded: the shell reads the file)
    and the shell's options: --dict over [detect] dictionary, --worker K/N as [detect] worker and workers. A copy:
    the core's config shares nothing with the configuration it came from."""
    det = dict(cfg.get("detect", {}))
    if dictionary:
        det["dictionary"] = dictionary
    if worker:
        k, n = parse_worker(worker)
        det.update(worker=k, workers=n)
    return copy.deepcopy({"camera": cfg.get("camera", {}), "detect": det, "robot_types": cfg.get("robot_types", {})})
